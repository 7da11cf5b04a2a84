"""GPU resources shared by every warp: shader programs, eye textures, the display target.

This module is the ONE place where OpenGL's bottom-left origin meets m2p's image convention
(numpy arrays, row 0 = the top scanline):

* :class:`EyeTextures` uploads an :class:`~warp.eye.EyeBuffer` flipped, so inside GL the
  texture coordinate ``v = 0`` is the bottom edge of the image and ``v = 1`` the top;
* :class:`DisplayTarget.read` (and :func:`read_float`, for float attachments such as a
  linear-depth buffer) flip the framebuffer back, so row 0 of the array is the top
  scanline; :meth:`DisplayTarget.gl_rect` turns a rectangle given in displayed pixels
  (``x, y`` = left, top; row 0 top) into GL's ``(x, y_bottom, w, h)``.

Shaders therefore work in plain GL conventions: ``gl_FragCoord.y = 0.5`` is the bottom row.
Colour is sRGB-aware end to end: eye colour is an ``SRGB8_ALPHA8`` texture (filtering and
blending happen in linear light) and the display colour attachment is ``SRGB8_ALPHA8`` with
``GL_FRAMEBUFFER_SRGB`` enabled while it is bound, so shaders read and write linear values.
Depth is an ``R32F`` texture of linear metres (distance along -Z of the eye).

Programs live in ``warp/shaders/<name>.glsl``: one file per program, the stages guarded by
``#if defined VERTEX_SHADER`` / ``FRAGMENT_SHADER`` (/ ``GEOMETRY_SHADER``), loaded through
importlib.resources by :func:`load_program`, the only shader loader in warp/. GLSL shared by
several programs lives in ``warp/shaders/<name>.inc.glsl`` and is pulled in with a line
``#include "<name>.inc.glsl"`` (see :func:`expand_includes`).
"""

from __future__ import annotations

import re
import weakref
from importlib import resources

import moderngl
import numpy as np

from devices.pose import Pose
from warp.errors import WarpError
from warp.eye import EyeBuffer, Fov

__all__ = [
    "GL_SRGB8_ALPHA8",
    "GL_FRAMEBUFFER_SRGB",
    "shader_source",
    "expand_includes",
    "load_program",
    "fullscreen_vao",
    "EyeTextures",
    "DisplayTarget",
    "Rect",
    "release_framebuffer",
    "read_float",
]

GL_SRGB8_ALPHA8 = 0x8C43
GL_FRAMEBUFFER_SRGB = 0x8DB9
GLSL_VERSION = "#version 330 core"

Rect = tuple[int, int, int, int]
"""(x, y, width, height) in displayed pixels: x from the left, y from the TOP row."""

_STAGES = {
    "vertex_shader": "VERTEX_SHADER",
    "geometry_shader": "GEOMETRY_SHADER",
    "fragment_shader": "FRAGMENT_SHADER",
}
_VERSION_LINE = re.compile(r"^[ \t]*#version[^\n]*\n", re.MULTILINE)  # one line, so line numbers stay
_INCLUDE_LINE = re.compile(r'^[ \t]*#[ \t]*include[ \t]*(.*?)[ \t]*$')
_INCLUDE_NAME = re.compile(r'"([A-Za-z0-9_]+\.inc\.glsl)"')


def shader_source(name: str) -> str:
    """The text of ``warp/shaders/<name>.glsl`` (raises WarpError when there is none)."""
    if not re.fullmatch(r"[A-Za-z0-9_]+", name):
        raise WarpError(f"warp/shaders/{name}.glsl", "no such shader program (names are letters, digits, _)")
    path = resources.files("warp").joinpath("shaders", f"{name}.glsl")
    try:
        return path.read_text(encoding="utf-8")
    except (FileNotFoundError, OSError):
        raise WarpError(f"warp/shaders/{name}.glsl", "no such shader program") from None


def expand_includes(text: str, where: str) -> tuple[str, list[tuple[str, int]]]:
    """``text`` (the file ``where``, e.g. ``warp/shaders/fade.glsl``) with every line
    ``#include "<name>.inc.glsl"`` replaced by ``warp/shaders/<name>.inc.glsl``, recursively,
    and the origin ``(file, line)`` of every line of the result (index 0 = its line 1).

    Each file is included at most once per program (a repeated ``#include`` becomes a comment),
    so shared files may include each other without guards. No ``#line`` directives are
    emitted (the GLSL preprocessor ignores them inside a skipped ``#if`` stage block), so
    :func:`load_program` maps the driver's line numbers back through the origins instead.
    A malformed ``#include`` or a missing file is a WarpError naming the including file and line."""
    included: set[str] = set()
    out: list[str] = []
    origins: list[tuple[str, int]] = []

    def expand(src: str, src_where: str) -> None:
        for lineno, line in enumerate(src.split("\n"), start=1):
            m = _INCLUDE_LINE.match(line)
            if not m:
                out.append(line)
                origins.append((src_where, lineno))
                continue
            name = _INCLUDE_NAME.fullmatch(m.group(1))
            if name is None:
                raise WarpError(f"{src_where}:{lineno}", f'#include needs a quoted "<name>.inc.glsl" from warp/shaders, got {m.group(1)!r}')
            inc = name.group(1)
            if inc in included:
                out.append(f"// {inc} already included")
                origins.append((src_where, lineno))
                continue
            try:
                inc_text = resources.files("warp").joinpath("shaders", inc).read_text(encoding="utf-8")
            except (FileNotFoundError, OSError):
                raise WarpError(f"{src_where}:{lineno}", f"#include: no such file warp/shaders/{inc}") from None
            included.add(inc)
            expand(inc_text, f"warp/shaders/{inc}")

    expand(text, where)
    return "\n".join(out), origins


