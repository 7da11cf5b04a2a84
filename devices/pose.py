"""A rigid head (or eye) pose, world from local, and the orientation maths of every layer.

Orientation is a unit quaternion scalar last ``(x, y, z, w)``; position in metres; OpenXR axes.
Angles are radians unless the name ends in ``_deg``; rotation vectors are axis x angle (rad);
angular velocity rad/s, world frame.

Each operation is written once here, vectorised over rows (``(..., 4)`` quaternions, ``(..., 3)``
vectors, broadcast): the closed loop (latency.registration) works on hundreds of thousands of
orientations at a time, where scipy's ``Rotation`` is 5 to 15 times slower because it builds
objects and checks its inputs. They are checked against scipy and closed forms in
tests/devices/test_pose.py. The operations: :func:`multiply`, :func:`conjugate`,
:func:`from_rotvec`, :func:`to_rotvec`, :func:`align`, :func:`rotate_vectors` (and
:func:`rotate_vector`, its one-vector case in plain floats), :func:`angles_between` (and the
degree forms), :func:`angular_velocity` (from successive orientations), :func:`slerp_quaternions`
(and :class:`OrientationTrack`, the slerp of a time-ordered sequence). Prediction (rotating on
by a rate) is :func:`devices.predict.predict_orientations`. Rotation matrices for GL (warp/'s
shaders) come from scipy's ``Rotation`` through :attr:`Pose.rotation`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from devices.samples import Quat, Vec3

if TYPE_CHECKING:
    from scipy.spatial.transform import Rotation

__all__ = ["Pose", "IDENTITY", "slerp", "slerp_quaternions", "OrientationTrack", "angle_between_deg",
           "angles_between_deg", "angles_between", "rotate_vector", "rotate_vectors", "unit_quaternion",
           "multiply", "conjugate", "from_rotvec", "to_rotvec", "align", "angular_velocity", "SLERP_MIN_ARC"]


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

    @classmethod
    def from_unit(cls, orientation, position) -> "Pose":
        """A pose from values already checked: ``orientation`` a unit quaternion and ``position``
        3 finite numbers (float rows of the pose history's own answer, say). It skips
        :meth:`__post_init__`'s checks and normalisation (about 0.1 ms of numpy a pose on a busy
        machine: a daemon answering a client's LOCATE or warping makes several); anything from
        outside the process goes through ``Pose(...)``."""
        pose = object.__new__(cls)
        object.__setattr__(pose, "orientation", tuple(float(v) for v in orientation))
        object.__setattr__(pose, "position", tuple(float(v) for v in position))
        return pose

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


def rotate_vectors(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """R(q) v for unit quaternions q (..., 4) and vectors v (..., 3), rows broadcast: body
    vectors into the world for world-from-body q. Uses t = 2 q_vec × v, v' = v + w t + q_vec × t
    (:func:`rotate_vector` is the same formula on one vector in plain floats)."""
    q = np.asarray(q, dtype=np.float64)
    v = np.asarray(v, dtype=np.float64)
    u, w = q[..., :3], q[..., 3:4]
    t = 2.0 * np.cross(u, v)
    return v + w * t + np.cross(u, t)


def rotate_vector(q: Quat, v: Vec3) -> Vec3:
    """R(q) v for one unit quaternion q (x, y, z, w) and one vector, as plain floats: the
    one-vector case of :func:`rotate_vectors`, for a 1 kHz driver thread (about 20x faster than
    ``Rotation.from_quat(q).apply(v)``, and than numpy on one row)."""
    x, y, z, w = q
    vx, vy, vz = v
    tx = 2.0 * (y * vz - z * vy)
    ty = 2.0 * (z * vx - x * vz)
    tz = 2.0 * (x * vy - y * vx)
    return (vx + w * tx + y * tz - z * ty, vy + w * ty + z * tx - x * tz, vz + w * tz + x * ty - y * tx)


def angles_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Rotation angle (rad, in [0, π]) from each unit quaternion a to each b, rows broadcast:
    the one angle-between-orientations formula (:func:`angles_between_deg` normalises first).

    With unit rows at 4-D angle phi (b on a's hemisphere), |a - b| = 2 sin(phi/2) and
    |a + b| = 2 cos(phi/2), so the rotation angle 2 phi = 4 atan2(|a - b|, |a + b|): accurate
    near 0 and π, where 2 acos(|a.b|) loses half its digits. Of the two sums the shorter is the
    aligned difference (|a ± b|² = 2 ± 2 a·b), so no sign flip of b is made."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    d, s = a - b, a + b
    dd, ss = np.einsum("...i,...i->...", d, d), np.einsum("...i,...i->...", s, s)
    return 4.0 * np.arctan2(np.sqrt(np.minimum(dd, ss)), np.sqrt(np.maximum(dd, ss)))


def _unit_rows(q: np.ndarray) -> np.ndarray:
    v = np.asarray(q, dtype=float)
    scale = np.abs(v).max(axis=-1, keepdims=True)
    v = v / np.where(scale > 0, scale, 1.0)
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def angles_between_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """:func:`angles_between` in degrees ([0, 180]) of quaternions (N, 4) or (4,) of any non-zero
    length (each row is divided by its largest component, then normalised)."""
    return np.degrees(angles_between(_unit_rows(a), _unit_rows(b)))


def angle_between_deg(a: Quat, b: Quat) -> float:
    """The rotation angle from orientation a to orientation b, degrees, in [0, 180]
    (:func:`angles_between_deg` of one pair; ValueError for a quaternion that is not 4 finite,
    non-zero numbers)."""
    return float(angles_between_deg(unit_quaternion(a), unit_quaternion(b)))


def angular_velocity(q_from: np.ndarray, q_to: np.ndarray, dt_s: np.ndarray | float) -> np.ndarray:
    """World-frame angular velocity (..., 3), rad/s, that turns each ``q_from`` into ``q_to`` in
    ``dt_s`` seconds: the rotation vector of q_to ⊗ q_from⁻¹ (the short way round) over dt."""
    dt = np.asarray(dt_s, dtype=np.float64)
    return to_rotvec(multiply(q_to, conjugate(q_from))) / dt[..., None]


SLERP_MIN_ARC = 1e-6
"""Arcs (half rotation angles, rad) below this are slerped as if this long: there
sin(k h) / sin(h) is k to 1e-13, so one formula serves every pair, however close."""


def _slerp_rows(a: np.ndarray, b: np.ndarray, half: np.ndarray, inv_sin: np.ndarray, f: np.ndarray) -> np.ndarray:
    """a sin((1 - f) h) / sin h + b sin(f h) / sin h, rows (N, 4): the one slerp formula (b on
    a's hemisphere; h (N,) the arc between them, clamped to :data:`SLERP_MIN_ARC`; ``inv_sin``
    = 1 / sin h). ``f`` (N,) float64 is used as scratch space (overwritten)."""
    kb = np.sin(f * half)
    kb *= inv_sin
    f -= 1.0
    f *= -half
    ka = np.sin(f, out=f)                                           # sin((1 - f) h)
    ka *= inv_sin
    q = a * ka[:, None]
    q += b * kb[:, None]
    return q


def _arcs(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Arc (half the rotation angle, rad) between unit rows a and b on a's hemisphere, clamped
    to :data:`SLERP_MIN_ARC`."""
    half = 2.0 * np.arctan2(_norm(a - b), _norm(a + b))
    return np.maximum(half, SLERP_MIN_ARC)


def slerp_quaternions(qa: np.ndarray, qb: np.ndarray, t: np.ndarray | float) -> np.ndarray:
    """Slerp of unit quaternions qa → qb (x, y, z, w) at fractions t (0 gives qa), rows
    broadcast ((..., 4) with t (...), or one fraction): the short arc (qb is taken on qa's
    hemisphere); t may lie outside [0, 1] (the geodesic extended). Normalised to unit length.
    :func:`slerp` of two poses, the pose history's interpolation and the closed loop's
    per-line warp poses use it; :class:`OrientationTrack` is the same formula along a trace."""
    a = np.asarray(qa, dtype=np.float64)
    b = np.asarray(qb, dtype=np.float64)
    f = np.asarray(t, dtype=np.float64)
    shape = np.broadcast_shapes(a.shape[:-1], b.shape[:-1], f.shape)
    a = np.broadcast_to(a, shape + (4,)).reshape(-1, 4)
    b = align(np.broadcast_to(b, shape + (4,)).reshape(-1, 4), a)
    f = np.array(np.broadcast_to(f, shape).reshape(-1), dtype=np.float64)   # a copy: scratch space
    half = _arcs(a, b)
    q = _slerp_rows(a, b, half, 1.0 / np.sin(half), f)
    q /= _norm(q)[:, None]
    return q.reshape(shape + (4,))


class OrientationTrack:
    """A time-ordered sequence of orientations (N >= 2) and the slerp between its samples at any
    instant (held at the first and last sample outside it): :func:`slerp_quaternions`'s formula
    with each segment's arc prepared once, for many instants at a time (the closed loop's ground
    truth, the prediction error's truth). Results are unit length to about 1e-13 (not
    renormalised). ``t_ns``: int64 ns, increasing; ``q``: (N, 4) unit, x, y, z, w."""

    def __init__(self, t_ns: np.ndarray, q: np.ndarray) -> None:
        self.t_ns = np.ascontiguousarray(t_ns, dtype=np.int64)
        q = np.asarray(q, dtype=np.float64)
        if len(self.t_ns) < 2 or q.shape != (len(self.t_ns), 4):
            raise ValueError(f"a track needs N >= 2 times and (N, 4) orientations, got {self.t_ns.shape} and {q.shape}")
        if np.any(np.diff(self.t_ns) <= 0):
            raise ValueError("a track's times must increase")
        a, b = q[:-1], align(q[1:], q[:-1])
        self._half = _arcs(a, b)
        self._inv_sin = 1.0 / np.sin(self._half)
        self._ends = np.ascontiguousarray(np.concatenate([a, b], axis=1))     # (n - 1, 8): both ends, one gather
        self._inv_dt = 1.0 / np.diff(self.t_ns).astype(np.float64)

    def segment(self, t_ns: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(index i of the segment [t_i, t_i+1] holding each instant (N,), its fraction, clamped
        to [0, 1]) for instants ``t_ns`` (N,) int64 ns."""
        t = np.asarray(t_ns, dtype=np.int64)
        i = np.searchsorted(self.t_ns, t, side="right")
        i -= 1
        np.clip(i, 0, len(self.t_ns) - 2, out=i)
        f = (t - self.t_ns[i]) * self._inv_dt[i]
        np.clip(f, 0.0, 1.0, out=f)
        return i, f

    def at(self, t_ns: np.ndarray) -> np.ndarray:
        """Orientations (..., 4) at instants (...) int64 ns."""
        t = np.asarray(t_ns, dtype=np.int64)
        i, f = self.segment(t.reshape(-1))
        ends = self._ends[i]
        q = _slerp_rows(ends[:, :4], ends[:, 4:], self._half[i], self._inv_sin[i], f)
        return q.reshape(t.shape + (4,))


def slerp(a: Pose, b: Pose, t: float) -> Pose:
    """Interpolate a → b at fraction t (0 gives a): slerp of orientation on the short arc, lerp of position."""
    q = slerp_quaternions(np.asarray(a.orientation), np.asarray(b.orientation), t)
    p = (1 - t) * np.asarray(a.position) + t * np.asarray(b.position)
    return Pose(tuple(q), tuple(p))
