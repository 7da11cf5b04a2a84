"""The error base of warp/."""

from devices.errors import M2PError

__all__ = ["WarpError", "GLContextError"]


class WarpError(M2PError):
    """Base of every error raised by warp/ (context, shaders, inputs, daemon protocol)."""


class GLContextError(WarpError):
    """No OpenGL 3.3 context could be created (EGL or Mesa missing, bad device index)."""
