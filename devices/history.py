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
from devices.pose import Pose, slerp
from devices.samples import Quat, Vec3

__all__ = ["PoseHistory", "HistoryError", "HistoryResult", "LookupKind"]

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


class PoseHistory:
    """Fixed-capacity pose history (oldest entries are overwritten).

    capacity: number of samples kept. max_extrapolation_ns: how far past the newest sample a
    lookup may extrapolate (by the stored angular velocity, or the last two samples').
    """

    def __init__(self, capacity: int = 1024, max_extrapolation_ns: int = 50_000_000) -> None:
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
        q = np.asarray(orientation, dtype=np.float64)
        n = float(np.linalg.norm(q))
        if q.shape != (4,) or not math.isfinite(n) or n < 1e-9:
            raise HistoryError(None, f"bad orientation {orientation}")
        row = np.zeros(_ROW)
        row[1:5] = q / n
        row[5:8] = position if position is not None else (0.0, 0.0, 0.0)
        row[8:11] = angular_velocity if angular_velocity is not None else (np.nan, np.nan, np.nan)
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

    def _ordered(self) -> tuple[np.ndarray, np.ndarray]:
        """(times, rows) oldest first; call with the lock held."""
        n = min(self._count, self._cap)
        start = (self._head - n) % self._cap
        idx = (start + np.arange(n)) % self._cap
        return self._t[idx], idx

    def get(self, t_ns: int) -> HistoryResult:
        """The pose at t_ns: exact, interpolated, extrapolated (bounded) or the oldest."""
        t = int(t_ns)
        with self._lock:
            if not self._count:
                raise HistoryError(None, "pose history is empty")
            times, idx = self._ordered()
            k = int(np.searchsorted(times, t, side="left"))
            n = len(times)
            if k < n and times[k] == t:
                return_row, case = self._buf[idx[k]].copy(), "exact"
            elif k == 0:
                return_row, case = self._buf[idx[0]].copy(), "oldest"
            else:
                return_row = self._buf[idx[k - 1]].copy()
                case = "between" if k < n else "future"
            other = None
            if case == "between":
                other = self._buf[idx[k]].copy()
            elif case == "future" and n >= 2:
                other = self._buf[idx[n - 2]].copy()
            t_a = int(times[k - 1]) if case in ("between", "future") else int(times[min(k, n - 1)])
            t_b = int(times[k]) if case == "between" else int(times[n - 2]) if case == "future" and n >= 2 else t_a
        a = return_row
        if case == "exact":
            return HistoryResult(_pose(a), "exact", t)
        if case == "oldest":
            return HistoryResult(_pose(a), "oldest", t_a)
        if case == "between":
            assert other is not None
            return HistoryResult(slerp(_pose(a), _pose(other), (t - t_a) / (t_b - t_a)), "interpolated", t)
        dt = t - t_a
        kind: LookupKind = "extrapolated"
        if dt > self.max_extrapolation_ns:
            dt, kind = self.max_extrapolation_ns, "clamped"
        span_ns = t_a - t_b if other is not None else 0
        return HistoryResult(_extrapolate(a, other, span_ns, dt), kind, t_a + dt)


    def get_many(self, t_ns: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Vectorised :meth:`get` for many instants (e.g. one per scanline).

        Returns (orientations (N, 4) x,y,z,w, positions (N, 3) m, kinds (N,) of str) with the
        same answers as get() for each instant, from one consistent snapshot of the history.
        """
        from scipy.spatial.transform import Rotation

        t = np.asarray(t_ns, dtype=np.int64).reshape(-1)
        with self._lock:
            if not self._count:
                raise HistoryError(None, "pose history is empty")
            times, idx = self._ordered()
            rows = self._buf[idx].copy()
        n = len(times)
        k = np.searchsorted(times, t, side="left")
        q_out = np.empty((len(t), 4))
        p_out = np.empty((len(t), 3))
        kinds = np.empty(len(t), dtype=object)
        exact = (k < n) & (times[np.minimum(k, n - 1)] == t)
        oldest = (k == 0) & ~exact
        future = k == n
        between = ~exact & ~oldest & ~future
        ke = np.minimum(k, n - 1)
        q_out[exact], p_out[exact], kinds[exact] = rows[ke[exact], 1:5], rows[ke[exact], 5:8], "exact"
        q_out[oldest], p_out[oldest], kinds[oldest] = rows[0, 1:5], rows[0, 5:8], "oldest"
        if between.any():
            kb = k[between]
            a, b = rows[kb - 1], rows[kb]
            f = (t[between] - times[kb - 1]) / (times[kb] - times[kb - 1])
            ra = Rotation.from_quat(a[:, 1:5])
            rel = (ra.inv() * Rotation.from_quat(b[:, 1:5])).as_rotvec()
            q_out[between] = (ra * Rotation.from_rotvec(rel * f[:, None])).as_quat()
            p_out[between] = (1 - f)[:, None] * a[:, 5:8] + f[:, None] * b[:, 5:8]
            kinds[between] = "interpolated"
        if future.any():
            dt = t[future] - times[n - 1]
            clamp = dt > self.max_extrapolation_ns
            dt = np.minimum(dt, self.max_extrapolation_ns)
            last = rows[n - 1]
            w = last[8:11]
            vel = np.zeros(3)
            if not np.isfinite(w).all():
                if n >= 2 and times[n - 1] > times[n - 2]:
                    span = (times[n - 1] - times[n - 2]) * 1e-9
                    prev = rows[n - 2]
                    w = (Rotation.from_quat(last[1:5]) * Rotation.from_quat(prev[1:5]).inv()).as_rotvec() / span
                    vel = (last[5:8] - prev[5:8]) / span
                else:
                    w = np.zeros(3)
            r = Rotation.from_rotvec(np.outer(dt * 1e-9, w)) * Rotation.from_quat(last[1:5])
            q_out[future] = r.as_quat()
            p_out[future] = last[5:8] + np.outer(dt * 1e-9, vel)
            kinds[future] = np.where(clamp, "clamped", "extrapolated")
        return q_out, p_out, kinds


def _pose(row: np.ndarray) -> Pose:
    return Pose(tuple(row[1:5]), tuple(row[5:8]))


def _extrapolate(last: np.ndarray, prev: np.ndarray | None, span_ns: int, dt_ns: int) -> Pose:
    """Rotate the newest pose on by its world angular velocity (or the last two samples') for dt."""
    from scipy.spatial.transform import Rotation

    q = Rotation.from_quat(last[1:5])
    w = last[8:11]
    pos = last[5:8]
    if not np.isfinite(w).all():
        if prev is None or span_ns <= 0:
            return _pose(last)
        span = span_ns * 1e-9
        w = (q * Rotation.from_quat(prev[1:5]).inv()).as_rotvec() / span
        vel = (last[5:8] - prev[5:8]) / span
        pos = last[5:8] + vel * dt_ns * 1e-9
    r = Rotation.from_rotvec(w * dt_ns * 1e-9) * q
    return Pose(tuple(r.as_quat()), tuple(pos))
