"""The one factory for OpenGL contexts: headless moderngl through EGL, OpenGL 3.3 core or newer.

Works on Mesa's llvmpipe (any machine) and on NVIDIA. ``GLCONTEXT_DEVICE_INDEX`` (read by
moderngl's EGL backend) picks the EGL device on machines with several.
"""

from __future__ import annotations

import os

import moderngl

from warp.errors import GLContextError

__all__ = ["create_context", "EGL_INSTALL_HINT"]

EGL_INSTALL_HINT = "install Mesa's EGL: apt-get install -y libegl1 libegl-mesa0 libgl1-mesa-dri libgbm1"


def create_context(require: int = 330) -> moderngl.Context:
    """A standalone (headless) GL context on EGL; raises GLContextError with an install hint."""
    try:
        return moderngl.create_standalone_context(backend="egl", require=require)
    except Exception as err:  # moderngl/glcontext raise bare Exception types here
        device = os.environ.get("GLCONTEXT_DEVICE_INDEX")
        where = f"EGL device {device}" if device else "EGL"
        raise GLContextError(where, f"no OpenGL {require // 100}.{require % 100 // 10} context ({err}); {EGL_INSTALL_HINT}") from None
