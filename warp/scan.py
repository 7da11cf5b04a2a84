"""Scan geometry: which scanline a pixel is on and where the bands of a continuous warp lie.

A display scans ``N`` scanlines along its scan direction: rows for top-to-bottom and
bottom-to-top, columns for left-to-right and right-to-left. Scanline ``i`` (0 = first out)
gets the interpolation fraction ``t = i / (N - 1)`` between the first and last scanline's
poses (``t = 0`` when N = 1). Pixel coordinates here are displayed ones (row 0 = top).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from warp.eye import SCAN_DIRECTIONS
from warp.errors import WarpError
from warp.pacing import band_edges

__all__ = ["scanline_count", "scanline_of", "scan_fractions", "gl_scan_coefficients", "Band", "bands", "panel_lines"]


def _check(direction: str) -> None:
    if direction not in SCAN_DIRECTIONS:
        raise WarpError("scan", f"direction must be one of {', '.join(SCAN_DIRECTIONS)}, got {direction!r}")


def scanline_count(width: int, height: int, direction: str) -> int:
    """How many scanlines the display has along ``direction``."""
    _check(direction)
    return height if direction in ("top-to-bottom", "bottom-to-top") else width


def panel_lines(width: int, height: int, direction: str, eyes: str) -> int:
    """Scan positions across the panel: :func:`scanline_count` of one eye (``width`` x
    ``height``), twice that when the eyes are scanned one after the other (``eyes`` =
    "sequential"; "simultaneous" scans both at once). The model and the daemon both count here."""
    n = scanline_count(width, height, direction)
    return 2 * n if eyes == "sequential" else n


def scanline_of(width: int, height: int, direction: str) -> np.ndarray:
    """(height, width) int array: the scanline index of every displayed pixel (row 0 top)."""
    _check(direction)
    rows, cols = np.mgrid[0:height, 0:width]
    return {"top-to-bottom": rows, "bottom-to-top": height - 1 - rows, "left-to-right": cols, "right-to-left": width - 1 - cols}[direction]


def scan_fractions(width: int, height: int, direction: str) -> np.ndarray:
    """(height, width) float array: t = scanline / (N - 1) per displayed pixel."""
    n = scanline_count(width, height, direction)
    return scanline_of(width, height, direction) / max(n - 1, 1)


def gl_scan_coefficients(width: int, height: int, direction: str) -> tuple[float, float, float]:
    """(a, b, c) with t = a * x + b * y + c, where (x, y) = gl_FragCoord.xy - 0.5 are GL pixel
    indices (y counted from the BOTTOM row). Used by every per-scanline shader."""
    n = scanline_count(width, height, direction)
    k = 1.0 / max(n - 1, 1)
    return {
        "top-to-bottom": (0.0, -k, (height - 1) * k),
        "bottom-to-top": (0.0, k, 0.0),
        "left-to-right": (k, 0.0, 0.0),
        "right-to-left": (-k, 0.0, (width - 1) * k),
    }[direction]


@dataclass(frozen=True, slots=True)
class Band:
    """One band of a continuous warp: scanlines ``first_line..last_line`` (inclusive, in scan
    order), their fractions ``t_first``/``t_last``, and the ``rect`` (x, y, w, h) it covers in
    displayed pixels (row 0 top)."""

    index: int
    first_line: int
    last_line: int
    t_first: float
    t_last: float
    rect: tuple[int, int, int, int]


def bands(width: int, height: int, direction: str, count: int) -> list[Band]:
    """Split the display into ``count`` bands of (nearly) equal scanline counts, in scan order:
    band b starts at scanline ``ceil(b * N / count)`` (:func:`warp.pacing.band_edges`)."""
    n = scanline_count(width, height, direction)
    if not 1 <= count <= n:
        raise WarpError("bands", f"need 1 <= bands <= {n} scanlines, got {count}")
    edges = band_edges(n, count)          # the model's band geometry (warp.pacing)
    k = 1.0 / max(n - 1, 1)
    out = []
    for i in range(count):
        a, b = int(edges[i]), int(edges[i + 1]) - 1  # scanlines a..b
        if direction == "top-to-bottom":
            rect = (0, a, width, b - a + 1)
        elif direction == "bottom-to-top":
            rect = (0, height - 1 - b, width, b - a + 1)
        elif direction == "left-to-right":
            rect = (a, 0, b - a + 1, height)
        else:
            rect = (width - 1 - b, 0, b - a + 1, height)
        out.append(Band(i, a, b, a * k, b * k, rect))
    return out
