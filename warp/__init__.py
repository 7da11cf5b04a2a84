"""warp/: the late-warp compositor. Turns a rendered frame and head poses into the image that is
scanned out: GL context, shaders, warps, layers, the warpd daemon. Imports devices/, never latency/.

The core: :class:`Compositor` (one display: a warp, the warp-age limits, layers) over the warps
of one interface (``RotationWarp`` here; ``ForwardDepthWarp``, ``ReverseDepthWarp`` by mode
name), GPU resources in :mod:`warp.gpu` (the one place GL's bottom-left origin is converted),
and :class:`ContinuousWarp` for band-by-band warping that races the beam.

Exports are loaded lazily (PEP 562), so the pure parts (pacing, limits, scan geometry) can be
imported without moderngl: the latency model uses them on machines with no GL stack.
"""

from importlib import import_module

_EXPORTS = {
    "Compositor": "warp.compositor", "MODES": "warp.compositor", "warp_class": "warp.compositor",
    "create_context": "warp.context",
    "ContinuousWarp": "warp.continuous",
    "GLContextError": "warp.errors", "WarpError": "warp.errors",
    "SCAN_DIRECTIONS": "warp.eye", "DisplaySpec": "warp.eye", "EyeBuffer": "warp.eye", "Fov": "warp.eye",
    "DisplayTarget": "warp.gpu", "EyeTextures": "warp.gpu", "load_program": "warp.gpu",
    "DEFAULT_LIMITS": "warp.limits", "WarpLimits": "warp.limits",
    "RotationWarp": "warp.rotation",
}

__all__ = list(_EXPORTS)


def __getattr__(name: str):
    if name in _EXPORTS:
        value = getattr(import_module(_EXPORTS[name]), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'warp' has no attribute {name!r}")
