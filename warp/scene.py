"""The application stand-in: a test scene rendered in GL at any pose and field of view.

The inside of a box (a room 5 m wide, 3 m high, 10 m deep, checkered walls) with a few boxes
at different depths for parallax and a far end wall 8 m ahead as the background. The eye is
meant to stand near the origin, 1.6 m above the floor (y = 0 is eye height), looking along -Z.

Rendering is deterministic and view-independent (fixed directional light, no specular), so
the scene rendered at pose B is the ground truth for any warp of the scene rendered at pose A.
The checker is box-filtered analytically and colour is 4x multisampled, so edges are
band-limited rather than aliased; depth is single-sampled at pixel centres (exact, no
blending across silhouettes).

Outputs an :class:`~warp.eye.EyeBuffer`: colour RGBA8 sRGB-encoded, depth float32 linear
metres along -Z of the eye, both row 0 = top scanline (read back through warp.gpu).
"""

from __future__ import annotations

import weakref
from dataclasses import dataclass

import moderngl
import numpy as np

from devices.pose import Pose
from warp.color import srgb_to_linear
from warp.errors import WarpError
from warp.eye import EyeBuffer, Fov
from warp.gpu import GL_FRAMEBUFFER_SRGB, GL_SRGB8_ALPHA8, DisplayTarget, EyeTextures, load_program, read_float, release_framebuffer

__all__ = [
    "Box",
    "ROOM",
    "OBJECTS",
    "NEAR_M",
    "FAR_M",
    "Scene",
    "SceneTextures",
    "render_scene",
    "projection_matrix",
    "srgb_to_linear",  # re-exported from warp.color
]

NEAR_M = 0.05
"""Near clip plane of the scene's projection, metres."""
FAR_M = 100.0
"""Far clip plane, metres (beyond the room's far wall)."""


def _rgb(hex_code: str) -> tuple[float, float, float]:
    """'#rrggbb' (sRGB) → linear RGB tuple."""
    v = [int(hex_code[i : i + 2], 16) / 255.0 for i in (1, 3, 5)]
    return tuple(float(x) for x in srgb_to_linear(v))


@dataclass(frozen=True)
class Box:
    """An axis-aligned box: centre and half extents (metres, world), checker colours
    (sRGB '#rrggbb'), cell size (metres). ``inside``: faces point inward (the room)."""

    name: str
    center: tuple[float, float, float]
    half: tuple[float, float, float]
    color_a: str
    color_b: str
    cell_m: float
    inside: bool = False

    @property
    def lo(self) -> np.ndarray:
        return np.asarray(self.center) - np.asarray(self.half)

    @property
    def hi(self) -> np.ndarray:
        return np.asarray(self.center) + np.asarray(self.half)


ROOM = Box("room", center=(0.0, -0.1, -3.0), half=(2.5, 1.5, 5.0), color_a="#d8d8d0", color_b="#505860", cell_m=0.5, inside=True)
"""The room: x in [-2.5, 2.5], y in [-1.6, 1.4] (floor 1.6 m below the eye), z in [-8, 2]."""

OBJECTS: tuple[Box, ...] = (
    Box("near-orange", (-0.35, -0.25, -1.2), (0.15, 0.15, 0.15), "#ff8c1a", "#c05a00", 0.1),
    Box("green", (0.55, -0.1, -2.0), (0.25, 0.25, 0.25), "#40d040", "#1a7a1a", 0.1),
    Box("lamp-yellow", (0.0, 0.8, -2.5), (0.2, 0.1, 0.2), "#ffe040", "#b09000", 0.1),
    Box("pillar-purple", (-1.0, -0.6, -3.5), (0.3, 1.0, 0.3), "#b050e0", "#6a2090", 0.2),
    Box("far-cyan", (1.4, -0.9, -5.5), (0.5, 0.5, 0.5), "#30d0e0", "#107080", 0.25),
)
"""The objects inside the room, nearest first (distances along -Z from an eye at the origin)."""

# The far end wall (z = -8) gets its own, coarser pattern so it reads as the background.
_BACK_WALL = ("#6080c0", "#203060", 1.0)


