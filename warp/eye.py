"""What the compositor takes and targets: fields of view, eye buffers and the display.

Angles are radians inside (degrees only at config and command-line edges). Images are
numpy arrays addressed as displayed: row 0 is the top scanline.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from fractions import Fraction

import numpy as np

from configs.headsets import SCAN_DIRECTIONS, load_headset
from devices.pose import Pose, rotate_vector
from warp.errors import WarpError
from warp.pacing import VsyncClock, period_ns

__all__ = ["Fov", "EyeBuffer", "DisplaySpec", "SCAN_DIRECTIONS", "linear_depth_from_window", "check_depth_range",
           "IPD_M", "eye_pose"]

IPD_M = 0.064
"""Default interpupillary distance, metres: the daemon's, the client library's and the view
generators' eye separation."""


def eye_pose(head: Pose, eye: int, ipd_m: float = IPD_M) -> Pose:
    """World-from-eye pose of eye ``eye`` (0 left, 1 right) of a world-from-head pose: the head's
    orientation, moved -/+ ``ipd_m``/2 (metres) along the head's +X."""
    dx = (-0.5 if eye == 0 else 0.5) * ipd_m
    ox, oy, oz = rotate_vector(head.orientation, (dx, 0.0, 0.0))
    px, py, pz = head.position
    return Pose(head.orientation, (px + ox, py + oy, pz + oz))


@dataclass(frozen=True, slots=True)
class Fov:
    """Four tangent-space angles like ``XrFovf``, radians: left < 0 < right, down < 0 < up."""

    left: float
    right: float
    up: float
    down: float

    def __post_init__(self) -> None:
        lim = math.pi / 2
        if not (-lim < self.left < self.right < lim and -lim < self.down < self.up < lim):
            raise WarpError("fov", f"need -90 < left < right < 90 and -90 < down < up < 90 degrees, got {self.degrees()}")

    @classmethod
    def from_degrees(cls, left: float, right: float, up: float, down: float) -> "Fov":
        return cls(*(math.radians(v) for v in (left, right, up, down)))

    def degrees(self) -> tuple[float, float, float, float]:
        return tuple(math.degrees(v) for v in (self.left, self.right, self.up, self.down))

    def tangents(self) -> tuple[float, float, float, float]:
        """tan of (left, right, up, down); left and down negative."""
        return tuple(math.tan(v) for v in (self.left, self.right, self.up, self.down))


def check_depth_range(near_m: float, far_m: float, where: str = "depth range") -> tuple[float, float]:
    """(near, far) in metres as floats, or a WarpError at ``where``: need 0 < near < far < inf."""
    near, far = float(near_m), float(far_m)
    if not (math.isfinite(near) and math.isfinite(far) and 0.0 < near < far):
        raise WarpError(where, f"need 0 < near < far (finite metres), got near {near_m!r}, far {far_m!r}")
    return near, far


def linear_depth_from_window(window: np.ndarray, near_m: float, far_m: float) -> np.ndarray:
    """GL window depth → linear depth, float32 metres along -Z of the eye.

    ``window`` holds depth-buffer values in [0, 1] written with the standard OpenGL perspective
    projection (the ``projection_matrix`` of ``warp.scene``: clip ``z = -(f+n)/(f-n) z_e -
    2fn/(f-n)``, ``w = -z_e``) and the default ``glDepthRange(0, 1)``, near plane ``near_m`` and
    far plane ``far_m`` metres. With ``z_ndc = 2 window - 1`` the distance is
    ``2 n f / ((f + n) - z_ndc (f - n))``: 0 maps to ``near_m``, 1 to ``far_m``. Computed in
    float64. Raises WarpError for a bad range or values outside [0, 1] (NaN included).
    """
    near, far = check_depth_range(near_m, far_m)
    d = np.asarray(window, dtype=np.float64)
    bad = ~((d >= 0.0) & (d <= 1.0))
    if bad.any():
        idx = np.argwhere(bad)[0]
        at = ", ".join(str(int(i)) for i in idx)
        raise WarpError("window depth", f"values must lie in [0, 1], found {float(d[tuple(idx)])!r} at index [{at}]")
    z_ndc = 2.0 * d - 1.0
    return (2.0 * near * far / ((far + near) - z_ndc * (far - near))).astype(np.float32)


