"""The one factory for OpenGL contexts: headless moderngl through EGL, OpenGL 3.3 core or newer.

Works on Mesa's llvmpipe (any machine) and on NVIDIA. ``GLCONTEXT_DEVICE_INDEX`` (read by
moderngl's EGL backend, glcontext) picks the EGL device on machines with several.
"""

from __future__ import annotations

import os

import moderngl

from warp.errors import GLContextError

__all__ = ["create_context", "EGL_INSTALL_HINT", "DEVICE_INDEX_VARIABLE"]

EGL_INSTALL_HINT = "install Mesa's EGL: apt-get install -y libegl1 libegl-mesa0 libgl1-mesa-dri libgbm1"
DEVICE_INDEX_VARIABLE = "GLCONTEXT_DEVICE_INDEX"


def create_context(require: int = 330) -> moderngl.Context:
    """A standalone (headless) GL context on EGL; raises GLContextError saying what to do."""
    device = os.environ.get(DEVICE_INDEX_VARIABLE)
    if device is not None and not device.strip().isdigit():
        raise GLContextError(DEVICE_INDEX_VARIABLE, f"must be a non-negative integer (an EGL device index), got {device!r}")
    try:
        return moderngl.create_standalone_context(backend="egl", require=require)
    except Exception as err:  # moderngl/glcontext raise bare Exception types here
        version = f"{require // 100}.{require % 100 // 10}"
        if device is not None and "device" in str(err):
            raise GLContextError(f"EGL device {device}", f"no OpenGL {version} context ({err}); unset {DEVICE_INDEX_VARIABLE} or pick another index") from None
        raise GLContextError("EGL", f"no OpenGL {version} context ({err}); {EGL_INSTALL_HINT}") from None
