"""IMU samples into head orientation: a complementary filter in the Mahony style.

Per sample: gyro integration (body-frame rad/s, exact axis-angle step), gravity tilt
correction towards the measured accelerometer (only while |a| is within a tolerance of g
and the rotation rate is small, so linear acceleration and fast turns do not pull the
horizon), gyro bias estimation while the head is at rest, and an optional magnetometer yaw
correction (magnetic north is pulled towards -Z, forward).

World frame: OpenXR, +Y up. Orientation: world-from-body quaternion (x, y, z, w).
The per-sample step is hand-written float arithmetic: bench/devices_fusion.py measures it
against the same step written with scipy Rotation (about 20x slower per sample).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from devices.errors import DeviceError
from devices.samples import IMUSample, Quat, Vec3
from devices.trace_format import Trace, empty_rows

__all__ = ["FusionSettings", "Fusion", "FusionError", "fuse_trace", "fuse_arrays", "GRAVITY"]

GRAVITY = 9.80665  # m/s²


class FusionError(DeviceError):
    """Bad fusion input (a pose trace where IMU samples are needed, non-finite values)."""


@dataclass(frozen=True)
class FusionSettings:
    """Gains and thresholds. Rates in rad/s, times in seconds, accel tolerance as a fraction of g.

    tilt_gain: proportional gain of the gravity correction (rad/s per unit of direction error).
    startup_gain / startup_s: a stronger gain for the first seconds, so the filter converges fast.
    accel_tolerance: correct tilt only while | |a| - g | < accel_tolerance * g.
    rate_limit: correct tilt only while the bias-corrected rotation rate is below this.
    rest_rate / rest_accel_tolerance / rest_s: at rest when |gyro - bias| < rest_rate and
    | |a| - g | < rest_accel_tolerance * g for rest_s seconds in a row.
    bias_time_constant_s: how fast the bias estimate follows the gyro at rest.
    mag_gain: yaw correction gain (rad/s per rad of heading error), used when use_mag.
    mag_field_tolerance / mag_dip_tolerance: ignore the magnetometer while its field strength
    differs from the first sample's by more than this fraction, or its dip angle (to gravity)
    by more than this many radians: the field is disturbed (a steel desk, a speaker).
    mag_rejection / mag_rejection_timeout_s: ignore a heading error above mag_rejection rad,
    but accept it after mag_rejection_timeout_s of continuous rejection (real drift).
    max_dt_s: longest step integrated in one go (a gap in a trace is not a huge jump).
    """

    tilt_gain: float = 0.5
    startup_gain: float = 10.0
    startup_s: float = 2.0
    accel_tolerance: float = 0.15
    rate_limit: float = 1.0
    rest_rate: float = math.radians(3.0)
    rest_accel_tolerance: float = 0.05
    rest_s: float = 0.5
    bias_time_constant_s: float = 1.0
    use_mag: bool = False
    mag_gain: float = 0.5
    mag_field_tolerance: float = 0.1
    mag_dip_tolerance: float = math.radians(10.0)
    mag_rejection: float = math.radians(10.0)
    mag_rejection_timeout_s: float = 10.0
    max_dt_s: float = 0.05


class Fusion:
    """Streaming orientation filter; feed samples in time order with :meth:`update`."""

    def __init__(self, settings: FusionSettings | None = None) -> None:
        self.settings = settings or FusionSettings()
        self._q = [0.0, 0.0, 0.0, 1.0]
        self._bias = [0.0, 0.0, 0.0]
        self._omega = (0.0, 0.0, 0.0)
        self._t_ns: int | None = None
        self._t0_ns = 0
        self._rest_since_ns: int | None = None
        self._mag_ref: tuple[float, float] | None = None  # (field strength µT, dip rad)
        self._mag_rejected_since_ns: int | None = None
        self.mag_rejected = 0
        """Samples whose magnetometer reading was ignored as disturbed."""

    @property
    def orientation(self) -> Quat:
        """World-from-body quaternion (x, y, z, w)."""
        x, y, z, w = self._q
        return (x, y, z, w)

    @property
    def bias(self) -> Vec3:
        """Current gyro bias estimate, rad/s, body frame."""
        return (self._bias[0], self._bias[1], self._bias[2])

    @property
    def angular_velocity(self) -> Vec3:
        """Bias-corrected angular velocity of the last sample, rad/s, body frame."""
        return self._omega

    @property
    def at_rest(self) -> bool:
        s = self.settings
        return (self._rest_since_ns is not None and self._t_ns is not None
                and self._t_ns - self._rest_since_ns >= s.rest_s * 1e9)

    @property
    def t_ns(self) -> int | None:
        return self._t_ns

    def update(self, sample: IMUSample) -> Quat:
        """Consume one sample; returns the new orientation."""
        return self.step(sample.t_ns, sample.gyro, sample.accel, sample.mag)

    def step(self, t_ns: int, gyro: Vec3, accel: Vec3, mag: Vec3 | None = None) -> Quat:
        """Consume one measurement (t_ns ns, gyro rad/s, accel m/s², mag µT or None)."""
        s = self.settings
        gx, gy, gz = gyro
        ax, ay, az = accel
        anorm = math.sqrt(ax * ax + ay * ay + az * az)
        if self._t_ns is None:
            self._initialise(t_ns, accel, anorm, mag)
            return self.orientation
        dt = (t_ns - self._t_ns) * 1e-9
        if dt < 0:
            raise FusionError(None, f"sample time went backwards ({t_ns} ns after {self._t_ns} ns)")
        dt = min(dt, s.max_dt_s)
        self._t_ns = t_ns

        b = self._bias
        wx, wy, wz = gx - b[0], gy - b[1], gz - b[2]
        rate = math.sqrt(wx * wx + wy * wy + wz * wz)
        accel_err = abs(anorm - GRAVITY)
        # Rest detection and bias estimation.
        if rate < s.rest_rate and accel_err < s.rest_accel_tolerance * GRAVITY:
            if self._rest_since_ns is None:
                self._rest_since_ns = t_ns
            elif t_ns - self._rest_since_ns >= s.rest_s * 1e9:
                k = min(1.0, dt / s.bias_time_constant_s)
                b[0] += k * (gx - b[0])
                b[1] += k * (gy - b[1])
                b[2] += k * (gz - b[2])
                wx, wy, wz = gx - b[0], gy - b[1], gz - b[2]
        else:
            self._rest_since_ns = None
        self._omega = (wx, wy, wz)

        qx, qy, qz, qw = self._q
        # Estimated world up (+Y) in the body frame: second row of R(q).
        vx = 2.0 * (qx * qy + qw * qz)
        vy = 1.0 - 2.0 * (qx * qx + qz * qz)
        vz = 2.0 * (qy * qz - qw * qx)
        cx = cy = cz = 0.0
        gain = s.startup_gain if (t_ns - self._t0_ns) < s.startup_s * 1e9 else s.tilt_gain
        if anorm > 0.0 and accel_err < s.accel_tolerance * GRAVITY and rate < s.rate_limit:
            inv = 1.0 / anorm
            ux, uy, uz = ax * inv, ay * inv, az * inv
            # measured × estimated: the body rate that turns the estimate towards the measurement
            cx = gain * (uy * vz - uz * vy)
            cy = gain * (uz * vx - ux * vz)
            cz = gain * (ux * vy - uy * vx)
        if s.use_mag and mag is not None:
            yaw_err = self._heading(mag) if self._mag_ok(mag, ax, ay, az, anorm) else None
            if yaw_err is not None and abs(yaw_err) > s.mag_rejection:
                if self._mag_rejected_since_ns is None:
                    self._mag_rejected_since_ns = t_ns
                if t_ns - self._mag_rejected_since_ns < s.mag_rejection_timeout_s * 1e9:
                    yaw_err = None
            elif yaw_err is not None:
                self._mag_rejected_since_ns = None
            if yaw_err is None:
                self.mag_rejected += 1
            else:
                k = -s.mag_gain * yaw_err * (s.startup_gain / s.tilt_gain if gain == s.startup_gain else 1.0)
                cx += k * vx
                cy += k * vy
                cz += k * vz
        self._integrate(wx + cx, wy + cy, wz + cz, dt)
        return self.orientation

    def _integrate(self, wx: float, wy: float, wz: float, dt: float) -> None:
        """q <- q ⊗ exp(ω dt / 2), body-frame ω."""
        norm = math.sqrt(wx * wx + wy * wy + wz * wz)
        half = 0.5 * norm * dt
        if norm < 1e-12:
            return
        sh = math.sin(half) / norm
        dx, dy, dz, dw = wx * sh, wy * sh, wz * sh, math.cos(half)
        qx, qy, qz, qw = self._q
        nx = qw * dx + qx * dw + qy * dz - qz * dy
        ny = qw * dy - qx * dz + qy * dw + qz * dx
        nz = qw * dz + qx * dy - qy * dx + qz * dw
        nw = qw * dw - qx * dx - qy * dy - qz * dz
        n = 1.0 / math.sqrt(nx * nx + ny * ny + nz * nz + nw * nw)
        self._q = [nx * n, ny * n, nz * n, nw * n]

    def _mag_ok(self, mag: Vec3, ax: float, ay: float, az: float, anorm: float) -> bool:
        """Whether the field looks like the undisturbed one (strength and dip vs the first)."""
        mx, my, mz = mag
        m = math.sqrt(mx * mx + my * my + mz * mz)
        if m <= 0.0 or anorm <= 0.0 or not math.isfinite(m):
            return False
        dip = math.acos(max(-1.0, min(1.0, (mx * ax + my * ay + mz * az) / (m * anorm))))
        if self._mag_ref is None:
            self._mag_ref = (m, dip)
            return True
        m0, dip0 = self._mag_ref
        s = self.settings
        return abs(m - m0) <= s.mag_field_tolerance * m0 and abs(dip - dip0) <= s.mag_dip_tolerance

    def _heading(self, mag: Vec3) -> float | None:
        """Heading of magnetic north in the world's horizontal plane, radians (0 = -Z)."""
        qx, qy, qz, qw = self._q
        mx, my, mz = mag
        # world x and z components of R(q) m (first and third rows of R)
        wxv = (1 - 2 * (qy * qy + qz * qz)) * mx + 2 * (qx * qy - qw * qz) * my + 2 * (qx * qz + qw * qy) * mz
        wzv = 2 * (qx * qz - qw * qy) * mx + 2 * (qy * qz + qw * qx) * my + (1 - 2 * (qx * qx + qy * qy)) * mz
        if wxv * wxv + wzv * wzv < 1e-6:
            return None
        return math.atan2(-wxv, -wzv)

    def _initialise(self, t_ns: int, accel: Vec3, anorm: float, mag: Vec3 | None) -> None:
        """Tilt from the first accelerometer reading (and heading from the magnetometer)."""
        self._t_ns = self._t0_ns = t_ns
        if not math.isfinite(anorm):
            raise FusionError(None, "non-finite accelerometer reading")
        if anorm > 0.5 * GRAVITY:
            ux, uy, uz = (c / anorm for c in accel)
            # rotation taking the body's measured up u onto world +Y: axis u × ŷ, via the half-way vector
            d = uy  # u · ŷ
            if d < -0.999999:
                self._q = [1.0, 0.0, 0.0, 0.0]  # upside down: 180° about x
            else:
                qx, qy, qz, qw = -uz, 0.0, ux, 1.0 + d  # (u × ŷ, 1 + u·ŷ)
                n = math.sqrt(qx * qx + qz * qz + qw * qw)
                self._q = [qx / n, qy, qz / n, qw / n]
        if self.settings.use_mag and mag is not None:
            self._mag_ok(mag, *accel, anorm)  # the first reading is the reference field
            h = self._heading(mag)
            if h is not None:
                # pre-multiply by a world rotation of -h about +Y
                c, s_ = math.cos(-h / 2), math.sin(-h / 2)
                qx, qy, qz, qw = self._q
                self._q = [c * qx + s_ * qz, c * qy + s_ * qw, c * qz - s_ * qx, c * qw - s_ * qy]