def projection_matrix(fov: Fov, near: float = NEAR_M, far: float = FAR_M, window: tuple[float, float, float, float] | None = None) -> np.ndarray:
    """Clip-from-eye for an asymmetric tangent-angle frustum (OpenGL clip space, -Z forward).

    ``window`` (x0, y0, x1, y1), fractions of the image (x from the left, y from the top row):
    the frustum of only that part of the image, so that a ``w x h`` render of it equals those
    pixels of the whole image rendered at ``w / (x1 - x0)`` by ``h / (y1 - y0)``."""
    tl, tr, tu, td = fov.tangents()
    if window is not None:
        x0, y0, x1, y1 = window
        tl, tr = tl + x0 * (tr - tl), tl + x1 * (tr - tl)
        tu, td = tu - y0 * (tu - td), tu - y1 * (tu - td)
    return np.array(
        [
            [2.0 / (tr - tl), 0.0, (tr + tl) / (tr - tl), 0.0],
            [0.0, 2.0 / (tu - td), (tu + td) / (tu - td), 0.0],
            [0.0, 0.0, -(far + near) / (far - near), -2.0 * far * near / (far - near)],
            [0.0, 0.0, -1.0, 0.0],
        ]
    )


def _box_faces(box: Box) -> list[np.ndarray]:
    """Two triangles per face as rows of (position 3, normal 3, colour a 3, colour b 3, cell 1)."""
    lo, hi = box.lo, box.hi
    rows = []
    for axis in range(3):
        for side in (0, 1):
            u, v = (axis + 1) % 3, (axis + 2) % 3
            normal = np.zeros(3)
            normal[axis] = -1.0 if side == 0 else 1.0
            if box.inside:
                normal = -normal
            color_a, color_b, cell = box.color_a, box.color_b, box.cell_m
            if box.inside and axis == 2 and side == 0:
                color_a, color_b, cell = _BACK_WALL
            corners = []
            for cu, cv in ((0, 0), (1, 0), (1, 1), (0, 1)):
                p = np.empty(3)
                p[axis] = (lo, hi)[side][axis]
                p[u] = (lo, hi)[cu][u]
                p[v] = (lo, hi)[cv][v]
                corners.append(p)
            attrs = np.concatenate([normal, _rgb(color_a), _rgb(color_b), [cell]])
            for i in (0, 1, 2, 0, 2, 3):
                rows.append(np.concatenate([corners[i], attrs]))
    return rows


def _mesh() -> np.ndarray:
    """The objects, nearest first, then the room: drawn front to back, so the depth test rejects
    hidden fragments before they are shaded. The image is the order's alone where two visible
    faces share a depth; the one coplanar pair, the pillar's base on the floor, is hidden by the
    pillar from any eye above the floor (renders checked bit for bit against room-first order)."""
    rows = []
    for box in (*OBJECTS, ROOM):
        rows.extend(_box_faces(box))
    return np.asarray(rows, dtype="f4")


def _view_matrix(pose: Pose) -> np.ndarray:
    """``pose.inverse_matrix()`` as float32, from the quaternion's closed form (the closed loop
    makes dozens per refresh; scipy's Rotation costs more than the arithmetic)."""
    x, y, z, w = pose.orientation
    r = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                  [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                  [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])
    m = np.eye(4)
    m[:3, :3] = r.T
    m[:3, 3] = -r.T @ np.asarray(pose.position)
    return m.astype("f4")


class SceneTextures(EyeTextures):
    """A colour-only eye buffer rendered by :meth:`Scene.render_texture` straight into a GL
    texture (no read-back, no upload): what the compositor warps, as an :class:`EyeTextures`."""

    def __init__(self, ctx: moderngl.Context, pose: Pose, fov: Fov, width: int, height: int) -> None:
        self.ctx, self.pose, self.fov, self.size = ctx, pose, fov, (int(width), int(height))
        self.color = ctx.texture(self.size, 4, internal_format=GL_SRGB8_ALPHA8)
        self.color.filter = (moderngl.LINEAR, moderngl.LINEAR)
        self.color.repeat_x = self.color.repeat_y = False
        self.depth = None
        self.fbo = ctx.framebuffer([self.color])

    def update(self, eye: EyeBuffer) -> None:
        raise WarpError("scene textures", "are rendered, not uploaded: render a new one")

    def release(self) -> None:
        release_framebuffer(self.ctx, self.fbo)
        self.color.release()


