"""The head tracker in a process of its own, publishing into a shared-memory pose ring
(:mod:`warp.daemon.pose_ring`) that the refresh loop reads without a lock.

:class:`TrackerProcess` is what ``warpd serve`` hands its daemon: it offers the calls the daemon
makes of a :class:`devices.tracker.Tracker` (``snapshot``, ``state_of``, ``state``, ``running``,
``source.events()``, ``history.get_many`` past the newest sample, ``stop``), answered from the
ring. The child (``python -m warp.daemon.tracker_process NAME SPEC PID``) opens the source
``SPEC`` names (:func:`warp.daemon.trackers.open_tracker_source`) and publishes every pose sample
the moment it arrives; IMU samples go through the ordinary Tracker there (fusion) and are
published as soon as it has fused them. With ``--realtime`` the child runs under SCHED_FIFO one
step below the refresh loop, so a loaded machine delays neither.
"""

from __future__ import annotations

import ctypes
import math
import os
import secrets
import signal
import subprocess
import sys
import threading
import time

import numpy as np

from devices.errors import M2PError
from devices.history import HistoryError, NewestPoses
from devices.samples import PoseSample
from devices.source import DeviceEvent
from devices.tracker import TrackerSnapshot, TrackerState
from devices.pose import IDENTITY
from warp.daemon.pose_ring import ENDED, EVENT_KINDS, FAILED, RUNNING, STARTING, PoseRing
from warp.errors import WarpError

__all__ = ["TrackerProcess", "TrackerProcessError", "START_TIMEOUT_S", "child_main"]

START_TIMEOUT_S = 60.0
"""How long :meth:`TrackerProcess.start` waits for the child to open its source (or fail)."""
EVENT_POLL_S = 0.01
"""How often the child passes its source's events (unplugged, reconnected ...) to the ring."""


class TrackerProcessError(WarpError):
    """The tracker's process failed: its own error line, or how it ended."""


class _RingEvents:
    """``source.events()`` for the daemon: the ring's event counters since the previous call,
    as DeviceEvents."""

    def __init__(self, ring: PoseRing) -> None:
        self._ring, self._seen = ring, dict.fromkeys(EVENT_KINDS, 0)

    def events(self) -> list[DeviceEvent]:
        out = []
        for kind, n in self._ring.events().items():
            out += [DeviceEvent(kind, "from the tracker process")] * (n - self._seen[kind])
            self._seen[kind] = n
        return out


class _RingHistory:
    """``history.get_many`` for the daemon's fallback: extrapolation from the newest snapshot
    (the only lookup a warp makes: photon times lie after the newest sample)."""

    def __init__(self, owner: "TrackerProcess") -> None:
        self._owner = owner

    def get_many(self, t_ns) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        snap = self._owner.snapshot()
        if snap is None:
            raise HistoryError(None, "pose history is empty")
        q, p, kinds, _ = snap.newest.extrapolate(np.asarray(t_ns, dtype=np.int64))
        return q, p, kinds


