"""A rigid head (or eye) pose, world from local, and the few operations every layer needs.

Orientation is a unit quaternion scalar last ``(x, y, z, w)``; position in metres; OpenXR axes.
Vectorised work over many poses uses scipy's ``Rotation``/``Slerp`` directly on arrays.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from devices.samples import Quat, Vec3

if TYPE_CHECKING:
    from scipy.spatial.transform import Rotation

__all__ = ["Pose", "IDENTITY", "slerp", "slerp_quaternions", "angle_between_deg", "angles_between_deg", "rotate_vector",
           "unit_quaternion"]


def _shown(q: object) -> object:
    return q if isinstance(q, tuple) else tuple(np.ravel(np.asarray(q, dtype=float)).tolist())


def unit_quaternion(q: Quat | np.ndarray) -> np.ndarray:
    """``q`` scaled to unit length, without overflow or underflow for any finite components
    (it is divided by its largest absolute component first, so 1e300 or 1e-300 are fine).

    ValueError when ``q`` is not 4 finite numbers, is all zero (norm below 1e-9), or the
    result is not finite.
    """
    v = np.asarray(q, dtype=float)
    if v.shape != (4,) or not np.isfinite(v).all():
        raise ValueError(f"orientation must be 4 finite numbers, not all zero: {_shown(q)}")
    scale = float(np.abs(v).max())
    norm = scale * float(np.linalg.norm(v / scale)) if scale > 0 else 0.0
    if norm < 1e-9:
        raise ValueError(f"orientation must be 4 finite numbers, not all zero: {_shown(q)}")
    u = (v / scale) / float(np.linalg.norm(v / scale))
    if not np.isfinite(u).all():
        raise ValueError(f"orientation cannot be normalised to unit length: {_shown(q)}")
    return u


@dataclass(frozen=True, slots=True)
class Pose:
    """World-from-local rigid transform: orientation (x, y, z, w), position in metres."""

    orientation: Quat = (0.0, 0.0, 0.0, 1.0)
    position: Vec3 = (0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        q = unit_quaternion(self.orientation)
        if len(self.position) != 3 or not np.isfinite(self.position).all():
            raise ValueError(f"position must be 3 finite numbers: {self.position}")
        object.__setattr__(self, "orientation", tuple(float(v) for v in q))
        object.__setattr__(self, "position", tuple(float(v) for v in self.position))

    @property
    def rotation(self) -> Rotation:
        from scipy.spatial.transform import Rotation  # imported here: scipy.spatial costs 0.3 s at start-up
        return Rotation.from_quat(self.orientation)

    def matrix(self) -> np.ndarray:
        """4x4 world-from-local matrix (float64)."""
        m = np.eye(4)
        m[:3, :3] = self.rotation.as_matrix()
        m[:3, 3] = self.position
        return m

    def inverse_matrix(self) -> np.ndarray:
        """4x4 local-from-world matrix (the view matrix when the pose is an eye's)."""
        r = self.rotation.as_matrix()
        m = np.eye(4)
        m[:3, :3] = r.T
        m[:3, 3] = -r.T @ np.asarray(self.position)
        return m


IDENTITY = Pose()


def slerp_quaternions(qa: np.ndarray, qb: np.ndarray, t: np.ndarray | float) -> np.ndarray:
    """Row-wise slerp of unit quaternions (N, 4) x,y,z,w from qa to qb at fractions t (N,) or one
    fraction: the one slerp (:func:`slerp` of two poses, the pose history's interpolation).

    The short arc: qb is taken on qa's hemisphere. Below 1e-9 rad apart it is a normalised lerp.
    Plain numpy, so that one row costs a few array operations.
    """
    qa = np.atleast_2d(np.asarray(qa, dtype=float))
    qb = np.atleast_2d(np.asarray(qb, dtype=float))
    f = np.broadcast_to(np.asarray(t, dtype=float), (max(len(qa), len(qb)),))
    d = np.einsum("ij,ij->i", qa, qb)
    qb = np.where(d[:, None] < 0.0, -qb, qb)
    theta = np.arccos(np.minimum(np.abs(d), 1.0))
    small = theta < 1e-9
    s = np.where(small, 1.0, np.sin(theta))
    wa = np.where(small, 1.0 - f, np.sin((1.0 - f) * theta) / s)
    wb = np.where(small, f, np.sin(f * theta) / s)
    q = wa[:, None] * qa + wb[:, None] * qb
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def slerp(a: Pose, b: Pose, t: float) -> Pose:
    """Interpolate a → b at fraction t (0 gives a): slerp of orientation on the short arc, lerp of position."""
    q = slerp_quaternions(np.asarray(a.orientation), np.asarray(b.orientation), t)[0]
    p = (1 - t) * np.asarray(a.position) + t * np.asarray(b.position)
    return Pose(tuple(q), tuple(p))


def angles_between_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise rotation angle from orientation a to orientation b, degrees in [0, 180]: the one
    angle-between-orientations function (scalar callers use :func:`angle_between_deg`).

    a, b: (N, 4) or (4,) quaternions (x, y, z, w), any non-zero length (each row is divided by
    its largest component, then normalised). With unit rows at 4-D angle phi (cos phi = |a.b|,
    b taken on a's hemisphere), |a - b| = 2 sin(phi/2) and |a + b| = 2 cos(phi/2), so the rotation
    angle 2 phi = 4 atan2(|a - b|, |a + b|): accurate near 0 and 180 degrees, where
    2 acos(|a.b|) loses half its digits.
    """
    ua, ub = _unit_rows(a), _unit_rows(b)
    sign = np.where(np.einsum("...i,...i->...", ua, ub) < 0.0, -1.0, 1.0)[..., None]
    ub = ub * sign
    return np.degrees(4.0 * np.arctan2(np.linalg.norm(ua - ub, axis=-1), np.linalg.norm(ua + ub, axis=-1)))


def _unit_rows(q: np.ndarray) -> np.ndarray:
    v = np.asarray(q, dtype=float)
    scale = np.abs(v).max(axis=-1, keepdims=True)
    v = v / np.where(scale > 0, scale, 1.0)
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def angle_between_deg(a: Quat, b: Quat) -> float:
    """The rotation angle from orientation a to orientation b, degrees, in [0, 180]
    (:func:`angles_between_deg` of one pair; ValueError for a quaternion that is not 4 finite,
    non-zero numbers)."""
    return float(angles_between_deg(unit_quaternion(a), unit_quaternion(b)))


def rotate_vector(q: Quat, v: Vec3) -> Vec3:
    """R(q) v for one unit quaternion q (x, y, z, w) and one vector, as plain floats.

    For a single vector per call (a 1 kHz driver thread) this is about 20x faster than
    ``Rotation.from_quat(q).apply(v)``; arrays of vectors should use ``Rotation`` directly.
    Uses t = 2 q_vec x v, v' = v + w t + q_vec x t.
    """
    x, y, z, w = q
    vx, vy, vz = v
    tx = 2.0 * (y * vz - z * vy)
    ty = 2.0 * (z * vx - x * vz)
    tz = 2.0 * (x * vy - y * vx)
    return (vx + w * tx + y * tz - z * ty, vy + w * ty + z * tx - x * tz, vz + w * tz + x * ty - y * tx)