class Scene:
    """The test scene bound to one GL context; GL resources are kept across renders
    (framebuffers per image size)."""

    def __init__(self, ctx: moderngl.Context, *, samples: int = 4) -> None:
        self.ctx = ctx
        self.samples = max(0, min(int(samples), ctx.max_samples))
        self._color_prog = load_program(ctx, "scene", DEPTH_PASS=0, RESOLVE_PASS=0)
        self._depth_prog = load_program(ctx, "scene", DEPTH_PASS=1, RESOLVE_PASS=0)
        self._resolve_prog = load_program(ctx, "scene", DEPTH_PASS=0, RESOLVE_PASS=1)
        self._resolve_vao = ctx.vertex_array(self._resolve_prog, [])
        self._vbo = ctx.buffer(_mesh().tobytes())
        layout = "3f 3f 3f 3f 1f"
        names = ("in_position", "in_normal", "in_color_a", "in_color_b", "in_cell")
        self._color_vao = ctx.vertex_array(self._color_prog, [(self._vbo, layout, *names)])
        # The depth pass only reads positions; skip the other attributes by their byte size.
        self._depth_vao = ctx.vertex_array(self._depth_prog, [(self._vbo, "3f 40x", "in_position")])
        self._targets: dict[tuple[int, int], tuple] = {}

    def _targets_for(self, width: int, height: int) -> tuple:
        key = (width, height)
        if key not in self._targets:
            ctx = self.ctx
            msaa_color = ctx.texture(key, 4, samples=self.samples, internal_format=GL_SRGB8_ALPHA8)
            msaa_depth = ctx.depth_renderbuffer(key, samples=self.samples)
            msaa = ctx.framebuffer([msaa_color], msaa_depth)
            resolved = DisplayTarget(ctx, width, height)
            lin_depth = ctx.texture(key, 1, dtype="f4")
            depth_fbo = ctx.framebuffer([lin_depth], ctx.depth_renderbuffer(key))
            self._targets[key] = (msaa, resolved, depth_fbo)
        return self._targets[key]

    def render(self, pose: Pose, fov: Fov, width: int, height: int, *, window: tuple[int, int, int, int] | None = None,
               depth: bool = True) -> EyeBuffer:
        """The scene seen from ``pose`` (world from eye) through ``fov``, ``width`` x ``height`` px.

        ``window`` (x, y, w, h), displayed pixels of that image (row 0 top): render only that
        rectangle, as a ``w x h`` image equal to those pixels of the whole render (the closed
        loop renders the ground truth band by band, each band at its own true pose).
        ``depth=False``: colour only (no depth pass, ``EyeBuffer.depth`` None), for rotation-only uses."""
        width, height = int(width), int(height)
        if width <= 0 or height <= 0:
            raise WarpError("scene", f"image size must be positive, got {width}x{height}")
        frac = None
        if window is not None:
            x, y, w, h = (int(v) for v in window)
            if w <= 0 or h <= 0 or x < 0 or y < 0 or x + w > width or y + h > height:
                raise WarpError("scene", f"window {window} is not inside the {width}x{height} image")
            frac = (x / width, y / height, (x + w) / width, (y + h) / height)
            width, height = w, h
        ctx = self.ctx
        msaa, resolved, depth_fbo = self._targets_for(width, height)
        view = _view_matrix(pose)
        proj = projection_matrix(fov, window=frac).astype("f4")
        self._draw(msaa, [(view, proj, (0, 0, width, height))])
        self._resolve(msaa, resolved.fbo, width, height)
        if not depth:
            return EyeBuffer(color=resolved.read(), pose=pose, fov=fov)

        for prog in (self._depth_prog,):
            prog["u_view"].write(view.T.tobytes())
            prog["u_projection"].write(proj.T.tobytes())
        ctx.enable(moderngl.DEPTH_TEST)
        try:
            depth_fbo.use()
            depth_fbo.viewport = (0, 0, width, height)
            depth_fbo.scissor = None
            depth_fbo.clear(0.0, 0.0, 0.0, 0.0, depth=1.0)
            self._depth_vao.render(moderngl.TRIANGLES)
        finally:
            ctx.disable(moderngl.DEPTH_TEST)

        color = resolved.read()
        depth = read_float(depth_fbo, (width, height))  # warp.gpu does the origin flip
        return EyeBuffer(color=color, pose=pose, fov=fov, depth=depth)

    def render_texture(self, pose: Pose, fov: Fov, width: int, height: int) -> SceneTextures:
        """The colour of :meth:`render` (``depth=False``), left on the GPU as an eye buffer the
        compositor can warp directly (the closed loop's app frames: no read-back, no upload).
        The caller releases it."""
        width, height = int(width), int(height)
        if width <= 0 or height <= 0:
            raise WarpError("scene", f"image size must be positive, got {width}x{height}")
        msaa = self._targets_for(width, height)[0]
        self._draw(msaa, [(_view_matrix(pose), projection_matrix(fov).astype("f4"), (0, 0, width, height))])
        out = SceneTextures(self.ctx, pose, fov, width, height)
        self._resolve(msaa, out.fbo, width, height)
        return out

    def render_windows(self, fov: Fov, width: int, height: int, views: list[tuple[Pose, tuple[int, int, int, int]]]) -> list[np.ndarray]:
        """Several windows of one ``width`` x ``height`` image through ``fov``, each seen from
        its own pose: ``views`` is [(pose, (x, y, w, h)), ...]; returns each window's colour,
        (h, w, 4) uint8 sRGB, equal to ``render(pose, fov, width, height, window=...,
        depth=False).color``. All are drawn into one target (stacked top to bottom), resolved
        and read back once: the closed loop's ground truth, band by band."""
        width, height = int(width), int(height)
        if width <= 0 or height <= 0:
            raise WarpError("scene", f"image size must be positive, got {width}x{height}")
        if not views:
            return []
        rects = []
        for _pose, window in views:
            x, y, w, h = (int(v) for v in window)
            if w <= 0 or h <= 0 or x < 0 or y < 0 or x + w > width or y + h > height:
                raise WarpError("scene", f"window {window} is not inside the {width}x{height} image")
            rects.append((x, y, w, h))
        tw, th = max(r[2] for r in rects), sum(r[3] for r in rects)
        msaa, resolved, _depth = self._targets_for(tw, th)
        draws, top = [], 0
        for (pose, _w), (x, y, w, h) in zip(views, rects):
            frac = (x / width, y / height, (x + w) / width, (y + h) / height)
            draws.append((_view_matrix(pose), projection_matrix(fov, window=frac).astype("f4"), (0, th - top - h, w, h)))
            top += h
        self._draw(msaa, draws)
        self._resolve(msaa, resolved.fbo, tw, th)
        img = resolved.read()
        out, top = [], 0
        for x, y, w, h in rects:
            out.append(img[top:top + h, :w])
            top += h
        return out

    def _draw(self, msaa: moderngl.Framebuffer, draws: list) -> None:
        """Clear ``msaa`` and draw the scene's colour once per (view, projection, GL viewport)."""
        ctx = self.ctx
        ctx.enable(moderngl.DEPTH_TEST)
        try:
            msaa.use()
            msaa.viewport = (0, 0, *msaa.size)
            msaa.scissor = None
            ctx.enable_direct(GL_FRAMEBUFFER_SRGB)
            msaa.clear(0.0, 0.0, 0.0, 1.0, depth=1.0)
            for view, proj, viewport in draws:
                # moderngl takes matrices column-major: pass the transpose of the row-major array.
                self._color_prog["u_view"].write(view.T.tobytes())
                self._color_prog["u_projection"].write(proj.T.tobytes())
                msaa.viewport = viewport
                msaa.scissor = viewport
                self._color_vao.render(moderngl.TRIANGLES)
            msaa.scissor = None
        finally:
            ctx.disable(moderngl.DEPTH_TEST)

    def _resolve(self, msaa: moderngl.Framebuffer, dst: moderngl.Framebuffer, width: int, height: int) -> None:
        """Multisample resolve of ``msaa`` into ``dst`` (a shader pass; a plain copy when not multisampled)."""
        ctx = self.ctx
        if self.samples == 0:
            ctx.copy_framebuffer(dst, msaa)
            return
        dst.use()
        dst.viewport = (0, 0, width, height)
        dst.scissor = None
        ctx.enable_direct(GL_FRAMEBUFFER_SRGB)
        msaa.color_attachments[0].use(location=0)
        prog = self._resolve_prog
        prog["u_msaa"].value = 0
        prog["u_samples"].value = self.samples
        self._resolve_vao.render(moderngl.TRIANGLES, vertices=3)

    def release(self) -> None:
        for msaa, resolved, depth_fbo in self._targets.values():
            attachments = (*msaa.color_attachments, msaa.depth_attachment, *depth_fbo.color_attachments, depth_fbo.depth_attachment)
            release_framebuffer(self.ctx, msaa)  # binds GL's default first if it is the bound one
            release_framebuffer(self.ctx, depth_fbo)
            for att in attachments:
                att.release()
            resolved.release()
        self._targets.clear()
        for obj in (self._color_vao, self._depth_vao, self._resolve_vao, self._vbo, self._color_prog, self._depth_prog, self._resolve_prog):
            obj.release()


_scenes: "weakref.WeakKeyDictionary[moderngl.Context, Scene]" = weakref.WeakKeyDictionary()


def render_scene(ctx: moderngl.Context, pose: Pose, fov: Fov, width: int, height: int) -> EyeBuffer:
    """Render the test scene with one :class:`Scene` kept per GL context."""
    scene = _scenes.get(ctx)
    if scene is None:
        scene = _scenes[ctx] = Scene(ctx)
    return scene.render(pose, fov, width, height)
