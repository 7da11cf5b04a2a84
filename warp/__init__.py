"""warp/: the late-warp compositor. Turns a rendered frame and head poses into the image that is
scanned out: GL context, shaders, warps, layers, the warpd daemon. Imports devices/, never latency/.

The core: :class:`Compositor` (one display: a warp, the warp-age limits, layers) over the warps
of one interface (``RotationWarp`` here; ``ForwardDepthWarp``, ``ReverseDepthWarp`` by mode
name), GPU resources in :mod:`warp.gpu` (the one place GL's bottom-left origin is converted),
and :class:`ContinuousWarp` for band-by-band warping that races the beam.
"""

from warp.compositor import MODES, Compositor, warp_class
from warp.context import create_context
from warp.continuous import ContinuousWarp
from warp.errors import GLContextError, WarpError
from warp.eye import SCAN_DIRECTIONS, DisplaySpec, EyeBuffer, Fov
from warp.gpu import DisplayTarget, EyeTextures, load_program
from warp.limits import DEFAULT_LIMITS, WarpLimits
from warp.rotation import RotationWarp

__all__ = [
    "create_context",
    "WarpError",
    "GLContextError",
    "Fov",
    "EyeBuffer",
    "DisplaySpec",
    "SCAN_DIRECTIONS",
    "EyeTextures",
    "DisplayTarget",
    "load_program",
    "Compositor",
    "MODES",
    "warp_class",
    "RotationWarp",
    "ContinuousWarp",
    "WarpLimits",
    "DEFAULT_LIMITS",
]
