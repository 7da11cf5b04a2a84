"""warp/: the late-warp compositor. Turns a rendered frame and head poses into the image that is
scanned out: GL context, shaders, warps, layers, the warpd daemon. Imports devices/, never latency/."""

from warp.context import create_context
from warp.errors import GLContextError, WarpError

__all__ = ["create_context", "WarpError", "GLContextError"]
