"""What a head tracker delivers: IMU samples and pose samples, one at a time or as traces.

Conventions (see DESIGN.md): OpenXR axes (+X right, +Y up, -Z forward, world up is +Y),
metres, quaternions scalar-last ``[x, y, z, w]``, time ``t_ns`` in integer nanoseconds on a
monotonic clock, being the instant the sensor *measured* (not when the host received it).

Single samples are small frozen dataclasses (API edges); traces are numpy structured arrays
with the dtypes below (one row a sample), which is what readers return and writers take.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["IMUSample", "PoseSample", "IMU_DTYPE", "POSE_DTYPE", "Vec3", "Quat"]

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]
"""A unit quaternion, scalar last: (x, y, z, w)."""


@dataclass(frozen=True, slots=True)
class IMUSample:
    """One inertial measurement.

    t_ns: when the sensor measured, ns. gyro: rad/s, body frame. accel: m/s², body frame,
    specific force (reads +9.81 along world up at rest). mag: microtesla, body frame, or None.
    temperature_c: degrees Celsius, or None. host_ns: when the host received it, ns, or None
    (host_ns - t_ns is the transport latency).
    """

    t_ns: int
    gyro: Vec3
    accel: Vec3
    mag: Vec3 | None = None
    temperature_c: float | None = None
    host_ns: int | None = None


@dataclass(frozen=True, slots=True)
class PoseSample:
    """One head pose, world from head.

    t_ns: the instant it describes, ns. orientation: unit quaternion (x, y, z, w).
    position: metres, or None for orientation-only trackers. angular_velocity: rad/s,
    world frame, or None.
    """

    t_ns: int
    orientation: Quat
    position: Vec3 | None = None
    angular_velocity: Vec3 | None = None


IMU_DTYPE = np.dtype(
    [("t_ns", "<i8"), ("gx", "<f8"), ("gy", "<f8"), ("gz", "<f8"),
     ("ax", "<f8"), ("ay", "<f8"), ("az", "<f8"),
     ("mx", "<f8"), ("my", "<f8"), ("mz", "<f8")]
)
"""IMU trace rows: gyro rad/s, accel m/s², mag µT (NaN where the trace has none)."""

POSE_DTYPE = np.dtype(
    [("t_ns", "<i8"), ("qx", "<f8"), ("qy", "<f8"), ("qz", "<f8"), ("qw", "<f8"),
     ("px", "<f8"), ("py", "<f8"), ("pz", "<f8")]
)
"""Pose trace rows: quaternion scalar last, position metres (NaN where the trace has none)."""