class TrackerProcess:
    """The tracker ``spec`` names, run in a child process; ``realtime``: the child under
    SCHED_FIFO ``priority`` (when permitted). ``clock``: the host clock staleness is judged on."""

    def __init__(self, spec: str, *, realtime: bool = False, priority: int = 9, stale_after_ns: int = 100_000_000,
                 clock=time.monotonic_ns) -> None:
        self.spec, self.realtime, self.priority = spec, realtime, int(priority)
        self.stale_after_ns, self._clock = int(stale_after_ns), clock
        self.ring = PoseRing.create(f"m2p-poses-{os.getpid()}-{secrets.token_hex(4)}")
        self.source = _RingEvents(self.ring)
        self.history = _RingHistory(self)
        self._proc: subprocess.Popen | None = None

    def start(self, timeout_s: float = START_TIMEOUT_S) -> "TrackerProcess":
        """Start the child and wait until it has opened its source (not for a sample: a device
        may be silent or unplugged at first, and the display runs meanwhile, holding the
        identity pose); a source that cannot be opened raises :class:`TrackerProcessError` with
        the child's own line."""
        if self._proc is not None:
            return self
        cmd = [sys.executable, "-m", "warp.daemon.tracker_process", self.ring.name, self.spec, str(os.getpid())]
        if self.realtime:
            cmd += ["--realtime", str(self.priority)]
        self._proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                                      text=True, start_new_session=False)
        end = time.monotonic() + timeout_s
        while self.ring.status == STARTING:
            if self._proc.poll() is not None or time.monotonic() > end:
                break
            time.sleep(0.005)
        if self.ring.status in (STARTING, FAILED) or (self.ring.status == ENDED and self.ring.count == 0):
            why = self._failure()
            self.stop()
            raise TrackerProcessError(f"--tracker {self.spec}", why)
        self._stderr = threading.Thread(target=self._drain, name="m2p-tracker-stderr", daemon=True)
        self._stderr.start()
        return self

    def _drain(self) -> None:
        """Keep the child's stderr pipe from filling (what it says is in the ring's error)."""
        for _ in self._proc.stderr:
            pass

    def _failure(self) -> str:
        if self.ring.status == FAILED and self.ring.error:
            return self.ring.error
        if self._proc is not None and self._proc.poll() is not None:
            tail = (self._proc.stderr.read() or "").strip().splitlines()
            return f"the tracker process exited ({self._proc.returncode}){': ' + tail[-1] if tail else ''}"
        if self.ring.status == ENDED:
            return "the source ended before its first sample"
        return f"the source did not open within {START_TIMEOUT_S:g} s"

    @property
    def pid(self) -> int | None:
        return None if self._proc is None else self._proc.pid

    @property
    def running(self) -> bool:
        return self._proc is not None and self._proc.poll() is None and self.ring.status in (STARTING, RUNNING)

    def _check(self) -> None:
        if self.ring.status == FAILED:
            raise TrackerProcessError(None, self.ring.error or "the tracker failed")  # the source's own line
        if self._proc is not None and self._proc.poll() is not None and self.ring.status != ENDED:
            raise TrackerProcessError("tracker", f"the tracker process died (exit status {self._proc.returncode})")

    def snapshot(self) -> TrackerSnapshot | None:
        """The newest snapshot from the ring, no lock taken; raises the child's error."""
        self._check()
        r = self.ring.read()
        if r is None:
            return None
        return TrackerSnapshot(r.newest, r.arrival_ns, r.samples, r.rejected)

    def state_of(self, snap: TrackerSnapshot | None) -> TrackerState:
        if snap is None:
            return TrackerState(IDENTITY, 0, True, -1, 0, 0)
        age = self._clock() - snap.arrival_ns
        return TrackerState(snap.newest.pose, snap.newest.t_ns, age > self.stale_after_ns, age, snap.samples, snap.rejected)

    def state(self) -> TrackerState:
        return self.state_of(self.snapshot())

    def stop(self, timeout_s: float = 5.0) -> None:
        """End the child (SIGTERM, then SIGKILL) and remove the ring."""
        p = self._proc
        if p is not None and p.poll() is None:
            p.send_signal(signal.SIGTERM)
            try:
                p.wait(timeout_s)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
        self.ring.close()

    def __enter__(self) -> "TrackerProcess":
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()


# -- the child ------------------------------------------------------------------------------------
def history_row(s: PoseSample) -> list[float] | None:
    """The row :class:`devices.history.PoseHistory` stores for a pose sample (orientation
    normalised, no position: the origin, no angular velocity: NaN), in plain Python: a tenth of
    the time of numpy's on arrays this small, and this is on the path of every sample's age.
    None for an orientation the history refuses. tests/warp/test_pose_ring.py checks it equals
    the history's own row."""
    q = s.orientation
    if len(q) != 4:
        return None
    n = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    if not math.isfinite(n) or n < 1e-9:
        return None
    p = s.position if s.position is not None else (0.0, 0.0, 0.0)
    w = s.angular_velocity if s.angular_velocity is not None else (math.nan, math.nan, math.nan)
    return [0.0, q[0] / n, q[1] / n, q[2] / n, q[3] / n, float(p[0]), float(p[1]), float(p[2]), float(w[0]), float(w[1]), float(w[2])]


