"""How large an image this GL context can take, checked before anything is allocated.

A texture, render buffer or viewport larger than the driver's limits makes moderngl fail late
with ``the framebuffer is not complete (INCOMPLETE_ATTACHMENT)``. These checks turn that into
one WarpError naming the option or file and the limit. The limits are the context's own
(``GL_MAX_TEXTURE_SIZE``, ``GL_MAX_RENDERBUFFER_SIZE``, ``GL_MAX_VIEWPORT_DIMS``; 16384 on Mesa
llvmpipe). A driver may also refuse one buffer that is too large in bytes although each side is
within the limits (llvmpipe refuses a 4x multisampled 12000x12000 colour buffer of 2.3 GB), so
m2p allocates at most :data:`MAX_BUFFER_BYTES` per GL buffer.
"""

from __future__ import annotations

import moderngl

from warp.errors import WarpError

__all__ = ["MAX_BUFFER_BYTES", "max_image_size", "check_image_size"]

MAX_BUFFER_BYTES = 2**31
"""The largest single GL buffer (texture or render buffer) m2p allocates, bytes (2 GiB)."""


def max_image_size(ctx: moderngl.Context) -> tuple[int, int]:
    """The largest (width, height) in pixels that a texture, a render buffer and a viewport of
    ``ctx`` all allow."""
    info = ctx.info
    side = min(int(info["GL_MAX_TEXTURE_SIZE"]), int(info["GL_MAX_RENDERBUFFER_SIZE"]))
    vw, vh = (int(v) for v in info["GL_MAX_VIEWPORT_DIMS"])
    return min(side, vw), min(side, vh)


def check_image_size(ctx: moderngl.Context, width: int, height: int, where: str, *,
                     bytes_per_pixel: int = 4, buffer: str = "colour buffer") -> None:
    """WarpError at ``where`` unless a ``width`` x ``height`` pixel image fits ``ctx``'s limits
    and its largest buffer (``bytes_per_pixel`` bytes a pixel, named ``buffer`` in the message)
    fits :data:`MAX_BUFFER_BYTES`."""
    max_w, max_h = max_image_size(ctx)
    if width > max_w or height > max_h:
        raise WarpError(where, f"{width}x{height} pixels is more than this GL driver allows: at most {max_w}x{max_h} "
                               "(GL_MAX_TEXTURE_SIZE, GL_MAX_RENDERBUFFER_SIZE, GL_MAX_VIEWPORT_DIMS)")
    need = width * height * bytes_per_pixel
    if need > MAX_BUFFER_BYTES:
        raise WarpError(where, f"{width}x{height} pixels needs a {need / 2**20:.0f} MiB {buffer}; "
                               f"at most {MAX_BUFFER_BYTES // 2**20} MiB per GL buffer")
