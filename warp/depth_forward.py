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


REFINE_ERROR_PX = 0.1
"""Adaptive grid: a coarse cell is refined when drawing it with its two triangles would put one
of its fine grid corners more than this many display pixels from where the fine grid puts it."""


class _AdaptiveGrid:
    """Index buffers of a coarse grid (``ratio`` fine cells a side) and of the fine grid, and
    per coarse cell the indices of its two coarse triangles and of its fine triangles."""

    def __init__(self, ctx: moderngl.Context, program: moderngl.Program, size: tuple[int, int], cell: int, ratio: int, ring: int) -> None:
        self.cell, self.ratio, self.ring = cell, ratio, ring
        coarse = cell * ratio
        self.ncx, self.ncy = math.ceil(size[0] / coarse), math.ceil(size[1] / coarse)
        nfx, nfy = math.ceil(size[0] / cell), math.ceil(size[1] / cell)
        self.coarse_grid = (self.ncx + 1 + 2 * ring, self.ncy + 1 + 2 * ring)
        self.fine_grid = (nfx + 1 + 2 * ring, nfy + 1 + 2 * ring)
        gxc, gxf = self.coarse_grid[0], self.fine_grid[0]
        cy, cx = np.mgrid[0:self.ncy, 0:self.ncx]
        v = ((cy + ring) * gxc + cx + ring).ravel()
        self.coarse_cells = np.stack([v, v + 1, v + gxc + 1, v, v + gxc + 1, v + gxc], axis=1).astype("u4")  # (cells, 6)
        # the fine cells of each coarse cell (cells cut by the image border have fewer: their
        # slots repeat a real triangle, which draws nothing new)
        fi, fj = np.meshgrid(np.arange(ratio), np.arange(ratio))
        fx = (cx.ravel()[:, None] * ratio + fi.ravel()[None, :])
        fy = (cy.ravel()[:, None] * ratio + fj.ravel()[None, :])
        inside = (fx < nfx) & (fy < nfy)
        fx, fy = np.where(inside, fx, fx[:, :1]), np.where(inside, fy, fy[:, :1])
        w = (fy + ring) * gxf + fx + ring
        self.fine_cells = np.stack([w, w + 1, w + gxf + 1, w, w + gxf + 1, w + gxf], axis=2).reshape(len(v), -1).astype("u4")
        all_coarse = _grid_indices(*self.coarse_grid)
        interior = set(map(tuple, np.sort(self.coarse_cells, axis=1).tolist()))
        tri = all_coarse.reshape(-1, 6)
        ring_cells = np.array([t for t in tri if tuple(np.sort(t)) not in interior], dtype="u4").reshape(-1, 6) if ring else np.zeros((0, 6), "u4")
        self.ring_cells = ring_cells
        self.coarse_ibo = ctx.buffer(reserve=max(1, (len(v) + len(ring_cells)) * 6 * 4), dynamic=True)
        self.fine_ibo = ctx.buffer(reserve=max(1, self.fine_cells.nbytes), dynamic=True)
        self.back_ibo = ctx.buffer(reserve=max(1, self.coarse_cells.nbytes), dynamic=True)
        self.coarse_vao = ctx.vertex_array(program, [], index_buffer=self.coarse_ibo, index_element_size=4)
        self.fine_vao = ctx.vertex_array(program, [], index_buffer=self.fine_ibo, index_element_size=4)
        self.back_vao = ctx.vertex_array(program, [], index_buffer=self.back_ibo, index_element_size=4)
        self.mask = ctx.texture((self.ncx, self.ncy), 1, dtype="f1")
        self.mask_fbo = ctx.framebuffer([self.mask])

    def release(self, ctx: moderngl.Context) -> None:
        from warp.gpu import release_framebuffer

        release_framebuffer(ctx, self.mask_fbo)
        self.mask.release()
        for o in (self.coarse_vao, self.fine_vao, self.back_vao, self.coarse_ibo, self.fine_ibo, self.back_ibo):
            o.release()


