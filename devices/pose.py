"""A rigid head (or eye) pose, world from local, and the few operations every layer needs.

Orientation is a unit quaternion scalar last ``(x, y, z, w)``; position in metres; OpenXR axes.
Vectorised work over many poses uses scipy's ``Rotation``/``Slerp`` directly on arrays.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from devices.samples import Quat, Vec3

__all__ = ["Pose", "IDENTITY", "slerp", "angle_between_deg", "unit_quaternion"]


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


def slerp(a: Pose, b: Pose, t: float) -> Pose:
    """Interpolate a → b at fraction t (0 gives a): slerp of orientation on the short arc, lerp of position."""
    qa = np.asarray(a.orientation)
    qb = np.asarray(b.orientation)
    if float(qa @ qb) < 0.0:  # hemisphere-align so the short way round is taken
        qb = -qb
    dot = min(1.0, abs(float(qa @ qb)))
    theta = np.arccos(dot)
    if theta < 1e-9:
        q = qa + t * (qb - qa)
    else:
        q = (np.sin((1 - t) * theta) * qa + np.sin(t * theta) * qb) / np.sin(theta)
    p = (1 - t) * np.asarray(a.position) + t * np.asarray(b.position)
    return Pose(tuple(q), tuple(p))


def angle_between_deg(a: Quat, b: Quat) -> float:
    """The rotation angle from orientation a to orientation b, degrees, in [0, 180]."""
    d = abs(float(np.dot(unit_quaternion(a), unit_quaternion(b))))
    return float(np.degrees(2.0 * np.arccos(min(1.0, d))))
