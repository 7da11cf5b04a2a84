"""The head trackers ``warpd serve --tracker`` names, each a :mod:`devices` source behind a
:class:`devices.tracker.Tracker` (fusion, pose history, staleness on its own thread).

* ``synthetic:SPEC`` (the default ``synthetic:``): a head turning sinusoidally about +Y, pose
  samples at a fixed rate. SPEC is ``key=value`` pairs joined by commas: ``yaw_deg`` (amplitude,
  default 20), ``hz`` (frequency of the motion, default 0.5), ``rate_hz`` (samples, default 1000),
  ``pitch_deg`` (default 0). Its true pose at any instant is :meth:`SyntheticHead.pose_at`, the
  closed form the tests check the daemon's warps against.
* ``replay:TRACE``: a recorded trace, replayed in real time (devices.replay).
* ``serial:URL?framing=...``, ``dk1``, ``dk2``: the drivers of devices.sources.
"""

from __future__ import annotations

import math
import time
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

from configs.headsets import sample_period_ns
from devices.pose import Pose
from warp.daemon.spec import parse_spec_values
from devices.samples import PoseSample
from devices.source import SourceBase
from devices.sources import open_source
from devices.tracker import Tracker
from warp.daemon.records import percentiles_ms
from warp.errors import WarpError

__all__ = ["SyntheticHead", "SyntheticSource", "parse_synthetic", "open_tracker_source", "check_tracker_spec", "start_tracker",
           "PoseAgeLog", "IN_PROCESS"]

IN_PROCESS = False
"""``warpd serve`` runs its tracker in a process of its own (warp.daemon.tracker_process) unless
this is True: then on a thread of the daemon, the way before the pose ring (kept so
bench/warpd_daemon.py can compare the two)."""


@dataclass(frozen=True, slots=True)
class SyntheticHead:
    """Yaw (about +Y) ``yaw_deg * sin(2 pi hz t)`` and a constant pitch; t in seconds of the
    monotonic clock. ``rate_hz``: how often the source samples it."""

    yaw_deg: float = 20.0
    hz: float = 0.5
    rate_hz: float = 1000.0
    pitch_deg: float = 0.0

    def angles_rad(self, t_ns: int) -> tuple[float, float]:
        t = t_ns * 1e-9
        return math.radians(self.yaw_deg) * math.sin(2 * math.pi * self.hz * t), math.radians(self.pitch_deg)

    def orientation_at(self, t_ns: int) -> tuple[float, float, float, float]:
        """The true head orientation at ``t_ns`` (world from head, x,y,z,w; unit length)."""
        yaw, pitch = self.angles_rad(t_ns)
        cy, sy, cp, sp = math.cos(yaw / 2), math.sin(yaw / 2), math.cos(pitch / 2), math.sin(pitch / 2)
        # q = q_yaw(Y) * q_pitch(X)
        return (cy * sp, sy * cp, -sy * sp, cy * cp)

    def pose_at(self, t_ns: int) -> Pose:
        """The true head pose at ``t_ns`` (world from head, x,y,z,w)."""
        return Pose(self.orientation_at(t_ns))

    def angular_velocity(self, t_ns: int) -> tuple[float, float, float]:
        """World-frame angular velocity (rad/s): the yaw rate about +Y (pitch is constant)."""
        t = t_ns * 1e-9
        w = math.radians(self.yaw_deg) * 2 * math.pi * self.hz * math.cos(2 * math.pi * self.hz * t)
        return (0.0, w, 0.0)


_KEYS = {"yaw_deg": (0.0, 180.0), "hz": (0.0, 100.0), "rate_hz": (1.0, 10000.0), "pitch_deg": (-89.0, 89.0)}


def parse_synthetic(spec: str) -> SyntheticHead:
    """``synthetic:yaw_deg=20,hz=0.5,rate_hz=1000`` → SyntheticHead (WarpError naming the key)."""
    values = parse_spec_values(spec, _KEYS)
    return SyntheticHead(**values)


