"""``warpd serve --pattern rig``: what the daemon shows while no client has sent a frame, for a
photodiode + IMU latency rig (``vr-latency measure-rig``, docs/measure.md).

``rig``: a gradient fixed in the world, its linear-light brightness affine in world yaw
(``0.5 - yaw / RIG_SPAN_DEG``, clipped to 0..1, sRGB-encoded), the same on every row. It is an
eye buffer rendered once at the identity head pose over a field of view wider than the panel's by
:data:`RIG_MARGIN_DEG` each side, and the daemon warps it to each refresh's head pose like any
client frame: a photodiode anywhere on the panel then reads a brightness affine in the head's
yaw, as the panel shows it (same warp, same photon times).

The yaw of a ray with tangent ``x`` (``(x, y, -1)`` in the eye's frame) is ``atan(x)`` whatever
its row, so the image's columns carry the gradient.
"""

from __future__ import annotations

import math

import numpy as np

from devices.pose import IDENTITY
from warp.color import linear_to_srgb
from warp.errors import WarpError
from warp.eye import EyeBuffer, Fov

__all__ = ["PATTERNS", "RIG_MARGIN_DEG", "RIG_SPAN_DEG", "pattern_frame", "rig_buffer", "rig_image"]

PATTERNS = ("rig",)
RIG_SPAN_DEG = 60.0
"""World yaw (degrees) over which the rig gradient goes from white to black: a head turning
within +-30 degrees of where it started keeps the photodiode in the linear range."""
RIG_MARGIN_DEG = 35.0
"""The pattern's buffer covers the panel's field of view plus this much yaw each side (degrees,
the horizontal half-angle capped at 80), so turning the head does not look past its edge."""


def rig_image(width: int, height: int, fov: Fov, span_deg: float = RIG_SPAN_DEG) -> np.ndarray:
    """(height, width, 4) uint8 RGBA sRGB: the rig gradient over ``fov``."""
    left, right = math.tan(fov.left), math.tan(fov.right)
    x = left + (np.arange(width) + 0.5) / width * (right - left)
    yaw_deg = -np.degrees(np.arctan(x))          # a ray to the right (+x) is a yaw to the right (negative about +Y)
    light = np.clip(0.5 + yaw_deg / span_deg, 0.0, 1.0)
    v = np.rint(linear_to_srgb(light) * 255).astype(np.uint8)
    img = np.empty((height, width, 4), np.uint8)
    img[..., :3] = v[None, :, None]
    img[..., 3] = 255
    return img


def rig_buffer(panel_fov: Fov, width: int, height: int, eye_pose=IDENTITY) -> EyeBuffer:
    """The rig pattern as an eye buffer at ``eye_pose`` (the eye's pose at the identity head), over
    the panel's fov widened by RIG_MARGIN_DEG left and right; ``width`` x ``height`` pixels."""
    m = math.radians(RIG_MARGIN_DEG)
    cap = math.radians(80.0)
    fov = Fov(max(panel_fov.left - m, -cap), min(panel_fov.right + m, cap), panel_fov.up, panel_fov.down)
    return EyeBuffer(rig_image(width, height, fov), eye_pose, fov)


def pattern_frame(daemon, name: str):
    """A client-frame stand-in holding pattern ``name`` for both eyes, on ``daemon``'s GL context."""
    from warp.daemon.clients import ClientFrame
    from warp.eye import eye_pose
    from warp.gpu import EyeTextures

    if name not in PATTERNS:
        raise WarpError("--pattern", f"must be one of {', '.join(PATTERNS)}, got {name!r}")
    spec = daemon.spec
    w, h = 2 * spec.width_px, spec.height_px
    return ClientFrame([EyeTextures(daemon.ctx, rig_buffer(spec.fov, w, h, eye_pose(IDENTITY, e))) for e in range(2)])
