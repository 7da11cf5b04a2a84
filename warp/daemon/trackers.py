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
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass

from devices.pose import Pose
from devices.samples import PoseSample
from devices.source import SourceBase
from devices.sources import open_source
from devices.tracker import Tracker
from warp.errors import WarpError

__all__ = ["SyntheticHead", "SyntheticSource", "parse_synthetic", "open_tracker_source", "start_tracker"]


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

    def pose_at(self, t_ns: int) -> Pose:
        """The true head pose at ``t_ns`` (world from head, x,y,z,w)."""
        yaw, pitch = self.angles_rad(t_ns)
        cy, sy, cp, sp = math.cos(yaw / 2), math.sin(yaw / 2), math.cos(pitch / 2), math.sin(pitch / 2)
        # q = q_yaw(Y) * q_pitch(X)
        return Pose((cy * sp, sy * cp, -sy * sp, cy * cp))

    def angular_velocity(self, t_ns: int) -> tuple[float, float, float]:
        """World-frame angular velocity (rad/s): the yaw rate about +Y (pitch is constant)."""
        t = t_ns * 1e-9
        w = math.radians(self.yaw_deg) * 2 * math.pi * self.hz * math.cos(2 * math.pi * self.hz * t)
        return (0.0, w, 0.0)


_KEYS = {"yaw_deg": (0.0, 180.0), "hz": (0.0, 100.0), "rate_hz": (1.0, 10000.0), "pitch_deg": (-89.0, 89.0)}


def parse_synthetic(spec: str) -> SyntheticHead:
    """``synthetic:yaw_deg=20,hz=0.5,rate_hz=1000`` → SyntheticHead (WarpError naming the key)."""
    body = spec.partition(":")[2]
    values: dict[str, float] = {}
    for part in filter(None, (p.strip() for p in body.split(","))):
        key, sep, raw = part.partition("=")
        if not sep or key not in _KEYS:
            raise WarpError(f"--tracker {spec}", f"expected key=value with keys {', '.join(_KEYS)}, got {part!r}")
        try:
            v = float(raw)
        except ValueError:
            raise WarpError(f"--tracker {spec}", f"{key} must be a number, got {raw!r}") from None
        lo, hi = _KEYS[key]
        if not (math.isfinite(v) and lo <= v <= hi):
            raise WarpError(f"--tracker {spec}", f"{key} must be in [{lo:g}, {hi:g}], got {raw}")
        values[key] = v
    return SyntheticHead(**values)


class SyntheticSource(SourceBase):
    """Pose samples of a :class:`SyntheticHead` on the monotonic clock, ``rate_hz`` a second,
    stamped with the instant they describe (sleeps between samples; no spinning)."""

    def __init__(self, head: SyntheticHead, clock=time.monotonic_ns) -> None:
        super().__init__()
        self.head, self._clock = head, clock
        self._wake = threading.Event()

    def _close(self) -> None:
        self._wake.set()

    def __iter__(self) -> Iterator[PoseSample]:
        period = int(1e9 / self.head.rate_hz)
        next_t = self._clock()
        while not self.closed:
            now = self._clock()
            if now < next_t:
                self._wake.wait((next_t - now) * 1e-9)
                continue
            p = self.head.pose_at(now)
            yield PoseSample(now, p.orientation, None, self.head.angular_velocity(now))
            next_t += period
            if next_t < now - 10 * period:  # fell far behind (suspended): do not burst
                next_t = now + period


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


def start_tracker(source, stale_after_ns: int = 100_000_000) -> Tracker:
    """A running Tracker over ``source``."""
    return Tracker(source, stale_after_ns=stale_after_ns).start()
