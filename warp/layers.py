"""Layers composited after the warp: head-locked quads and a near-field layer.

The article: 2-D overlays "must be drawn or composited in after the warp operation, to prevent
them from incorrectly moving as the view parameters change", and near-field objects (hands, a
weapon) are best "rendered as a separate plane, to be composited in after the warp".

Every layer follows the compositor's layer interface (warp/compositor.py)::

    render(self, display, pose_start, pose_end, target, *, scissor=None) -> None

and alpha-blends into the target in linear light (the target is sRGB). Layer images are RGBA8
sRGB-encoded with straight alpha, row 0 = top; they are converted to premultiplied alpha once,
on upload (through warp.gpu.EyeTextures, so the row flip stays in one place), so that linear
filtering does not bleed the colour of transparent texels into edges.

* :class:`HeadLockedQuad`: a textured rectangle given in the display eye's own space (metres);
  no pose enters its projection, so it covers the same pixels whatever the warp does.
* :class:`NearFieldLayer`: its own eye buffer (colour with alpha; depth optional and unused),
  warped rotation-only from its render pose to the display poses, the rotation clamped to
  ``max_angle_deg`` so that the held object lags at most that much behind the head; position
  is ignored (no parallax inside the layer, so no silhouette smears).
"""

from __future__ import annotations

import math

import moderngl
import numpy as np
from scipy.spatial.transform import Rotation

from devices.pose import Pose
from warp.errors import WarpError
from warp.eye import DisplaySpec, EyeBuffer, Fov
from warp.gpu import DisplayTarget, EyeTextures, Rect, fullscreen_vao, load_program
from warp.scan import gl_scan_coefficients
from warp.color import linear_to_srgb, srgb_to_linear
from warp.scene import projection_matrix

__all__ = ["HeadLockedQuad", "NearFieldLayer", "premultiply", "clamp_rotation"]

_ANY_FOV = Fov.from_degrees(-45, 45, 45, -45)  # EyeTextures wants one; quads do not use it


def premultiply(rgba: np.ndarray) -> np.ndarray:
    """Straight-alpha sRGB RGBA8 → premultiplied (in linear light) sRGB RGBA8, same shape."""
    if rgba.ndim != 3 or rgba.shape[2] != 4 or rgba.dtype != np.uint8:
        raise WarpError("layer", f"image must be (H, W, 4) uint8 RGBA, got {rgba.shape} {rgba.dtype}")
    a = rgba[..., 3:4] / 255.0
    lin = srgb_to_linear(rgba[..., :3] / 255.0) * a
    out = np.empty_like(rgba)
    out[..., :3] = np.round(linear_to_srgb(lin) * 255.0).astype(np.uint8)
    out[..., 3] = rgba[..., 3]
    return out


def clamp_rotation(rotation: Rotation, max_angle_deg: float) -> Rotation:
    """``rotation`` scaled down along its own axis to at most ``max_angle_deg``."""
    rv = rotation.as_rotvec()
    angle = float(np.linalg.norm(rv))
    limit = math.radians(max_angle_deg)
    return Rotation.from_rotvec(rv * (limit / angle)) if angle > limit else rotation


def _blend_into(ctx: moderngl.Context, target: DisplayTarget, scissor: Rect | None) -> None:
    target.use(scissor)
    ctx.disable(moderngl.DEPTH_TEST | moderngl.CULL_FACE)
    ctx.enable(moderngl.BLEND)
    ctx.blend_func = moderngl.ONE, moderngl.ONE_MINUS_SRC_ALPHA


def _restore(ctx: moderngl.Context) -> None:
    ctx.blend_func = moderngl.DEFAULT_BLENDING
    ctx.disable(moderngl.BLEND)


