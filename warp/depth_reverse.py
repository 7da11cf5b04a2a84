"""Positional time warp with depth, reverse: a bounded epipolar search per display pixel.

For each displayed pixel the fragment shader walks the display ray from ``near_m`` out to
infinity (uniform steps in inverse depth, which are near-uniform steps along the ray's
epipolar line in the source image), looks for the first point where the ray passes behind the
source's depth, and refines it by bisection. A crossing where the ray jumps from in front of a
far surface to behind a near one is a depth edge (the display sees what the source hid): the
pixel is filled from the background side of the edge instead of stretching the foreground
across it. Display poses are interpolated per scanline (slerp of orientation, lerp of
position), exactly as in the forward depth warp (:func:`warp.depth_forward.positional_params`).

Options: ``steps`` (most linear search steps, default 32), ``step_px`` (the linear search
steps this many source pixels along the ray's epipolar segment, default 1.0, so short segments,
i.e. small translations, take few steps; long ones are capped at ``steps``), ``refine``
(bisection steps, default 6),
``near_m`` (the nearest depth searched, metres, default 0.25), ``edge="black"|"clamp"``,
``max_translation_m`` (clamp of the positional correction, metres, None = none).
"""

from __future__ import annotations

import moderngl
import numpy as np

from devices.pose import Pose
from warp.depth_forward import MAX_DEPTH_M, check_common_options, positional_params
from warp.errors import WarpError
from warp.eye import DisplaySpec
from warp.gpu import DisplayTarget, EyeTextures, Rect, fullscreen_vao, load_program
from warp.scan import gl_scan_coefficients

__all__ = ["ReverseDepthWarp"]

EDGE_RATIO = 0.03
"""After refinement, a crossing is a depth edge when the surface depth jumps nearer by more than
this fraction across it and the ray is still that far behind the nearer surface."""
EDGE_STEP_TEXELS = 2.0
"""How far past a depth edge the background colour is read (MSAA-blended edge texels are skipped)."""


def _mat3(m: np.ndarray) -> bytes:
    return np.ascontiguousarray(m.T, dtype="f4").tobytes()  # GLSL mat3 is column-major


class ReverseDepthWarp:
    """The per-pixel epipolar search warp (see the module docstring for the options)."""

    def __init__(self, ctx: moderngl.Context, *, steps: int = 32, step_px: float = 1.0, refine: int = 6, near_m: float = 0.25, edge: str = "black", max_translation_m: float | None = None) -> None:
        if int(steps) != steps or not 1 <= steps <= 512:
            raise WarpError("steps", f"must be an integer 1..512, got {steps!r}")
        if not (isinstance(step_px, (int, float)) and 0.1 <= step_px <= 1000.0):
            raise WarpError("step_px", f"must be a number of source pixels within 0.1..1000, got {step_px!r}")
        if int(refine) != refine or not 0 <= refine <= 32:
            raise WarpError("refine", f"must be an integer 0..32, got {refine!r}")
        if not (isinstance(near_m, (int, float)) and 0.0 < near_m < 1e4):
            raise WarpError("near_m", f"must be a positive number of metres, got {near_m!r}")
        check_common_options(edge, max_translation_m)
        self.ctx = ctx
        self.steps, self.step_px, self.refine, self.near_m = int(steps), float(step_px), int(refine), float(near_m)
        self.edge, self.max_translation_m = edge, max_translation_m
        self.program = load_program(ctx, "depth_reverse", STEPS=self.steps, REFINE=self.refine, EDGE_CLAMP=edge == "clamp", MAX_DEPTH_M=f"{MAX_DEPTH_M:.1f}")
        self.vao = fullscreen_vao(ctx, self.program)

    def render(self, source: EyeTextures, display: DisplaySpec, pose_start: Pose, pose_end: Pose | None, target: DisplayTarget, *, scissor: Rect | None = None) -> None:
        """Warp ``source`` into ``target`` (inside ``scissor``); see warp.compositor for the contract.
        Needs ``source.depth``."""
        if source.depth is None:
            raise WarpError("reverse depth warp", "the eye buffer has no depth")
        if target.size != (display.width_px, display.height_px):
            raise WarpError("display", f"target is {target.width}x{target.height}, display spec {display.width_px}x{display.height_px}")
        m0, axis_angle, c0, c1 = positional_params(source.pose, pose_start, pose_end, self.max_translation_m)
        p = self.program
        p["u_display_size"].value = (float(target.width), float(target.height))
        p["u_display_tan"].value = display.fov.tangents()
        p["u_source_tan"].value = source.fov.tangents()
        p["u_scan"].value = gl_scan_coefficients(target.width, target.height, display.scan_direction)
        p["u_m0"].write(_mat3(m0))
        p["u_axis_angle"].value = axis_angle
        p["u_c0"].value = tuple(c0.tolist())
        p["u_c1"].value = tuple(c1.tolist())
        p["u_w_near"].value = 1.0 / self.near_m
        p["u_edge_ratio"].value = EDGE_RATIO
        p["u_edge_step"].value = EDGE_STEP_TEXELS
        p["u_step_px"].value = self.step_px
        source.color.use(0)
        source.depth.use(1)
        p["u_color"].value = 0
        p["u_depth"].value = 1
        target.use(scissor)
        self.ctx.disable(moderngl.BLEND | moderngl.DEPTH_TEST)
        self.vao.render(moderngl.TRIANGLES, vertices=3)

    def release(self) -> None:
        self.vao.release()
        self.program.release()
