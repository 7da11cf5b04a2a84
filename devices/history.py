"""A ring buffer of timestamped head poses: exact lookup, slerp between samples, bounded
extrapolation past the newest, and refusal of time going backwards.

One writer thread and any number of reader threads: every push and every lookup copies the
rows it needs under one short lock, and the maths happens outside it, so a reader never sees
a half-written sample (a torn read) and never holds the writer up for long.

Times are int ns; orientations world-from-head (x, y, z, w); angular velocity rad/s, world
frame; positions metres.
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass
from typing import Literal

import numpy as np
from devices.errors import DeviceError
from devices.pose import Pose, angular_velocity, slerp_quaternions
from devices.predict import MAX_EXTRAPOLATION_NS, predict_orientations
from devices.samples import Quat, Vec3

__all__ = ["PoseHistory", "HistoryError", "HistoryResult", "LookupKind", "NewestPoses", "extrapolate_orientations"]

LookupKind = Literal["exact", "interpolated", "extrapolated", "clamped", "oldest"]


class HistoryError(DeviceError):
    """A push that goes back in time, or a lookup on an empty history."""


@dataclass(frozen=True, slots=True)
class HistoryResult:
    """What a lookup found.

    pose: the pose at t_ns (or at the nearest time the history may answer for).
    kind: "exact" (a stored sample), "interpolated" (slerp between two), "extrapolated"
    (past the newest, within the horizon), "clamped" (past the horizon: extrapolated only as
    far as the horizon), "oldest" (before the oldest stored sample: that sample).
    sample_t_ns: the time the returned pose actually describes.
    """

    pose: Pose
    kind: LookupKind
    sample_t_ns: int


_ROW = 11  # (unused), qx qy qz qw, px py pz, wx wy wz; times live in an int64 array


@dataclass(frozen=True, slots=True)
class NewestPoses:
    """The newest two samples of a history, copied (:meth:`PoseHistory.newest_poses`): all a
    lookup past the newest sample needs, so a reader holding one extrapolates without the
    history's lock (the writer publishes a fresh one after each push). ``t_ns``/``last``: the
    newest sample's time and row; ``prev_t_ns``/``prev``: the one before it (the newest again
    when there is only one)."""

    t_ns: int
    last: np.ndarray
    prev_t_ns: int
    prev: np.ndarray
    max_extrapolation_ns: int

    @property
    def pose(self) -> Pose:
        return _pose(self.last)

    @classmethod
    def of(cls, newest: tuple, previous: tuple | None, max_extrapolation_ns: int) -> "NewestPoses":
        """From the two newest samples as pushed, ``(t_ns, orientation, position, angular_velocity)``
        each (``previous`` None: only one), built into rows exactly as :meth:`PoseHistory.push`
        stores them."""
        last = _row(*newest[1:])
        if previous is None:
            return cls(int(newest[0]), last, int(newest[0]), last, max_extrapolation_ns)
        return cls(int(newest[0]), last, int(previous[0]), _row(*previous[1:]), max_extrapolation_ns)

    def extrapolate(self, t_ns: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(orientations (N, 4), positions (N, 3), kinds, sample times) at instants ``t_ns`` after
        the newest sample: exactly what :meth:`PoseHistory.lookup` answers for them."""
        t = np.asarray(t_ns, dtype=np.int64).reshape(-1)
        dt_ns = t - self.t_ns
        if (dt_ns <= 0).any():
            raise HistoryError(None, "extrapolation is for instants after the newest sample")
        omega, velocity = _rates(self.last, self.prev, int(self.t_ns - self.prev_t_ns))
        q, dt_ns, clamp = extrapolate_orientations(self.last[1:5], omega, dt_ns, self.max_extrapolation_ns)
        dt = dt_ns * 1e-9
        kinds = np.where(clamp, "clamped", "extrapolated").astype(object)
        return q, self.last[5:8] + np.outer(dt, velocity), kinds, self.t_ns + dt_ns


def extrapolate_orientations(q: np.ndarray, omega: np.ndarray, dt_ns: np.ndarray,
                             max_extrapolation_ns: int = MAX_EXTRAPOLATION_NS) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The pose history's extrapolation of orientation, which ``warpd serve --predict velocity``
    runs: orientations q (N, 4) or (4,) turned on by world angular velocity ``omega`` (rad/s)
    for ``dt_ns`` (N,) ns past their sample, at most ``max_extrapolation_ns``
    (:data:`devices.predict.MAX_EXTRAPOLATION_NS`). Returns (orientations (N, 4), the dt used
    (N,) int64 ns, which rows were clamped (N,) bool). The closed loop's ``--predict
    pose-history`` calls it too, so the model of the daemon predicts with the daemon's code."""
    dt = np.asarray(dt_ns, dtype=np.int64)
    clamp = dt > max_extrapolation_ns
    dt = np.minimum(dt, max_extrapolation_ns)
    return predict_orientations(q, omega, dt * 1e-9), dt, clamp