_DRIVER_LINE = re.compile(r"\b0:(\d+)\((\d+)\)")


def _with_origins(log: str, origins: list[tuple[str, int]]) -> str:
    """Driver messages ``0:LINE(COL)`` (Mesa's form) rewritten as ``file:line:col``."""

    def origin(m: re.Match) -> str:
        i = int(m.group(1)) - 1
        if not 0 <= i < len(origins):
            return m.group(0)
        file, line = origins[i]
        return f"{file.removeprefix('warp/shaders/')}:{line}:{m.group(2)}"

    return _DRIVER_LINE.sub(origin, log)


def load_program(ctx: moderngl.Context, name: str, **defines: object) -> moderngl.Program:
    """Compile and link ``warp/shaders/<name>.glsl``.

    Each stage present in the file (``#if defined VERTEX_SHADER`` ...) is compiled with
    ``#define <STAGE>`` plus one ``#define KEY VALUE`` per keyword (``True`` gives ``1``,
    ``False`` ``0``). A file's own ``#version`` line is replaced by ``#version 330 core``;
    ``#include "<name>.inc.glsl"`` lines are expanded (:func:`expand_includes`).
    Compile and link errors are raised as WarpError naming the file; the driver's line numbers
    are given as ``file:line:column`` of the program or included file.
    """
    where = f"warp/shaders/{name}.glsl"
    body, origins = expand_includes(_VERSION_LINE.sub("\n", shader_source(name), count=1), where)
    lines = []
    for key, value in defines.items():
        if isinstance(value, bool):
            value = int(value)
        lines.append(f"#define {key} {value}")
    header = "\n".join(lines)
    stages = {}
    for arg, macro in _STAGES.items():
        if re.search(rf"defined\s*\(?\s*{macro}\b", body):
            stages[arg] = f"{GLSL_VERSION}\n#define {macro}\n{header}\n#line 1\n{body}"
    if "vertex_shader" not in stages:
        raise WarpError(f"warp/shaders/{name}.glsl", "has no VERTEX_SHADER section")
    try:
        return ctx.program(**stages)
    except Exception as err:  # moderngl raises a bare Error with the driver's log
        first = " ".join(_with_origins(str(err), origins).split())[:400]
        raise WarpError(where, f"does not compile: {first}") from None


def fullscreen_vao(ctx: moderngl.Context, program: moderngl.Program) -> moderngl.VertexArray:
    """A vertex array without attributes: render 3 vertices, the shader makes a covering
    triangle from ``gl_VertexID`` (see ``blit.glsl``)."""
    return ctx.vertex_array(program, [])


_default_fbos: "weakref.WeakKeyDictionary[moderngl.Context, moderngl.Framebuffer]" = weakref.WeakKeyDictionary()


def release_framebuffer(ctx: moderngl.Context, fbo: moderngl.Framebuffer) -> None:
    """Release ``fbo``, first binding GL's default framebuffer if ``fbo`` is the bound one:
    moderngl re-binds the last bound framebuffer when it creates the next one, and a released
    one would raise GL_INVALID_OPERATION there."""
    if ctx.fbo is fbo:
        if ctx not in _default_fbos:
            _default_fbos[ctx] = ctx.detect_framebuffer(0)
        _default_fbos[ctx].use()
    fbo.release()


def _top_row_first(raw: bytes, dtype: str, width: int, height: int, components: int) -> np.ndarray:
    """GL read-back bytes (first row = bottom) as a (height, width[, components]) array whose
    row 0 is the top scanline: the read-back half of this module's one origin flip."""
    shape = (height, width) if components == 1 else (height, width, components)
    return np.frombuffer(raw, dtype=dtype).reshape(shape)[::-1].copy()