def fuse_arrays(trace: Trace, settings: FusionSettings | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Run the filter over an IMU trace: (N, 4) world-from-body quaternions and (N, 3)
    bias-corrected body angular velocity, rad/s."""
    if trace.kind != "imu":
        raise FusionError(trace.path, "fusion needs an IMU trace, this is a pose trace")
    f = Fusion(settings)
    d = trace.data
    g = np.stack([d["gx"], d["gy"], d["gz"]], axis=1).tolist()
    a = np.stack([d["ax"], d["ay"], d["az"]], axis=1).tolist()
    has_mag = f.settings.use_mag and trace.has_mag
    m = np.stack([d["mx"], d["my"], d["mz"]], axis=1).tolist() if has_mag else None
    t = d["t_ns"].tolist()
    q = np.empty((len(t), 4))
    w = np.empty((len(t), 3))
    for i in range(len(t)):
        q[i] = f.step(t[i], g[i], a[i], m[i] if m is not None else None)
        w[i] = f.angular_velocity
    return q, w


def fuse_trace(trace: Trace, settings: FusionSettings | None = None) -> Trace:
    """Run the filter over an IMU trace; returns a pose trace (same timestamps, no position)."""
    q, _ = fuse_arrays(trace, settings)
    out = empty_rows("pose", len(q))
    out["t_ns"] = trace.data["t_ns"]
    out["qx"], out["qy"], out["qz"], out["qw"] = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    with_mag = (settings or FusionSettings()).use_mag and trace.has_mag
    meta = {"source": f"fused from {trace.path}",
            "fusion": "m2p complementary filter" + (" with magnetometer" if with_mag else "")}
    return Trace("pose", out, meta, trace.path, trace.lines)
