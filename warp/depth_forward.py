"""Positional time warp with depth, forward: the source as a height field of triangles.

A grid of triangles at a fraction of the source resolution (``cell_px`` source pixels per cell)
covers the eye buffer; every vertex is unprojected with its depth at the render pose and
re-projected at the display pose of the scanline it lands on (poses interpolated per scanline:
slerp of orientation, lerp of position, like the rotation warp); the depth test resolves
overlaps. One draw call, no vertex buffer (positions from ``gl_VertexID``). Across depth
edges the triangles stretch (the article's "smears"): :mod:`warp.depth_reverse` avoids that.

Also here: :func:`positional_params`, the per-frame uniforms both depth warps share.
"""

from __future__ import annotations

import math

import moderngl
import numpy as np

from devices.pose import Pose
from warp.errors import WarpError
from warp.eye import DisplaySpec
from warp.gpu import DisplayTarget, EyeTextures, Rect, load_program
from warp.rotation import EDGES, warp_matrix
from warp.scan import gl_scan_coefficients

__all__ = ["ForwardDepthWarp", "PositionalParams", "positional_params", "check_common_options", "MAX_DEPTH_M"]

CLIP_NEAR_M = 0.01
CLIP_FAR_M = 10_000.0
MAX_DEPTH_M = 5_000.0
"""Depth at or beyond this, and depth without data (<= 0, NaN, inf), is treated as this far:
the sky of a captured frame warps like the rotation-only warp."""

PositionalParams = tuple[np.ndarray, tuple[float, float, float, float], np.ndarray, np.ndarray]
"""(m0, axis_angle, c0, c1): source-eye-from-display-eye rotation at the first scanline (3x3),
the display rotation from first to last scanline as (axis in the first scanline's eye frame,
angle radians), and the display eye's position in the source eye frame (metres) at the first
and last scanline."""


def positional_params(source_pose: Pose, pose_start: Pose, pose_end: Pose | None, max_translation_m: float | None = None) -> PositionalParams:
    """The uniforms of a positional warp from the render pose to the display poses; each
    positional offset is clamped to ``max_translation_m`` metres (None: no clamp)."""
    end = pose_start if pose_end is None else pose_end
    m0 = warp_matrix(source_pose, pose_start)
    rv = (pose_start.rotation.inv() * end.rotation).as_rotvec()
    angle = float(np.linalg.norm(rv))
    axis = rv / angle if angle > 0.0 else np.array([0.0, 0.0, 1.0])
    rs_t = source_pose.rotation.as_matrix().T
    cs = []
    for pose in (pose_start, end):
        c = rs_t @ (np.asarray(pose.position) - np.asarray(source_pose.position))
        n = float(np.linalg.norm(c))
        if max_translation_m is not None and n > max_translation_m:
            c = c * (max_translation_m / n)
        cs.append(c)
    return m0, (*axis.tolist(), angle), cs[0], cs[1]


def check_common_options(edge: str, max_translation_m: float | None) -> None:
    """Validate the options every depth warp shares (WarpError naming the option)."""
    if edge not in EDGES:
        raise WarpError("edge", f"must be one of {', '.join(EDGES)}, got {edge!r}")
    if max_translation_m is not None and not (math.isfinite(max_translation_m) and max_translation_m >= 0.0):
        raise WarpError("max_translation_m", f"must be a finite number of metres >= 0 or None, got {max_translation_m!r}")


def _mat3(m: np.ndarray) -> bytes:
    return np.ascontiguousarray(m.T, dtype="f4").tobytes()  # GLSL mat3 is column-major


def _grid_indices(gx: int, gy: int) -> np.ndarray:
    """Two triangles per cell of a gx x gy vertex grid (row-major vertex ids)."""
    i, j = np.meshgrid(np.arange(gx - 1), np.arange(gy - 1))
    v = (j * gx + i).ravel()
    return np.stack([v, v + 1, v + gx + 1, v, v + gx + 1, v + gx], axis=1).astype("u4").ravel()


