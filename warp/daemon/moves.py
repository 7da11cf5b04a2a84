"""A synthetic head that makes sudden turns, for ``warpd serve --tracker moves[:SPEC]`` with
``--pattern rig``: what a photodiode + IMU rig measures (docs/measure.md), with a closed form.

The head is still, turns ``amp_deg`` about +Y (left) in ``move_ms`` along a minimum-jerk profile
(``amp (10 u^3 - 15 u^4 + 6 u^5)``, ``u`` the fraction of the turn), holds, and turns back
``every_s`` later; on the monotonic clock, period ``2 every_s``. SPEC: ``amp_deg`` (default 20),
``every_s`` (0.77: not a multiple of common refresh periods, so the onsets fall at every phase of
the display's refresh), ``move_ms`` (150), ``rate_hz`` (samples, 1000). It has the interface of
:class:`warp.daemon.trackers.SyntheticHead` (``pose_at``, ``angular_velocity``, ``rate_hz``), so
:class:`warp.daemon.trackers.SyntheticSource` samples it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from devices.pose import Pose
from warp.errors import WarpError

__all__ = ["MovesHead", "parse_moves"]


@dataclass(frozen=True, slots=True)
class MovesHead:
    amp_deg: float = 20.0
    every_s: float = 0.77
    move_ms: float = 150.0
    rate_hz: float = 1000.0

    def _phase(self, t_ns: int) -> tuple[float, int]:
        """(seconds since the current turn started, +1 turning out / -1 turning back)."""
        every_ns = int(round(self.every_s * 1e9))
        k, r = divmod(int(t_ns), every_ns)
        return r * 1e-9, (1 if k % 2 == 0 else -1)

    def yaw_deg(self, t_ns: int) -> float:
        """Yaw about +Y at ``t_ns`` (degrees, 0 or ``amp_deg`` at rest)."""
        s, sign = self._phase(t_ns)
        u = min(1.0, s / (self.move_ms * 1e-3))
        p = u ** 3 * (10 - 15 * u + 6 * u * u)
        return self.amp_deg * (p if sign > 0 else 1.0 - p)

    def yaw_rate_dps(self, t_ns: int) -> float:
        """d yaw / dt at ``t_ns`` (deg/s)."""
        s, sign = self._phase(t_ns)
        d = self.move_ms * 1e-3
        u = s / d
        if u >= 1.0:
            return 0.0
        return sign * self.amp_deg / d * 30 * u * u * (1 - u) ** 2

    def onset_ns(self, t_ns: int, threshold_deg: float) -> int:
        """When the turn under way at ``t_ns`` (or the last one) has covered ``threshold_deg`` from
        rest (ns; the closed form inverted by bisection to under 1 ns)."""
        every_ns = int(round(self.every_s * 1e9))
        start = (int(t_ns) // every_ns) * every_ns
        lo, hi = 0.0, 1.0
        for _ in range(64):
            mid = 0.5 * (lo + hi)
            if self.amp_deg * mid ** 3 * (10 - 15 * mid + 6 * mid * mid) < threshold_deg:
                lo = mid
            else:
                hi = mid
        return start + int(round(hi * self.move_ms * 1e6))

    def orientation_at(self, t_ns: int) -> tuple[float, float, float, float]:
        """The true head orientation at ``t_ns`` (world from head, x,y,z,w): a yaw about +Y."""
        half = math.radians(self.yaw_deg(t_ns)) / 2
        return (0.0, math.sin(half), 0.0, math.cos(half))

    def pose_at(self, t_ns: int) -> Pose:
        return Pose(self.orientation_at(t_ns))

    def angular_velocity(self, t_ns: int) -> tuple[float, float, float]:
        """World-frame angular velocity (rad/s), about +Y."""
        return (0.0, math.radians(self.yaw_rate_dps(t_ns)), 0.0)


_KEYS = {"amp_deg": (0.1, 90.0), "every_s": (0.2, 60.0), "move_ms": (10.0, 2000.0), "rate_hz": (1.0, 10000.0)}


def parse_moves(spec: str) -> MovesHead:
    """``moves:amp_deg=20,every_s=0.77,move_ms=150,rate_hz=1000`` → MovesHead (WarpError naming the key)."""
    from warp.daemon.spec import parse_spec_values

    values = parse_spec_values(spec, _KEYS)
    head = MovesHead(**values)
    if head.move_ms * 1e-3 >= head.every_s:
        raise WarpError(f"--tracker {spec}", "move_ms must be shorter than every_s")
    return head