def read_float(fbo: moderngl.Framebuffer, size: tuple[int, int], *, components: int = 1, attachment: int = 0) -> np.ndarray:
    """Colour attachment ``attachment`` of ``fbo`` (``size`` = width, height in pixels) read as
    float32, row 0 = top scanline: shape (height, width) for one component, else
    (height, width, components). Values come back as stored (e.g. linear-depth metres of an
    ``R32F`` attachment), without sRGB or normalisation. ``attachment=-1`` reads the depth
    attachment instead (GL window depth in [0, 1]; one component; see
    :func:`warp.eye.linear_depth_from_window`). Waits for the GPU."""
    width, height = int(size[0]), int(size[1])
    if not 1 <= components <= 4 or (attachment == -1 and components != 1):
        raise WarpError("read_float", f"components must be 1..4 (1 for the depth attachment), got {components}")
    raw = fbo.read((0, 0, width, height), components=components, attachment=attachment, dtype="f4", alignment=1)
    return _top_row_first(raw, "f4", width, height, components)


class EyeTextures:
    """One eye buffer on the GPU: sRGB colour, optional R32F linear depth, pose and fov.

    Textures clamp to edge and filter linearly (colour) or nearest (depth). Upload flips the
    rows so that GL texture coordinate v = 0 is the bottom of the image.
    """

    def __init__(self, ctx: moderngl.Context, eye: EyeBuffer) -> None:
        self.ctx = ctx
        self.pose: Pose = eye.pose
        self.fov: Fov = eye.fov
        self.size: tuple[int, int] = eye.size
        self.color = ctx.texture(self.size, 4, np.ascontiguousarray(eye.color[::-1]).tobytes(), internal_format=GL_SRGB8_ALPHA8)
        self.color.filter = (moderngl.LINEAR, moderngl.LINEAR)
        self.color.repeat_x = self.color.repeat_y = False
        self.depth: moderngl.Texture | None = None
        if eye.depth is not None:
            d = np.ascontiguousarray(np.asarray(eye.depth, dtype=np.float32)[::-1])
            self.depth = ctx.texture(self.size, 1, d.tobytes(), dtype="f4")
            self.depth.filter = (moderngl.NEAREST, moderngl.NEAREST)
            self.depth.repeat_x = self.depth.repeat_y = False

    def update(self, eye: EyeBuffer) -> None:
        """Replace the contents with a new eye buffer of the same size (and depth presence)."""
        if eye.size != self.size or (eye.depth is None) != (self.depth is None):
            raise WarpError("eye textures", f"update needs the same size and depth presence: {eye.size} vs {self.size}")
        self.color.write(np.ascontiguousarray(eye.color[::-1]).tobytes())
        if self.depth is not None:
            self.depth.write(np.ascontiguousarray(np.asarray(eye.depth, dtype=np.float32)[::-1]).tobytes())
        self.pose, self.fov = eye.pose, eye.fov

    def release(self) -> None:
        self.color.release()
        if self.depth is not None:
            self.depth.release()


class DisplayTarget:
    """The image scanned out for one eye: an sRGB colour attachment plus a depth attachment
    (used by the forward depth warp's depth test), ``width`` x ``height`` pixels."""

    def __init__(self, ctx: moderngl.Context, width: int, height: int) -> None:
        if width <= 0 or height <= 0:
            raise WarpError("display target", f"size must be positive, got {width}x{height}")
        self.ctx = ctx
        self.width, self.height = int(width), int(height)
        self.color = ctx.texture((self.width, self.height), 4, internal_format=GL_SRGB8_ALPHA8)
        self.depth = ctx.depth_renderbuffer((self.width, self.height))
        self.fbo = ctx.framebuffer(color_attachments=[self.color], depth_attachment=self.depth)

    @property
    def size(self) -> tuple[int, int]:
        return self.width, self.height

    def gl_rect(self, rect: Rect) -> Rect:
        """(x, y_top, w, h) in displayed pixels → GL's (x, y_bottom, w, h), clipped to the target."""
        x, y, w, h = (int(v) for v in rect)
        x0, y0 = max(0, x), max(0, y)
        x1, y1 = min(self.width, x + w), min(self.height, y + h)
        if x1 <= x0 or y1 <= y0:
            raise WarpError("scissor", f"{rect} lies outside the {self.width}x{self.height} display")
        return x0, self.height - y1, x1 - x0, y1 - y0

    def use(self, scissor: Rect | None = None) -> None:
        """Bind for drawing: full viewport, sRGB writes on, scissor (displayed pixels) or none."""
        self.fbo.use()
        self.fbo.viewport = (0, 0, self.width, self.height)
        self.fbo.scissor = None if scissor is None else self.gl_rect(scissor)
        self.ctx.enable_direct(GL_FRAMEBUFFER_SRGB)

    def clear(self, rgba: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 1.0), scissor: Rect | None = None) -> None:
        """Fill with ``rgba`` (linear, 0..1; default opaque black) and depth 1.0, within ``scissor``."""
        self.use(scissor)
        self.fbo.clear(*rgba, depth=1.0)

    def read(self) -> np.ndarray:
        """The displayed image, (height, width, 4) uint8 sRGB, row 0 = top scanline."""
        self.ctx.finish()
        raw = self.fbo.read(components=4, alignment=1)
        return _top_row_first(raw, "u1", self.width, self.height, 4)

    def release(self) -> None:
        release_framebuffer(self.ctx, self.fbo)
        self.color.release()
        self.depth.release()
