"""Limits on how far a frame is warped: a translation clamp and a maximum warp distance in time.

The article warps a frame by at most "30 or 40 milliseconds" of head motion; m2p's default is
40 ms. Past it, the pose the warp aims at stops moving away from the render pose (held at the
40 ms point of the render → display arc) and the image fades linearly to black over
``fade_ns``. The translation clamp limits how far the eye may move from the render position
in a positional (depth) warp, which bounds the smears at silhouettes.

Ages are int nanoseconds: pose age = photon time of the scanline − the time of the render pose.
Pure functions: nothing here reads a clock.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from devices.pose import Pose, slerp
from warp.errors import WarpError

__all__ = ["WarpLimits", "DEFAULT_LIMITS", "limit_pose", "fade_gain"]


@dataclass(frozen=True, slots=True)
class WarpLimits:
    """``max_age_ns``: warp no further than this (default 40 ms); ``fade_ns``: then fade to black
    over this long (default 20 ms); ``max_translation_m``: largest eye displacement from the
    render position a warp is given (default 0.1 m; None = unlimited)."""

    max_age_ns: int = 40_000_000
    fade_ns: int = 20_000_000
    max_translation_m: float | None = 0.1

    def __post_init__(self) -> None:
        if self.max_age_ns <= 0:
            raise WarpError("max_age_ns", f"must be positive, got {self.max_age_ns}")
        if self.fade_ns < 0:
            raise WarpError("fade_ns", f"must be >= 0, got {self.fade_ns}")
        if self.max_translation_m is not None and self.max_translation_m < 0:
            raise WarpError("max_translation_m", f"must be >= 0 or None, got {self.max_translation_m}")


DEFAULT_LIMITS = WarpLimits()


def limit_pose(render_pose: Pose, display_pose: Pose, age_ns: int, limits: WarpLimits = DEFAULT_LIMITS) -> Pose:
    """The pose the warp should aim at: ``display_pose`` pulled back along the render → display
    arc to ``max_age_ns`` when the pose is older than that, and its position clamped to
    ``max_translation_m`` from the render position."""
    pose = display_pose
    if age_ns > limits.max_age_ns:
        pose = slerp(render_pose, display_pose, limits.max_age_ns / age_ns)
    if limits.max_translation_m is not None:
        d = np.asarray(pose.position) - np.asarray(render_pose.position)
        n = float(np.linalg.norm(d))
        if n > limits.max_translation_m:
            p = np.asarray(render_pose.position) + d * (limits.max_translation_m / n)
            pose = Pose(pose.orientation, tuple(p))
    return pose


def fade_gain(age_ns: int, limits: WarpLimits = DEFAULT_LIMITS) -> float:
    """Brightness 1.0 up to ``max_age_ns``, falling linearly to 0.0 at ``max_age_ns + fade_ns``."""
    over = age_ns - limits.max_age_ns
    if over <= 0:
        return 1.0
    if limits.fade_ns == 0:
        return 0.0
    return float(max(0.0, 1.0 - over / limits.fade_ns))