class PoseHistory:
    """Fixed-capacity pose history (oldest entries are overwritten).

    capacity: number of samples kept. max_extrapolation_ns: how far past the newest sample a
    lookup may extrapolate (by the stored angular velocity, or the last two samples').
    """

    def __init__(self, capacity: int = 1024, max_extrapolation_ns: int = MAX_EXTRAPOLATION_NS) -> None:
        if capacity < 2:
            raise HistoryError(None, f"capacity must be at least 2, not {capacity}")
        self._buf = np.zeros((capacity, _ROW), dtype=np.float64)
        self._t = np.zeros(capacity, dtype=np.int64)
        self._cap = capacity
        self._count = 0
        self._head = 0  # index the next push writes
        self._lock = threading.Lock()
        self.max_extrapolation_ns = int(max_extrapolation_ns)

    def __len__(self) -> int:
        return min(self._count, self._cap)

    @property
    def capacity(self) -> int:
        return self._cap

    def push(self, t_ns: int, orientation: Quat, position: Vec3 | None = None,
             angular_velocity: Vec3 | None = None) -> None:
        """Append a pose; raises HistoryError when t_ns is not later than the newest."""
        row = _row(orientation, position, angular_velocity)
        t = int(t_ns)
        with self._lock:
            if self._count:
                newest = int(self._t[(self._head - 1) % self._cap])
                if t <= newest:
                    how = "repeats" if t == newest else "goes backwards"
                    raise HistoryError(None, f"time {how}: {t} ns after {newest} ns")
            self._buf[self._head] = row
            self._t[self._head] = t
            self._head = (self._head + 1) % self._cap
            self._count += 1

    def newest(self) -> tuple[int, Pose]:
        """(t_ns, pose) of the newest sample."""
        with self._lock:
            if not self._count:
                raise HistoryError(None, "pose history is empty")
            row = self._buf[(self._head - 1) % self._cap].copy()
            t = int(self._t[(self._head - 1) % self._cap])
        return t, _pose(row)

    def newest_poses(self) -> NewestPoses:
        """The newest two samples, copied under the lock (see :class:`NewestPoses`)."""
        with self._lock:
            if not self._count:
                raise HistoryError(None, "pose history is empty")
            i = (self._head - 1) % self._cap
            j = (self._head - 2) % self._cap if min(self._count, self._cap) > 1 else i
            return NewestPoses(int(self._t[i]), self._buf[i].copy(), int(self._t[j]), self._buf[j].copy(), self.max_extrapolation_ns)

    def _ordered(self) -> tuple[np.ndarray, np.ndarray]:
        """(times, rows) oldest first; call with the lock held."""
        n = min(self._count, self._cap)
        start = (self._head - n) % self._cap
        idx = (start + np.arange(n)) % self._cap
        return self._t[idx], idx

    def get(self, t_ns: int) -> HistoryResult:
        """The pose at t_ns: exact, interpolated, extrapolated (bounded) or the oldest; the
        answer :meth:`lookup` gives for that one instant."""
        q, p, kinds, sample_t = self.lookup(np.array([int(t_ns)], dtype=np.int64))
        return HistoryResult(Pose(tuple(q[0]), tuple(p[0])), kinds[0], int(sample_t[0]))

    def _snapshot(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Under the lock: the rows a lookup at each of ``t`` needs, copied.

        Returns (times (n,) oldest first, k (N,) = searchsorted(times, t, "left"), before
        (N, _ROW) = row k-1 (row 0 when k = 0), after (N, _ROW) = row k (the newest when
        k = n), last (_ROW,) newest row, prev (_ROW,) the one before it (the newest when n = 1)).
        """
        with self._lock:
            if not self._count:
                raise HistoryError(None, "pose history is empty")
            times, idx = self._ordered()
            n = len(times)
            k = np.searchsorted(times, t, side="left")
            before = self._buf[idx[np.maximum(k - 1, 0)]]          # fancy indexing copies
            after = self._buf[idx[np.minimum(k, n - 1)]]
            last = self._buf[idx[n - 1]].copy()
            prev = self._buf[idx[max(n - 2, 0)]].copy()
        return times, k, before, after, last, prev

    def get_many(self, t_ns: np.ndarray | list[int]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The poses at many instants (e.g. one per scanline), from one consistent snapshot.

        Returns (orientations (N, 4) x,y,z,w, positions (N, 3) m, kinds (N,) of str); see
        :meth:`lookup` for the sample times too.
        """
        q, p, kinds, _ = self.lookup(t_ns)
        return q, p, kinds

    def lookup(self, t_ns: np.ndarray | list[int]) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The one lookup: (orientations (N, 4), positions (N, 3) m, kinds (N,) of str,
        sample times (N,) int64 ns) for the instants ``t_ns`` (int ns).

        - exact: a stored sample's time; that sample.
        - interpolated: between two samples; slerp of orientation, lerp of position.
        - oldest: before the oldest sample; that sample (its time is the sample time).
        - extrapolated: past the newest, at most ``max_extrapolation_ns``: orientation turned on
          by the stored world angular velocity (or, where none is stored, the one the last two
          samples imply), position moved on by the velocity the last two samples imply (zero
          with one sample).
        - clamped: past the horizon; extrapolated to the horizon only (sample time = newest +
          horizon).
        """
        t = np.asarray(t_ns, dtype=np.int64).reshape(-1)
        times, k, before, after, last, prev = self._snapshot(t)
        n = len(times)
        m = len(t)
        q_out = np.empty((m, 4))
        p_out = np.empty((m, 3))
        kinds = np.empty(m, dtype=object)
        sample_t = t.copy()
        exact = (k < n) & (times[np.minimum(k, n - 1)] == t)
        oldest = (k == 0) & ~exact
        future = k == n
        between = ~exact & ~oldest & ~future
        stored = exact | oldest                     # answered by a stored row as it is
        if stored.any():
            q_out[stored], p_out[stored] = after[stored, 1:5], after[stored, 5:8]
            kinds[exact], kinds[oldest] = "exact", "oldest"
            sample_t[oldest] = times[0]
        if between.any():
            a, b, kb = before[between], after[between], k[between]
            f = (t[between] - times[kb - 1]) / (times[kb] - times[kb - 1])
            q_out[between] = slerp_quaternions(a[:, 1:5], b[:, 1:5], f)
            p_out[between] = (1 - f)[:, None] * a[:, 5:8] + f[:, None] * b[:, 5:8]
            kinds[between] = "interpolated"
        if future.any():
            newest = NewestPoses(int(times[n - 1]), last, int(times[max(n - 2, 0)]), prev, self.max_extrapolation_ns)
            q_out[future], p_out[future], kinds[future], sample_t[future] = newest.extrapolate(t[future])
        return q_out, p_out, kinds, sample_t


def _row(orientation: Quat, position: Vec3 | None, angular_velocity: Vec3 | None) -> np.ndarray:
    """The stored row of a sample (orientation normalised; no position: the origin; no angular
    velocity: NaN, so extrapolation takes the one the last two samples imply)."""
    q = np.asarray(orientation, dtype=np.float64)
    n = float(np.linalg.norm(q))
    if q.shape != (4,) or not math.isfinite(n) or n < 1e-9:
        raise HistoryError(None, f"bad orientation {orientation}")
    row = np.zeros(_ROW)
    row[1:5] = q / n
    row[5:8] = position if position is not None else (0.0, 0.0, 0.0)
    row[8:11] = angular_velocity if angular_velocity is not None else (np.nan, np.nan, np.nan)
    return row


def _pose(row: np.ndarray) -> Pose:
    return Pose(tuple(row[1:5]), tuple(row[5:8]))


def _rates(last: np.ndarray, prev: np.ndarray, span_ns: int) -> tuple[np.ndarray, np.ndarray]:
    """(world angular velocity rad/s, velocity m/s) to extrapolate the newest row by: its
    stored angular velocity, else the one from prev to last; the velocity from prev to last.
    Both zero when there is no earlier sample (span_ns 0)."""
    if span_ns <= 0:
        w = last[8:11]
        return (w if np.isfinite(w).all() else np.zeros(3)), np.zeros(3)
    span = span_ns * 1e-9
    velocity = (last[5:8] - prev[5:8]) / span
    w = last[8:11]
    if not np.isfinite(w).all():
        w = angular_velocity(prev[1:5], last[1:5], span)
    return w, velocity