class ForwardDepthWarp:
    """The forward grid warp. Options: ``cell_px`` (grid cell, source pixels, default 8; on
    llvmpipe at 1080x1200, 8 px cells cost ~3.5-3.9x a plain copy, 4 px ~7.5x, 32 px ~2.2x,
    see docs/warp-depth.md),
    ``edge="black"|"clamp"``, ``max_translation_m`` (clamp of the positional correction)."""

    def __init__(self, ctx: moderngl.Context, *, cell_px: int = 8, edge: str = "black", max_translation_m: float | None = None) -> None:
        if int(cell_px) != cell_px or not 1 <= cell_px <= 256:
            raise WarpError("cell_px", f"must be an integer 1..256, got {cell_px!r}")
        check_common_options(edge, max_translation_m)
        self.ctx = ctx
        self.cell_px, self.edge, self.max_translation_m = int(cell_px), edge, max_translation_m
        self.program = load_program(ctx, "depth_forward", EDGE_CLAMP=edge == "clamp", MAX_DEPTH_M=f"{MAX_DEPTH_M:.1f}")
        self._grids: dict[tuple[int, int], tuple[moderngl.Buffer, moderngl.VertexArray, tuple[int, int]]] = {}

    def _grid(self, size: tuple[int, int]) -> tuple[moderngl.VertexArray, tuple[int, int]]:
        if size not in self._grids:
            ring = 1 if self.edge == "clamp" else 0
            gx = math.ceil(size[0] / self.cell_px) + 1 + 2 * ring
            gy = math.ceil(size[1] / self.cell_px) + 1 + 2 * ring
            ibo = self.ctx.buffer(_grid_indices(gx, gy).tobytes())
            vao = self.ctx.vertex_array(self.program, [], index_buffer=ibo, index_element_size=4)
            self._grids[size] = (ibo, vao, (gx, gy))
        _, vao, grid = self._grids[size]
        return vao, grid

    def render(self, source: EyeTextures, display: DisplaySpec, pose_start: Pose, pose_end: Pose | None, target: DisplayTarget, *, scissor: Rect | None = None) -> None:
        """Warp ``source`` into ``target`` (inside ``scissor``); see warp.compositor for the contract.
        Needs ``source.depth``. Pixels no triangle covers keep the caller's clear (black). The
        depth attachment is reset to 1.0 inside the scissor first (colour is never cleared),
        so a caller that only clears colour, or not at all, still gets a correct depth test."""
        if source.depth is None:
            raise WarpError("forward depth warp", "the eye buffer has no depth")
        if target.size != (display.width_px, display.height_px):
            raise WarpError("display", f"target is {target.width}x{target.height}, display spec {display.width_px}x{display.height_px}")
        vao, grid = self._grid(source.size)
        m0, axis_angle, c0, c1 = positional_params(source.pose, pose_start, pose_end, self.max_translation_m)
        p = self.program
        p["u_grid"].value = grid
        p["u_ring"].value = 1 if self.edge == "clamp" else 0
        p["u_cell"].value = float(self.cell_px)
        p["u_source_size"].value = tuple(float(v) for v in source.size)
        p["u_source_tan"].value = source.fov.tangents()
        p["u_display_tan"].value = display.fov.tangents()
        p["u_display_size"].value = (float(target.width), float(target.height))
        p["u_scan"].value = gl_scan_coefficients(target.width, target.height, display.scan_direction)
        p["u_m0"].write(_mat3(m0))
        p["u_axis_angle"].value = axis_angle
        p["u_c0"].value = tuple(c0.tolist())
        p["u_c1"].value = tuple(c1.tolist())
        p["u_clip"].value = (CLIP_NEAR_M, CLIP_FAR_M)
        p["u_per_scanline"].value = bool(axis_angle[3] != 0.0 or not np.array_equal(c0, c1))
        source.color.use(0)
        source.depth.use(1)
        p["u_color"].value = 0
        p["u_depth"].value = 1
        target.use(scissor)
        mask = target.fbo.color_mask
        target.fbo.color_mask = (False, False, False, False)  # glClear honours the mask and the scissor
        target.fbo.clear(depth=1.0)
        target.fbo.color_mask = mask
        target.use(scissor)  # moderngl applies a colour mask to GL on use() (and clear): re-apply it
        self.ctx.disable(moderngl.BLEND | moderngl.CULL_FACE)
        self.ctx.enable(moderngl.DEPTH_TEST)
        self.ctx.depth_func = "<"
        try:
            vao.render(moderngl.TRIANGLES)
        finally:
            self.ctx.disable(moderngl.DEPTH_TEST)

    def release(self) -> None:
        for ibo, vao, _ in self._grids.values():
            vao.release()
            ibo.release()
        self._grids.clear()
        self.program.release()
