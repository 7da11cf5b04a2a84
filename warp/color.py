"""sRGB transfer functions (IEC 61966-2-1), the one copy: eye buffers and display targets are
sRGB-encoded, blending and warping happen in linear light.

Values are floats in 0..1 (divide 8-bit values by 255 first); computed in float64.
"""

from __future__ import annotations

import numpy as np

__all__ = ["srgb_to_linear", "linear_to_srgb"]


def srgb_to_linear(c: np.ndarray | tuple[float, ...] | float) -> np.ndarray:
    """sRGB-encoded values in 0..1 → linear light."""
    c = np.asarray(c, dtype=np.float64)
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


def linear_to_srgb(c: np.ndarray | tuple[float, ...] | float) -> np.ndarray:
    """Linear light (clipped to 0..1) → sRGB-encoded values in 0..1."""
    c = np.clip(np.asarray(c, dtype=np.float64), 0.0, 1.0)
    return np.where(c <= 0.0031308, c * 12.92, 1.055 * c ** (1 / 2.4) - 0.055)
