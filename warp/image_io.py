"""Image files in and out of warp/: PNG colour (RGBA8, sRGB) and .npy depth (float32 metres,
or GL window depth [0, 1] with the projection's near and far planes: :func:`read_window_depth`).

Arrays are (H, W, 4) uint8 / (H, W) float32 with row 0 the top scanline. Writes are atomic
(temporary file in the same folder, then rename), so a failed run leaves nothing half-written.
Every problem is a WarpError naming the file.
"""

from __future__ import annotations

import os
import warnings

import numpy as np
from PIL import Image, UnidentifiedImageError

from devices.files import file_problem
from devices.atomic import Writer, atomic_write_many
from warp.errors import WarpError
from warp.eye import linear_depth_from_window

__all__ = ["read_png", "write_png", "read_depth", "read_window_depth", "write_depth", "write_png_and_depth"]


def _to_rgba8(im: Image.Image, path: str) -> np.ndarray:
    """Any Pillow image as (H, W, 4) uint8 RGBA. 16-bit greyscale (modes I;16* and I with
    values in 0..65535, as Pillow opens 16-bit PNGs) is scaled to 8 bits (v / 257, rounded;
    the sRGB encoding is kept), never clamped. Float images are refused."""
    if im.mode.startswith("I;16") or im.mode == "I":
        v = np.asarray(im).astype(np.int64)
        if v.size and (v.min() < 0 or v.max() > 65535):
            raise WarpError(path, f"{im.mode} image with values outside 0..65535 is not supported: write 8- or 16-bit")
        grey = ((v * 255 + 32767) // 65535).astype(np.uint8)
        return np.dstack([grey, grey, grey, np.full_like(grey, 255)])
    if im.mode == "F":
        raise WarpError(path, "32-bit float images are not supported: write 8- or 16-bit PNG")
    return np.array(im.convert("RGBA"), dtype=np.uint8)


def read_png(path: str | os.PathLike, max_size: tuple[int, int] | None = None) -> np.ndarray:
    """An image file (PNG or anything Pillow reads) as (H, W, 4) uint8 RGBA, row 0 top.

    16-bit greyscale is scaled to 8 bits (not clamped). ``max_size`` ``(width, height)`` in
    pixels, when given, is checked before the pixels are decoded (the GL texture limit)."""
    if (problem := file_problem(path)):
        raise WarpError(str(path), problem)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", Image.DecompressionBombWarning)  # max_size bounds it
            with Image.open(path) as im:
                w, h = im.size
                if max_size is not None and (w > max_size[0] or h > max_size[1]):
                    raise WarpError(str(path), f"image is {w}x{h} pixels; this GL driver takes at most {max_size[0]}x{max_size[1]}")
                return _to_rgba8(im, str(path))
    except Image.DecompressionBombError as err:
        raise WarpError(str(path), f"image too large for Pillow ({err})") from None
    except (UnidentifiedImageError, OSError, ValueError) as err:
        raise WarpError(str(path), f"not a readable image ({err})") from None


_NPY_MAGIC = b"\x93NUMPY"


def _load_depth_array(path: str | os.PathLike) -> np.ndarray:
    """A .npy file holding a 2-D float array (anything else is a WarpError naming the file)."""
    if (problem := file_problem(path)):
        raise WarpError(str(path), problem)
    try:
        with open(path, "rb") as f:
            if f.read(len(_NPY_MAGIC)) != _NPY_MAGIC:
                raise WarpError(str(path), "not an .npy file (no NumPy header)")
            f.seek(0)
            d = np.lib.format.read_array(f, allow_pickle=False)
    except (OSError, ValueError, EOFError) as err:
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


def _png_file(path: str | os.PathLike, rgba: np.ndarray) -> tuple[str | os.PathLike, Writer, bool]:
    a = np.asarray(rgba)
    if a.dtype != np.uint8 or a.ndim != 3 or a.shape[2] not in (3, 4):
        raise WarpError(str(path), f"image must be (H, W, 3|4) uint8, got {a.shape} {a.dtype}")
    im = Image.fromarray(np.ascontiguousarray(a), "RGBA" if a.shape[2] == 4 else "RGB")
    return path, lambda f: im.save(f, format="PNG"), True


def _depth_file(path: str | os.PathLike, depth: np.ndarray) -> tuple[str | os.PathLike, Writer, bool]:
    d = np.asarray(depth, dtype=np.float32)
    return path, lambda f: np.save(f, d, allow_pickle=False), True


def write_png(path: str | os.PathLike, rgba: np.ndarray) -> None:
    """Write (H, W, 4) or (H, W, 3) uint8, row 0 top, as PNG, atomically."""
    atomic_write_many([_png_file(path, rgba)], error=WarpError)


def write_depth(path: str | os.PathLike, depth: np.ndarray) -> None:
    """Write a (H, W) depth map as float32 .npy, atomically."""
    atomic_write_many([_depth_file(path, depth)], error=WarpError)


def write_png_and_depth(png_path: str | os.PathLike, rgba: np.ndarray, depth_path: str | os.PathLike, depth: np.ndarray) -> None:
    """Write a colour PNG and a depth .npy as one: both files appear, or neither (and any old
    files at those paths are kept) — :func:`devices.atomic.atomic_write_many`."""
    atomic_write_many([_png_file(png_path, rgba), _depth_file(depth_path, depth)], error=WarpError)
