"""Image files in and out of warp/: PNG colour (RGBA8, sRGB) and .npy depth (float32 metres,
or GL window depth [0, 1] with the projection's near and far planes: :func:`read_window_depth`).

Arrays are (H, W, 4) uint8 / (H, W) float32 with row 0 the top scanline. Writes are atomic
(temporary file in the same folder, then rename), so a failed run leaves nothing half-written.
Every problem is a WarpError naming the file.
"""

from __future__ import annotations

import os

import numpy as np
from PIL import Image, UnidentifiedImageError

from devices.atomic import atomic_write
from warp.errors import WarpError
from warp.eye import linear_depth_from_window

__all__ = ["read_png", "write_png", "read_depth", "read_window_depth", "write_depth"]


def read_png(path: str | os.PathLike) -> np.ndarray:
    """An image file (PNG or anything Pillow reads) as (H, W, 4) uint8 RGBA, row 0 top."""
    try:
        with Image.open(path) as im:
            return np.array(im.convert("RGBA"), dtype=np.uint8)
    except FileNotFoundError:
        raise WarpError(str(path), "no such file") from None
    except (UnidentifiedImageError, OSError, ValueError) as err:
        raise WarpError(str(path), f"not a readable image ({err})") from None


def _load_depth_array(path: str | os.PathLike) -> np.ndarray:
    """A .npy file holding a 2-D float array (anything else is a WarpError naming the file)."""
    try:
        d = np.load(path, allow_pickle=False)
    except FileNotFoundError:
        raise WarpError(str(path), "no such file") from None
    except (OSError, ValueError) as err:
        raise WarpError(str(path), f"not a readable .npy array ({err})") from None
    if d.ndim != 2 or not np.issubdtype(d.dtype, np.floating):
        raise WarpError(str(path), f"depth must be a 2-D float array, got {d.shape} {d.dtype}")
    return d


def read_depth(path: str | os.PathLike) -> np.ndarray:
    """A .npy depth map: (H, W) finite, positive float metres → float32."""
    d = _load_depth_array(path)
    if not (np.isfinite(d).all() and (d > 0).all()):
        raise WarpError(str(path), "depth must be finite and positive (linear metres along -Z)")
    return d.astype(np.float32)


def read_window_depth(path: str | os.PathLike, near_m: float, far_m: float) -> np.ndarray:
    """A .npy GL depth buffer: (H, W) float window depth in [0, 1] written with near and far
    planes ``near_m``, ``far_m`` (metres) → float32 linear metres along -Z
    (:func:`warp.eye.linear_depth_from_window`). Values outside [0, 1] are a WarpError naming
    the file and the first such pixel (row 0 = top)."""
    d = _load_depth_array(path)
    try:
        return linear_depth_from_window(d, near_m, far_m)
    except WarpError as err:
        raise WarpError(str(path), f"GL window depth: {err.what}") from None


def write_png(path: str | os.PathLike, rgba: np.ndarray) -> None:
    """Write (H, W, 4) or (H, W, 3) uint8, row 0 top, as PNG, atomically."""
    a = np.asarray(rgba)
    if a.dtype != np.uint8 or a.ndim != 3 or a.shape[2] not in (3, 4):
        raise WarpError(str(path), f"image must be (H, W, 3|4) uint8, got {a.shape} {a.dtype}")
    im = Image.fromarray(np.ascontiguousarray(a), "RGBA" if a.shape[2] == 4 else "RGB")
    atomic_write(path, lambda f: im.save(f, format="PNG"), binary=True, error=WarpError)


def write_depth(path: str | os.PathLike, depth: np.ndarray) -> None:
    """Write a (H, W) depth map as float32 .npy, atomically."""
    d = np.asarray(depth, dtype=np.float32)
    atomic_write(path, lambda f: np.save(f, d, allow_pickle=False), binary=True, error=WarpError)