class _Publishing:
    """A source wrapper between the source and the tracker of the child. A pose sample is
    published the moment it arrives and goes no further (the newest two samples are all the ring
    carries, and the tracker's history would cost the CPU a real-time process must not take); an
    IMU sample goes to the tracker for fusion and is published when the tracker asks for the
    next one (fusion has turned it into a pose by then)."""

    def __init__(self, source, ring: PoseRing, clock=time.monotonic_ns) -> None:
        self.inner, self.ring, self.tracker, self._clock = source, ring, None, clock
        self.accepted = self.rejected = 0
        self._prev: NewestPoses | None = None

    def __iter__(self):
        for s in self.inner:
            if isinstance(s, PoseSample):
                self._publish_pose(s)
            else:
                yield s
                self._publish_tracker()

    def _publish_pose(self, s: PoseSample) -> None:
        prev, horizon = self._prev, self.ring.max_extrapolation_ns
        if prev is not None and s.t_ns <= prev.t_ns:
            self.rejected += 1                  # time did not advance (the history refuses it too)
            return
        row = history_row(s)
        if row is None:
            self.rejected += 1
            return
        one = NewestPoses(s.t_ns, row, s.t_ns, row, horizon)
        newest = one if prev is None else NewestPoses(s.t_ns, row, prev.t_ns, prev.last, horizon)
        self._prev = one
        self.accepted += 1
        self._emit(newest, self._clock(), self.accepted, self.rejected)

    def _publish_tracker(self) -> None:
        snap = self.tracker.snapshot()
        if snap is not None and snap.samples:
            self._emit(snap.newest, snap.arrival_ns, snap.samples, snap.rejected)

    def _emit(self, newest: NewestPoses, arrival_ns: int, samples: int, rejected: int) -> None:
        self.ring.publish(newest, arrival_ns, samples, rejected)

    def close(self) -> None:
        self.inner.close()


ORPHAN_SIGNAL = signal.SIGUSR1
"""What the child is sent when the thread that started it ends (PR_SET_PDEATHSIG): apart from
the SIGTERM of a clean stop, so it knows to remove the ring its parent can no longer remove."""


def _die_with_parent() -> None:
    """Linux: :data:`ORPHAN_SIGNAL` to this process when the thread that started it ends."""
    try:
        ctypes.CDLL(None, use_errno=True).prctl(1, ORPHAN_SIGNAL, 0, 0, 0)
    except (OSError, AttributeError):
        pass


def _realtime(priority: int) -> None:
    """Every thread of this process under SCHED_FIFO ``priority`` when permitted (each thread is
    set by its id: with SCHED_RESET_ON_FORK a new thread would not inherit the policy)."""
    for t in threading.enumerate():
        if t.native_id is not None:
            try:
                os.sched_setscheduler(t.native_id, os.SCHED_FIFO | os.SCHED_RESET_ON_FORK, os.sched_param(priority))
            except (OSError, AttributeError):
                pass                                     # runs as is, like the loop without permission


def child_main(argv: list[str]) -> int:
    """``NAME SPEC PARENT_PID [--realtime PRIORITY]``: publish SPEC's tracker into ring NAME."""
    from devices.tracker import Tracker
    from warp.daemon.trackers import open_tracker_source

    name, spec, parent = argv[0], argv[1], int(argv[2])
    stop, orphan = threading.Event(), threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(ORPHAN_SIGNAL, lambda *_: (orphan.set(), stop.set()))
    _die_with_parent()
    ring = PoseRing.attach(name)
    ring.set_pid(os.getpid())
    signal.signal(signal.SIGINT, signal.SIG_IGN)       # Ctrl-C goes to the daemon, which stops us
    prio = int(argv[argv.index("--realtime") + 1]) if "--realtime" in argv else None
    tracker = None
    try:
        source, _head = open_tracker_source(spec)
        ring.set_status(RUNNING)                          # opened: the parent may go on
        pub = _Publishing(source, ring)
        tracker = pub.tracker = Tracker(pub)
        tracker.start()
        if prio is not None:
            _realtime(prio)
        while not stop.is_set() and tracker.running and os.getppid() == parent:  # (a parent gone before the prctl)
            events = getattr(source, "events", None)
            if callable(events):
                for ev in events():
                    ring.add_event(ev.kind)
            stop.wait(EVENT_POLL_S)
        tracker.stop()
        ring.set_status(ENDED)
        return 0
    except M2PError as err:
        ring.set_status(FAILED, err.line())
        return 2
    except Exception as err:  # noqa: BLE001 - a driver's own error type, reported through the ring
        ring.set_status(FAILED, f"tracker source failed: {err!r}")
        return 2
    finally:
        if tracker is not None and tracker.running:
            try:
                tracker.source.close()
            except Exception:  # noqa: BLE001
                pass
        orphaned = orphan.is_set() or os.getppid() != parent
        ring.close()
        if orphaned:                                     # the parent cannot remove it any more
            ring.path.unlink(missing_ok=True)


if __name__ == "__main__":
    sys.exit(child_main(sys.argv[1:]))
