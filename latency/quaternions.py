"""Vectorised unit-quaternion arithmetic on (N, 4) arrays, scalar last (x, y, z, w), in numpy.

The closed loop (latency.registration) works on one orientation per sampled scanline of every
refresh, hundreds of thousands at a time; scipy's ``Rotation`` is 5 to 15 times slower on
arrays of that size because it builds objects and checks its inputs, so these few operations
are written out on plain arrays. Angles are radians; rotation vectors are axis × angle (rad).
They are checked against scipy in tests/latency/test_quaternions.py.
"""

from __future__ import annotations

import numpy as np

__all__ = ["multiply", "conjugate", "from_rotvec", "to_rotvec", "angle_between", "slerp", "align"]


def _norm(v: np.ndarray) -> np.ndarray:
    """Euclidean norm along the last axis (einsum: faster than numpy.linalg.norm on many rows)."""
    return np.sqrt(np.einsum("...i,...i->...", v, v))


def multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product a ⊗ b (the rotation b, then a), rows broadcast."""
    ax, ay, az, aw = np.moveaxis(np.asarray(a, dtype=np.float64), -1, 0)
    bx, by, bz, bw = np.moveaxis(np.asarray(b, dtype=np.float64), -1, 0)
    return np.stack([aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx,
                     aw * bz + ax * by - ay * bx + az * bw,
                     aw * bw - ax * bx - ay * by - az * bz], axis=-1)


def conjugate(q: np.ndarray) -> np.ndarray:
    """The inverse rotation of unit quaternions."""
    out = np.array(q, dtype=np.float64, copy=True)
    out[..., :3] *= -1.0
    return out


def from_rotvec(v: np.ndarray) -> np.ndarray:
    """Unit quaternions of rotation vectors (axis × angle, rad)."""
    v = np.asarray(v, dtype=np.float64)
    angle = _norm(v)
    half = 0.5 * angle
    # sin(half) / angle, with its series near 0 (exact to double precision below 1e-4 rad)
    k = np.where(angle > 1e-4, np.sin(half) / np.where(angle > 1e-4, angle, 1.0), 0.5 - angle * angle / 48.0)
    return np.concatenate([v * k[..., None], np.cos(half)[..., None]], axis=-1)


def to_rotvec(q: np.ndarray) -> np.ndarray:
    """Rotation vectors (rad) of unit quaternions, the short way round (angle in [0, π])."""
    q = np.asarray(q, dtype=np.float64)
    q = np.where(q[..., 3:4] < 0, -q, q)
    s = _norm(q[..., :3])
    angle = 2.0 * np.arctan2(s, q[..., 3])
    k = np.where(s > 1e-12, angle / np.where(s > 1e-12, s, 1.0), 2.0)
    return q[..., :3] * k[..., None]


def align(q: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """``q`` with each row's sign flipped onto the hemisphere of ``ref`` (same rotation)."""
    d = np.einsum("...i,...i->...", q, ref)
    return np.where(d[..., None] < 0, -q, q)


def angle_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Rotation angle (rad, in [0, π]) from each a to each b; stable for tiny angles.

    4 atan2(|a - b|, |a + b|) with b on a's hemisphere: the shorter of the two is the aligned
    difference (|a ± b|² = 2 ± 2 a·b), so no sign flip of b is made."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    d, s = a - b, a + b
    dd, ss = np.einsum("...i,...i->...", d, d), np.einsum("...i,...i->...", s, s)
    return 4.0 * np.arctan2(np.sqrt(np.minimum(dd, ss)), np.sqrt(np.maximum(dd, ss)))


def slerp(a: np.ndarray, b: np.ndarray, f: np.ndarray) -> np.ndarray:
    """Spherical interpolation a → b at fractions f (0 gives a), the short way round; f may
    lie outside [0, 1] (geodesic extension)."""
    a = np.asarray(a, dtype=np.float64)
    b = align(np.asarray(b, dtype=np.float64), a)
    f = np.asarray(f, dtype=np.float64)[..., None]
    half = 2.0 * np.arctan2(_norm(a - b), _norm(a + b))[..., None]
    small = half < 1e-6
    s = np.sin(np.where(small, 1.0, half))
    ka = np.where(small, 1.0 - f, np.sin((1.0 - f) * half) / s)
    kb = np.where(small, f, np.sin(f * half) / s)
    q = ka * a + kb * b
    return q / _norm(q)[..., None]