class SyntheticSource(SourceBase):
    """Pose samples of a :class:`SyntheticHead` on the monotonic clock, ``rate_hz`` a second, at
    instants ``period`` apart, each stamped with the instant it describes and delivered at that
    instant (like a sensor that measures at t: the pose is computed before the wait, so what the
    sample costs to build does not age it). Sleeps between samples (at most 10 ms at a time, so close() is
    seen soon), no spinning; when it wakes
    more than a period late it skips to the newest instant due (the skipped samples are lost, as
    a late driver would lose them)."""

    def __init__(self, head: SyntheticHead, clock=time.monotonic_ns) -> None:
        super().__init__()
        self.head, self._clock = head, clock

    def sample_at(self, t_ns: int) -> PoseSample:
        # plain floats, no Pose (whose checks cost a tenth of a millisecond on a loaded machine)
        return PoseSample(t_ns, self.head.orientation_at(t_ns), None, self.head.angular_velocity(t_ns))

    def __iter__(self) -> Iterator[PoseSample]:
        period = sample_period_ns(self.head.rate_hz)
        next_t = self._clock()
        sample = self.sample_at(next_t)
        while not self.closed:
            now = self._clock()
            if now < next_t:
                # nanosleep: wakes tens of microseconds sooner than an Event's timed wait
                time.sleep(min(next_t - now, 10_000_000) * 1e-9)
                continue
            if now >= next_t + period:           # woke a period or more late: the newest instant due
                next_t += (now - next_t) // period * period
                sample = self.sample_at(next_t)
            yield sample
            next_t += period
            sample = self.sample_at(next_t)


def open_tracker_source(spec: str):
    """The source ``spec`` names (see the module docstring); (source, SyntheticHead or None)."""
    if spec == "synthetic" or spec.startswith("synthetic:"):
        head = parse_synthetic(spec)
        return SyntheticSource(head), head
    if spec == "moves" or spec.startswith("moves:"):      # sudden turns, for --pattern rig
        from warp.daemon.moves import parse_moves
        head = parse_moves(spec)
        return SyntheticSource(head), head
    if spec.startswith("replay:"):
        trace = spec[len("replay:"):]
        if not trace:
            raise WarpError(f"--tracker {spec}", "name a trace file after replay:")
        return open_source(trace), None
    if spec in ("dk1", "dk2") or spec.startswith("serial:"):
        return open_source(spec), None
    raise WarpError(f"--tracker {spec}", "must be synthetic[:SPEC], moves[:SPEC], replay:TRACE, serial:URL?framing=..., dk1 or dk2")


def check_tracker_spec(spec: str) -> SyntheticHead | None:
    """Check ``spec`` without opening its device (the tracker's process opens it): a WarpError
    naming what is wrong; the synthetic head for ``synthetic:`` and ``moves:``, else None."""
    if spec == "synthetic" or spec.startswith("synthetic:"):
        return parse_synthetic(spec)
    if spec == "moves" or spec.startswith("moves:"):
        from warp.daemon.moves import parse_moves
        return parse_moves(spec)
    if spec.startswith("replay:"):
        from devices.files import file_problem

        trace = spec[len("replay:"):].split("?", 1)[0]
        if not trace:
            raise WarpError(f"--tracker {spec}", "name a trace file after replay:")
        if (problem := file_problem(trace, "trace file")):
            raise WarpError(f"--tracker {spec}", problem)
        return None
    if spec in ("dk1", "dk2") or spec.startswith("serial:"):
        return None
    raise WarpError(f"--tracker {spec}", "must be synthetic[:SPEC], moves[:SPEC], replay:TRACE, serial:URL?framing=..., dk1 or dk2")


def start_tracker(source, stale_after_ns: int = 100_000_000) -> Tracker:
    """A running Tracker over ``source`` (on a thread of this process)."""
    return Tracker(source, stale_after_ns=stale_after_ns).start()


class PoseAgeLog:
    """How old the pose sample was when the refresh loop read it (host now - the instant the
    sample describes, ns), one entry per read (per refresh; per band with ``--continuous``), the
    last ``capacity`` kept. :meth:`summary` gives ``pose_age_ms`` {p50, p99, mean, max}."""

    def __init__(self, capacity: int = 65536) -> None:
        self._ages = np.zeros(int(capacity), np.int64)
        self.count = 0

    def add(self, age_ns: int) -> None:
        self._ages[self.count % len(self._ages)] = age_ns
        self.count += 1

    def summary(self, last: int | None = None) -> dict:
        n = min(self.count, len(self._ages))
        idx = (self.count - n + np.arange(n)) % len(self._ages)
        if last is not None:
            idx = idx[-last:] if last > 0 else idx[:0]
        return percentiles_ms(self._ages[idx])