class HeadLockedQuad:
    """A textured quad fixed to the display eye.

    ``image``: (H, W, 4) uint8 sRGB straight-alpha RGBA, row 0 = top. ``center_m``: the quad's
    centre in eye space (OpenXR: -Z forward, metres). ``size_m``: (width, height) metres.
    ``orientation``: eye-from-quad quaternion (x, y, z, w); the identity faces the eye.
    ``opacity``: 0..1, multiplies the image's alpha. ``eye_offset_m``: where this eye sits in
    the frame ``center_m`` is given in (e.g. ``(-ipd/2, 0, 0)`` for the left eye when the quad
    is placed relative to the head centre), so that one quad gives each eye its own view and
    the pair has the disparity of its distance; default: ``center_m`` is in this eye's space.
    """

    def __init__(self, ctx: moderngl.Context, image: np.ndarray, *, center_m: tuple[float, float, float] = (0.0, 0.0, -1.0), size_m: tuple[float, float] = (0.4, 0.3), orientation: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 1.0), opacity: float = 1.0, eye_offset_m: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> None:
        if len(size_m) != 2 or not all(math.isfinite(v) and v > 0 for v in size_m):
            raise WarpError("size_m", f"must be two positive numbers of metres, got {size_m!r}")
        for name, v in (("center_m", center_m), ("eye_offset_m", eye_offset_m)):
            if len(v) != 3 or not all(math.isfinite(x) for x in v):
                raise WarpError(name, f"must be three finite numbers of metres, got {v!r}")
        if not 0.0 <= opacity <= 1.0:
            raise WarpError("opacity", f"must be within 0..1, got {opacity!r}")
        self.ctx = ctx
        self.opacity = float(opacity)
        self._texture = EyeTextures(ctx, EyeBuffer(premultiply(image), Pose(), _ANY_FOV))
        rot = Rotation.from_quat(orientation).as_matrix()
        c = np.asarray(center_m, dtype=float) - np.asarray(eye_offset_m, dtype=float)
        hw, hh = size_m[0] / 2.0, size_m[1] / 2.0
        rows = []
        for sx, sy in ((-1, -1), (1, -1), (1, 1), (-1, -1), (1, 1), (-1, 1)):
            p = c + rot @ np.array([sx * hw, sy * hh, 0.0])
            rows.append([*p, (sx + 1) / 2.0, (sy + 1) / 2.0])  # v = 0 is the image's bottom row in GL
        self.program = load_program(ctx, "layer_quad")
        self._vbo = ctx.buffer(np.asarray(rows, dtype="f4").tobytes())
        self._vao = ctx.vertex_array(self.program, [(self._vbo, "3f 2f", "in_position", "in_uv")])

    def render(self, display: DisplaySpec, pose_start: Pose, pose_end: Pose | None, target: DisplayTarget, *, scissor: Rect | None = None) -> None:
        """Blend the quad into ``target`` (inside ``scissor``); the poses are not used."""
        p = self.program
        p["u_projection"].write(np.ascontiguousarray(projection_matrix(display.fov).T, dtype="f4").tobytes())
        p["u_opacity"].value = self.opacity
        self._texture.color.use(0)
        p["u_color"].value = 0
        _blend_into(self.ctx, target, scissor)
        try:
            self._vao.render(moderngl.TRIANGLES)
        finally:
            _restore(self.ctx)

    def release(self) -> None:
        for obj in (self._vao, self._vbo, self.program, self._texture):
            obj.release()


class NearFieldLayer:
    """A near-field eye buffer (hands, weapon) composited after the warp with a rotation-only
    warp whose angle is clamped to ``max_angle_deg`` (0: fully head-locked; large: a plain
    rotation warp of the layer). ``eye.color`` alpha marks where the layer has content."""

    def __init__(self, ctx: moderngl.Context, eye: EyeBuffer, *, max_angle_deg: float = 5.0) -> None:
        if not (math.isfinite(max_angle_deg) and 0.0 <= max_angle_deg <= 180.0):
            raise WarpError("max_angle_deg", f"must be within 0..180 degrees, got {max_angle_deg!r}")
        self.ctx = ctx
        self.max_angle_deg = float(max_angle_deg)
        self._texture = EyeTextures(ctx, EyeBuffer(premultiply(eye.color), eye.pose, eye.fov))
        self.program = load_program(ctx, "layer_near_field")
        self._vao = fullscreen_vao(ctx, self.program)

    @property
    def pose(self) -> Pose:
        """The pose the layer was rendered at (world from eye)."""
        return self._texture.pose

    def update(self, eye: EyeBuffer) -> None:
        """A new near-field frame of the same size."""
        self._texture.update(EyeBuffer(premultiply(eye.color), eye.pose, eye.fov))

    def rotation_for(self, display_pose: Pose) -> Rotation:
        """Layer-eye-from-display-eye rotation, clamped to ``max_angle_deg``."""
        return clamp_rotation(self.pose.rotation.inv() * display_pose.rotation, self.max_angle_deg)

    def render(self, display: DisplaySpec, pose_start: Pose, pose_end: Pose | None, target: DisplayTarget, *, scissor: Rect | None = None) -> None:
        """Blend the layer into ``target`` (inside ``scissor``), warped to the display poses."""
        m0 = self.rotation_for(pose_start)
        m1 = m0 if pose_end is None else self.rotation_for(pose_end)
        rv = (m0.inv() * m1).as_rotvec()
        angle = float(np.linalg.norm(rv))
        axis = rv / angle if angle > 0.0 else np.array([0.0, 0.0, 1.0])
        p = self.program
        p["u_display_size"].value = (float(target.width), float(target.height))
        p["u_display_tan"].value = display.fov.tangents()
        p["u_source_tan"].value = self._texture.fov.tangents()
        p["u_scan"].value = gl_scan_coefficients(target.width, target.height, display.scan_direction)
        p["u_m0"].write(np.ascontiguousarray(m0.as_matrix().T, dtype="f4").tobytes())
        p["u_axis_angle"].value = (*axis.tolist(), angle)
        self._texture.color.use(0)
        p["u_color"].value = 0
        _blend_into(self.ctx, target, scissor)
        try:
            self._vao.render(moderngl.TRIANGLES, vertices=3)
        finally:
            _restore(self.ctx)

    def release(self) -> None:
        for obj in (self._vao, self.program, self._texture):
            obj.release()
