"""A live head tracker: source → fusion → pose history, on its own thread.

IMU samples go through :class:`~devices.fusion.Fusion`; pose samples go straight into the
history. Readers on any thread ask :meth:`Tracker.state` for the newest pose (with a
*stale* flag when no sample arrived for longer than ``stale_after_ns``; the last pose is then
held) or :meth:`Tracker.pose_at` for the pose at an instant (history lookup).
Staleness is judged on the host clock at arrival, so a device clock can run on its own base.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass

from devices.errors import DeviceError
from devices.fusion import Fusion, FusionSettings
from devices.history import HistoryError, HistoryResult, PoseHistory
from devices.pose import IDENTITY, Pose, rotate_vector
from devices.samples import IMUSample
from devices.source import Clock, SampleSource

__all__ = ["Tracker", "TrackerState", "TrackerError"]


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
                    self._last_arrival = self._clock()
                    if accepted:
                        self._samples += 1
                    else:
                        self._rejected += 1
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