@dataclass(frozen=True)
class EyeBuffer:
    """One rendered eye: colour (H, W, 4) uint8 RGBA, sRGB-encoded, row 0 top; optional depth
    (H, W) float32 linear metres along -Z of the eye (view-space distance to the image plane);
    the world-from-eye pose it was rendered at; its field of view."""

    color: np.ndarray
    pose: Pose
    fov: Fov
    depth: np.ndarray | None = None

    def __post_init__(self) -> None:
        c = self.color
        if c.ndim != 3 or c.shape[2] != 4 or c.dtype != np.uint8:
            raise WarpError("eye buffer", f"colour must be (H, W, 4) uint8, got {c.shape} {c.dtype}")
        if self.depth is not None and self.depth.shape != c.shape[:2]:
            raise WarpError("eye buffer", f"depth {self.depth.shape} does not match colour {c.shape[:2]}")

    @property
    def size(self) -> tuple[int, int]:
        """(width, height) in pixels."""
        return self.color.shape[1], self.color.shape[0]


@dataclass(frozen=True)
class DisplaySpec:
    """The panel one eye is shown on: resolution (px), field of view, scan direction, and the
    refresh rate (Hz) that sets its frame period: :meth:`vsync_clock` gives its vsync times
    (:class:`warp.pacing.VsyncClock`, the rate held as the same fraction latency/ uses)."""

    width_px: int
    height_px: int
    fov: Fov
    scan_direction: str = "top-to-bottom"
    refresh_hz: float = 60.0
    name: str = field(default="custom", compare=False)

    def __post_init__(self) -> None:
        if self.width_px <= 0 or self.height_px <= 0:
            raise WarpError("display", f"size must be positive, got {self.width_px}x{self.height_px}")
        if self.scan_direction not in SCAN_DIRECTIONS:
            raise WarpError("display", f"scan direction must be one of {', '.join(SCAN_DIRECTIONS)}, got {self.scan_direction!r}")
        if not (math.isfinite(self.refresh_hz) and self.refresh_hz > 0):
            raise WarpError("display", f"refresh rate must be a positive number of Hz, got {self.refresh_hz!r}")

    @property
    def refresh(self) -> Fraction:
        """The refresh rate as a fraction (Hz), as the latency model holds it."""
        return Fraction(self.refresh_hz).limit_denominator(1_000_000)

    @property
    def period_ns(self) -> float:
        """One frame period, ns (:func:`warp.pacing.period_ns`)."""
        return period_ns(self.refresh)

    def vsync_clock(self, phase_ns: int = 0) -> VsyncClock:
        """This panel's vsync times, with a vsync at ``phase_ns``."""
        return VsyncClock(self.refresh, phase_ns)

    @classmethod
    def from_headset(cls, name: str) -> "DisplaySpec":
        """The display of a shipped headset config (``dk2``) or a headset TOML file, read with the
        one validated headset loader (:func:`configs.headsets.load_headset`): a bad value is a
        one-line :class:`configs.ConfigError` naming the file and key."""
        h = load_headset(name)
        h.require("display.width_px", "display.height_px", "display.fov_deg", "display.refresh_hz",
                  why="the compositor's display")
        fov = h.get("display.fov_deg")
        return cls(
            width_px=h.get("display.width_px"),
            height_px=h.get("display.height_px"),
            fov=Fov.from_degrees(fov["left"], fov["right"], fov["up"], fov["down"]),
            scan_direction=h.get("scanout.direction"),
            refresh_hz=h.get("display.refresh_hz"),
            name=h.label,
        )