class ForwardDepthWarp:
    """The forward grid warp. Options: ``cell_px`` (grid cell, source pixels, default 8),
    ``coarse_px`` (default 32; a multiple of ``cell_px``): the grid is drawn in ``coarse_px``
    cells where the parallax across a cell is affine to within :data:`REFINE_ERROR_PX` and in
    ``cell_px`` cells elsewhere (depth edges, strongly curved surfaces); ``coarse_px = cell_px``
    is the uniform grid. On llvmpipe at 1080x1200 the uniform 8 px grid costs ~3.1-3.9x a plain
    copy, 32 px cells ~1.6-2.2x (see docs/warp-depth.md and bench/warp_compositor.py).
    ``edge="black"|"clamp"``, ``max_translation_m`` (clamp of the positional correction)."""

    def __init__(self, ctx: moderngl.Context, *, cell_px: int = 8, coarse_px: int | None = None, edge: str = "black", max_translation_m: float | None = None) -> None:
        if int(cell_px) != cell_px or not 1 <= cell_px <= 256:
            raise WarpError("cell_px", f"must be an integer 1..256, got {cell_px!r}")
        coarse = 4 * int(cell_px) if coarse_px is None else coarse_px
        if int(coarse) != coarse or not cell_px <= coarse <= 1024 or coarse % cell_px:
            raise WarpError("coarse_px", f"must be a multiple of cell_px ({cell_px}) up to 1024, got {coarse_px!r}")
        check_common_options(edge, max_translation_m)
        self.ctx = ctx
        self.cell_px, self.coarse_px, self.edge, self.max_translation_m = int(cell_px), int(coarse), edge, max_translation_m
        self.program = load_program(ctx, "depth_forward", EDGE_CLAMP=edge == "clamp", MAX_DEPTH_M=f"{MAX_DEPTH_M:.1f}")
        self._grids: dict[tuple[int, int], tuple[moderngl.Buffer, moderngl.VertexArray, tuple[int, int]]] = {}
        self._adaptive: dict[tuple[int, int], _AdaptiveGrid] = {}
        self._mask_program = None
        self.refine_error_px = REFINE_ERROR_PX
        self.last_refined: float | None = None
        """Fraction of coarse cells the last render refined (None: uniform grid)."""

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

    def _refined_cells(self, source: EyeTextures, grid: _AdaptiveGrid, uniforms: dict) -> np.ndarray:
        """(coarse cells,) bool: which coarse cells to draw with the fine grid (GPU pass, read back:
        one byte per coarse cell)."""
        if self._mask_program is None:
            self._mask_program = load_program(self.ctx, "depth_forward_mask", MAX_DEPTH_M=f"{MAX_DEPTH_M:.1f}")
            self._mask_vao = self.ctx.vertex_array(self._mask_program, [])
        p = self._mask_program
        for name, value in uniforms.items():
            if name in p:
                if isinstance(value, bytes):
                    p[name].write(value)
                else:
                    p[name].value = value
        p["u_cell"].value = float(self.cell_px)
        p["u_ratio"].value = self.coarse_px // self.cell_px
        p["u_tolerance"].value = float(self.refine_error_px)
        source.depth.use(1)
        grid.mask_fbo.use()
        grid.mask_fbo.viewport = (0, 0, grid.ncx, grid.ncy)
        grid.mask_fbo.scissor = None
        self._mask_vao.render(moderngl.TRIANGLES, vertices=3)
        raw = grid.mask_fbo.read(components=1, alignment=1)
        return np.frombuffer(raw, np.uint8).reshape(grid.ncy, grid.ncx).ravel() > 127  # grid order: no flip (GL rows = grid rows)

    def render(self, source: EyeTextures, display: DisplaySpec, pose_start: Pose, pose_end: Pose | None, target: DisplayTarget, *, scissor: Rect | None = None) -> None:
        """Warp ``source`` into ``target`` (inside ``scissor``); see warp.compositor for the contract.
        Needs ``source.depth``. Pixels no triangle covers keep the caller's clear (black). The
        depth attachment is reset to 1.0 inside the scissor first (colour is never cleared),
        so a caller that only clears colour, or not at all, still gets a correct depth test."""
        if source.depth is None:
            raise WarpError("forward depth warp", "the eye buffer has no depth")
        if target.size != (display.width_px, display.height_px):
            raise WarpError("display", f"target is {target.width}x{target.height}, display spec {display.width_px}x{display.height_px}")
        m0, axis_angle, c0, c1 = positional_params(source.pose, pose_start, pose_end, self.max_translation_m)
        uniforms = {
            "u_depth": 1,
            "u_source_size": tuple(float(v) for v in source.size),
            "u_source_tan": source.fov.tangents(),
            "u_display_tan": display.fov.tangents(),
            "u_display_size": (float(target.width), float(target.height)),
            "u_scan": gl_scan_coefficients(target.width, target.height, display.scan_direction),
            "u_m0": _mat3(m0),
            "u_axis_angle": axis_angle,
            "u_c0": tuple(c0.tolist()),
            "u_c1": tuple(c1.tolist()),
            "u_clip": (CLIP_NEAR_M, CLIP_FAR_M),
            "u_per_scanline": bool(axis_angle[3] != 0.0 or not np.array_equal(c0, c1)),
        }
        draws = self._draws(source, uniforms)
        p = self.program
        p["u_ring"].value = 1 if self.edge == "clamp" else 0
        for name, value in uniforms.items():
            if isinstance(value, bytes):
                p[name].write(value)
            else:
                p[name].value = value
        source.color.use(0)
        source.depth.use(1)
        p["u_color"].value = 0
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
            for vao, grid, cell, back, count in draws:
                if count == 0:
                    continue
                p["u_grid"].value = grid
                p["u_cell"].value = float(cell)
                p["u_push_back"].value = back
                vao.render(moderngl.TRIANGLES, vertices=count)
        finally:
            self.ctx.disable(moderngl.DEPTH_TEST)

    def _draws(self, source: EyeTextures, uniforms: dict) -> list:
        """The draw calls of this render: (vao, grid, cell px, push back, index count)."""
        ratio = self.coarse_px // self.cell_px
        if ratio == 1:
            vao, grid = self._grid(source.size)
            self.last_refined = None
            return [(vao, grid, self.cell_px, False, len(_grid_indices(*grid)))]
        if source.size not in self._adaptive:
            self._adaptive[source.size] = _AdaptiveGrid(self.ctx, self.program, source.size, self.cell_px, ratio, 1 if self.edge == "clamp" else 0)
        g = self._adaptive[source.size]
        refined = self._refined_cells(source, g, uniforms)
        self.last_refined = float(refined.mean())
        coarse = np.concatenate([g.coarse_cells[~refined].ravel(), g.ring_cells.ravel()])
        fine = g.fine_cells[refined].ravel()
        back = g.coarse_cells[refined].ravel()
        for ibo, idx in ((g.coarse_ibo, coarse), (g.fine_ibo, fine), (g.back_ibo, back)):
            if len(idx):
                ibo.write(np.ascontiguousarray(idx, dtype="u4").tobytes())
        return [(g.coarse_vao, g.coarse_grid, self.coarse_px, False, len(coarse)),
                (g.fine_vao, g.fine_grid, self.cell_px, False, len(fine)),
                (g.back_vao, g.coarse_grid, self.coarse_px, True, len(back))]

    def release(self) -> None:
        for ibo, vao, _ in self._grids.values():
            vao.release()
            ibo.release()
        self._grids.clear()
        for g in self._adaptive.values():
            g.release(self.ctx)
        self._adaptive.clear()
        if self._mask_program is not None:
            self._mask_vao.release()
            self._mask_program.release()
        self.program.release()
