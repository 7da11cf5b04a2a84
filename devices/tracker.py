"""A live head tracker: source → fusion → pose history, on its own thread.

IMU samples go through :class:`~devices.fusion.Fusion`; pose samples go straight into the
history. Readers on any thread ask :meth:`Tracker.state` for the newest pose (with a
*stale* flag when no sample arrived for longer than ``stale_after_ns``; the last pose is then
held) or :meth:`Tracker.pose_at` for the pose at an instant (history lookup).
Staleness is judged on the host clock at arrival, so a device clock can run on its own base.
A reader that must not wait for any lock (a compositor's refresh loop) asks :meth:`Tracker.snapshot`
instead: after each sample the tracker's thread publishes an immutable snapshot (the newest two
samples, copied, and the counts) by one reference assignment, which the reader just picks up.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass

from devices.errors import DeviceError
from devices.fusion import Fusion, FusionSettings
from devices.history import HistoryError, HistoryResult, NewestPoses, PoseHistory
from devices.pose import IDENTITY, Pose, rotate_vector
from devices.samples import IMUSample
from devices.source import Clock, SampleSource

__all__ = ["Tracker", "TrackerState", "TrackerError", "TrackerSnapshot"]


class TrackerError(DeviceError):
    """The tracker's source failed (the original error is the __cause__)."""


@dataclass(frozen=True, slots=True)
class TrackerState:
    """The newest pose. t_ns: the instant it describes (source clock). stale: no sample for
    longer than the limit (pose is the last one, held). age_ns: host time since the last
    sample arrived (-1 before the first). samples: how many were consumed. rejected: samples
    dropped because their time did not advance."""

    pose: Pose
    t_ns: int
    stale: bool
    age_ns: int
    samples: int
    rejected: int


@dataclass(frozen=True, slots=True)
class TrackerSnapshot:
    """What the tracker's thread published after its newest sample: ``newest`` (the history's
    newest two samples, copied: pose and extrapolation past it without the history's lock),
    ``arrival_ns`` (host clock), ``samples`` and ``rejected`` counts then."""

    newest: NewestPoses
    arrival_ns: int
    samples: int
    rejected: int


class Tracker:
    """Consumes a source on a background thread (``start()``/``stop()``, or ``with``)."""

    def __init__(self, source: SampleSource, fusion: FusionSettings | None = None,
                 history: PoseHistory | None = None, stale_after_ns: int = 100_000_000,
                 clock: Clock = time.monotonic_ns) -> None:
        self.source = source
        self.fusion = Fusion(fusion)
        self.history = history or PoseHistory()
        self.stale_after_ns = int(stale_after_ns)
        self._clock = clock
        self._lock = threading.Lock()
        self._last_arrival: int | None = None
        self._samples = 0
        self._rejected = 0
        self._error: BaseException | None = None
        self._thread: threading.Thread | None = None
        self._done = threading.Event()
        # (newest sample, the one before, arrival, samples, rejected): replaced whole, never mutated
        self._published: tuple | None = None

    def start(self) -> "Tracker":
        if self._thread is None:
            self._thread = threading.Thread(target=self._run, name="m2p-tracker", daemon=True)
            self._thread.start()
        return self

    def _run(self) -> None:
        try:
            for s in self.source:
                if isinstance(s, IMUSample):
                    q = self.fusion.update(s)
                    w = rotate_vector(q, self.fusion.angular_velocity)  # body → world
                    pos = None
                else:
                    q, pos, w = s.orientation, s.position, s.angular_velocity
                try:
                    self.history.push(s.t_ns, q, pos, w)
                    accepted = True
                except HistoryError:
                    accepted = False
                with self._lock:
                    self._last_arrival = arrival = self._clock()
                    if accepted:
                        self._samples += 1
                    else:
                        self._rejected += 1
                    n, rej = self._samples, self._rejected
                if accepted:    # one tuple, assigned whole: the reader builds the rows (snapshot())
                    last = self._published
                    self._published = ((s.t_ns, q, pos, w), last[0] if last is not None else None, arrival, n, rej)
                elif self._published is not None:
                    self._published = (*self._published[:2], arrival, n, rej)
        except BaseException as err:  # noqa: BLE001 - handed to the reader thread
            self._error = err
        finally:
            self._done.set()

    @property
    def running(self) -> bool:
        return self._thread is not None and not self._done.is_set()

    def _check(self) -> None:
        if self._error is not None:
            err = self._error
            if isinstance(err, DeviceError):
                raise err
            raise TrackerError(None, f"tracker source failed: {err!r}") from err

    def state(self) -> TrackerState:
        """The newest pose, flagged stale when no sample arrived within the limit."""
        self._check()
        with self._lock:
            arrival, n, rej = self._last_arrival, self._samples, self._rejected
        if n == 0:
            return TrackerState(IDENTITY, 0, True, -1, 0, rej)
        t, pose = self.history.newest()
        age = self._clock() - arrival if arrival is not None else -1
        return TrackerState(pose, t, age > self.stale_after_ns, age, n, rej)

    def snapshot(self) -> TrackerSnapshot | None:
        """The newest published snapshot (None before the first sample), taken without any lock:
        what the tracker's thread last assigned. Raises the source's error as :meth:`state` does."""
        self._check()
        pub = self._published
        if pub is None:
            return None
        newest, previous, arrival, n, rej = pub
        return TrackerSnapshot(NewestPoses.of(newest, previous, self.history.max_extrapolation_ns), arrival, n, rej)

    def state_of(self, snap: TrackerSnapshot | None) -> TrackerState:
        """:meth:`state` as of a snapshot (stale judged now, on the host clock)."""
        if snap is None:
            return TrackerState(IDENTITY, 0, True, -1, 0, 0)
        age = self._clock() - snap.arrival_ns
        return TrackerState(snap.newest.pose, snap.newest.t_ns, age > self.stale_after_ns, age, snap.samples, snap.rejected)

    def pose_at(self, t_ns: int) -> HistoryResult:
        """The history's answer for t_ns (exact, interpolated or bounded extrapolation)."""
        self._check()
        return self.history.get(t_ns)

    def wait(self, timeout_s: float | None = None) -> bool:
        """Wait until the source ends; True when it has."""
        return self._done.wait(timeout_s)

    def stop(self, timeout_s: float = 2.0) -> None:
        """Close the source and join the thread; re-raises the source's error, if any."""
        self.source.close()
        if self._thread is not None:
            self._thread.join(timeout_s)
        self._check()

    def __enter__(self) -> "Tracker":
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()
