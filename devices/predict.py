"""Head-orientation prediction: constant angular velocity (smoothed) and constant angular
acceleration, streaming and vectorised, and the prediction-error measurement behind
``vr-trace predict-error``.

Angular velocity and acceleration are world frame (rad/s, rad/s²). A prediction over a
horizon h applies the world rotation exp((ω + α lag) h + ½ α h²) to the current orientation:
:func:`predict_orientations`, the one "rotate on by a rate" of the project (the streaming
:class:`Predictor`, ``vr-trace predict-error``, the closed loop's predictors and the pose
history's extrapolation, which the compositor daemon reads, all call it). It extrapolates as
far as it is asked; where a bound applies, see :data:`MAX_EXTRAPOLATION_NS`.
Smoothing is an exponential moving average with time constant ``time_constant_s`` that takes
irregular sample spacing into account (weight 1 - exp(-dt / τ)).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
from devices.errors import DeviceError
from devices.fusion import FusionSettings, fuse_arrays
from devices.pose import (OrientationTrack, angles_between_deg, from_rotvec, multiply, rotate_vectors,
                          unit_quaternion)
from devices.pose import angular_velocity as _velocity_between
from devices.readers import hemisphere_align
from devices.samples import Quat, Vec3
from devices.trace_format import Trace

__all__ = ["Method", "Predictor", "PredictError", "ema", "angular_velocity_from_poses",
           "check_horizon_ms", "check_time_constant_s", "MAX_HORIZON_MS", "MAX_EXTRAPOLATION_NS",
           "predict_orientations", "trace_motion", "prediction_error", "angles_between_deg"]

Method = Literal["velocity", "acceleration"]


class PredictError(DeviceError):
    """A horizon or trace the prediction cannot work with."""


MAX_EXTRAPOLATION_NS = 50_000_000
"""How far past its newest sample a pose *lookup* extrapolates (ns; 50 ms), the one bound:
:class:`devices.history.PoseHistory` (and so the compositor daemon, which reads it) answers any
instant it is asked, also while a tracker stalls, so past this it answers for the bound itself
and says "clamped". A *prediction* to a horizon the caller chose (``vr-trace predict-error``, the
closed loop's ``--predict`` models, :class:`Predictor`) is not bounded: its horizon is the
pipeline's own, checked where a user gives it (:func:`check_horizon_ms`)."""

MAX_HORIZON_MS = 60_000.0
"""Longest prediction horizon, ms (a minute: far beyond any display pipeline)."""


def check_horizon_ms(horizon_ms: float, where: str = "horizon_ms") -> float:
    """horizon_ms if it is in (0, MAX_HORIZON_MS], else PredictError(where, ...)."""
    if not 0 < horizon_ms <= MAX_HORIZON_MS:  # False for nan too
        raise PredictError(where, f"must be > 0 and at most {MAX_HORIZON_MS:g} ms, got {horizon_ms:g}")
    return horizon_ms


def check_time_constant_s(time_constant_s: float, where: str = "time_constant_s") -> float:
    """time_constant_s if it is finite and >= 0 (0 = no smoothing), else PredictError."""
    if not (math.isfinite(time_constant_s) and time_constant_s >= 0):
        raise PredictError(where, f"must be >= 0 (0 = no smoothing), got {time_constant_s:g}")
    return time_constant_s


def ema(values: np.ndarray, t_ns: np.ndarray, time_constant_s: float) -> np.ndarray:
    """Exponential moving average along axis 0 with irregular spacing (τ in seconds; 0 = none)."""
    if time_constant_s <= 0 or len(values) == 0:
        return values.copy()
    dt = np.diff(t_ns, prepend=t_ns[0]) * 1e-9
    k = (1.0 - np.exp(-dt / time_constant_s)).tolist()
    v = values.tolist()
    out = np.empty_like(values)
    acc = v[0]
    for i, row in enumerate(v):
        ki = k[i]
        acc = [a + ki * (r - a) for a, r in zip(acc, row)]
        out[i] = acc
    return out


def angular_velocity_from_poses(t_ns: np.ndarray, q: np.ndarray) -> np.ndarray:
    """World-frame angular velocity (N, 3), rad/s, from successive orientations (backward
    differences; the first row copies the second)."""
    if len(q) < 2:
        return np.zeros((len(q), 3))
    dt = np.maximum(np.diff(t_ns) * 1e-9, 1e-9)
    w = _velocity_between(q[:-1], q[1:], dt)
    return np.vstack([w[:1], w])


def predict_orientations(q: np.ndarray, omega: np.ndarray, horizon_s: np.ndarray | float,
                         alpha: np.ndarray | None = None, lag_s: float = 0.0) -> np.ndarray:
    """Orientations (N, 4) rotated on, in the world frame, by exp((ω + α lag) h + ½ α h²):
    constant angular velocity ω (N, 3) rad/s over horizons h (N,) or one, s; with ``alpha``
    (N, 3) rad/s² constant acceleration too, which also undoes ``lag_s``, the lag of the
    velocity estimate (s). No bound on h: the caller's horizon is used as it is."""
    h = np.asarray(horizon_s, dtype=np.float64)
    h = h[..., None] if h.ndim else h
    if alpha is None:
        step = omega * h
    else:
        step = (omega + alpha * lag_s) * h + 0.5 * alpha * h * h
    return multiply(from_rotvec(step), q)


def trace_motion(trace: Trace, time_constant_s: float = 0.02,
                 fusion: FusionSettings | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(orientations (N, 4), smoothed world angular velocity (N, 3), world angular
    acceleration (N, 3), lag (N,) s) of any trace: IMU traces are fused and use their gyro,
    pose traces differentiate their orientations. lag: how far behind each sample the
    velocity estimate is (τ of the smoothing, plus half a sample for a backward difference)."""
    t = trace.t_ns
    dt = np.maximum(np.diff(t) * 1e-9, 1e-9)
    if trace.kind == "imu":
        q, w_body = fuse_arrays(trace, fusion)
        w = rotate_vectors(q, w_body)
        lag = np.full(len(t), max(time_constant_s, 0.0))
    else:
        q = hemisphere_align(trace.quaternions())
        w = angular_velocity_from_poses(t, q)
        lag = max(time_constant_s, 0.0) + 0.5 * np.concatenate([dt[:1], dt]) if len(t) > 1 else np.zeros(len(t))
    w_s = ema(w, t, time_constant_s)
    acc = np.diff(w_s, axis=0) / dt[:, None] if len(t) > 1 else np.zeros((0, 3))
    acc = np.vstack([np.zeros((1, 3)), acc])[: len(t)]
    return q, w_s, ema(acc, t, time_constant_s), lag


def prediction_error(trace: Trace, horizon_ms: float, method: Method = "velocity",
                     time_constant_s: float = 0.02, fusion: FusionSettings | None = None) -> dict:
    """Angular error (degrees) of holding the last pose and of predicting, H ms ahead,
    against the trace itself H ms later (slerp between its samples).

    Returns {"horizon_ms", "hold": {"p50", "p95", "p99"}, "predicted": {...}, "samples"}.
    """
    check_horizon_ms(horizon_ms)
    check_time_constant_s(time_constant_s)
    t = trace.t_ns
    h_ns = int(round(horizon_ms * 1e6))
    usable = np.flatnonzero(t + h_ns <= t[-1])
    if len(usable) == 0:
        raise PredictError(trace.path, f"trace ({trace.duration_s:.3f} s) is shorter than the horizon")
    q, w, a, lag = trace_motion(trace, time_constant_s, fusion)
    if method == "acceleration":
        w = w + a * lag[:, None]  # the constant-acceleration model also undoes the estimate's lag
    truth = OrientationTrack(t, q).at(t[usable] + h_ns)
    hold = angles_between_deg(q[usable], truth)
    pred = predict_orientations(q[usable], w[usable], h_ns * 1e-9,
                                a[usable] if method == "acceleration" else None)
    err = angles_between_deg(pred, truth)

    def pct(x: np.ndarray) -> dict:
        p = np.percentile(x, [50, 95, 99])
        return {"p50": round(float(p[0]), 4), "p95": round(float(p[1]), 4), "p99": round(float(p[2]), 4)}

    return {"horizon_ms": horizon_ms, "hold": pct(hold), "predicted": pct(err),
            "method": method, "samples": int(len(usable))}


@dataclass
class _State:
    t_ns: int
    q: np.ndarray
    omega: np.ndarray
    alpha: np.ndarray
    lag_s: float


class Predictor:
    """Streaming predictor: feed orientations (and optionally world angular velocity),
    ask for the orientation ``horizon_ns`` after the newest sample.

    method "velocity" holds the smoothed angular velocity; "acceleration" adds the smoothed
    angular acceleration (and uses it to undo the lag of the velocity estimate). Without a
    measured angular velocity it is differentiated from successive orientations.
    """

    def __init__(self, method: Method = "velocity", time_constant_s: float = 0.02) -> None:
        if method not in ("velocity", "acceleration"):
            raise PredictError(None, f"unknown prediction method {method!r}")
        self.method = method
        self.time_constant_s = time_constant_s
        self._s: _State | None = None

    def update(self, t_ns: int, orientation: Quat, angular_velocity: Vec3 | None = None) -> None:
        q = unit_quaternion(orientation)
        s = self._s
        if s is None:
            w = np.asarray(angular_velocity if angular_velocity is not None else (0.0, 0.0, 0.0), float)
            self._s = _State(int(t_ns), q, w, np.zeros(3), 0.0)
            return
        dt = (t_ns - s.t_ns) * 1e-9
        if dt <= 0:
            raise PredictError(None, f"time must increase ({t_ns} ns after {s.t_ns} ns)")
        w_raw = (np.asarray(angular_velocity, float) if angular_velocity is not None
                 else _velocity_between(s.q, q, dt))
        k = 1.0 - math.exp(-dt / self.time_constant_s) if self.time_constant_s > 0 else 1.0
        w = s.omega + k * (w_raw - s.omega)
        alpha = s.alpha + k * ((w - s.omega) / dt - s.alpha)
        lag = max(self.time_constant_s, 0.0) + (0.0 if angular_velocity is not None else 0.5 * dt)
        self._s = _State(int(t_ns), q, w, alpha, lag)

    def predict(self, horizon_ns: int) -> Quat:
        """Orientation (x, y, z, w) horizon_ns after the newest sample."""
        if self._s is None:
            raise PredictError(None, "no sample yet")
        s = self._s
        alpha = s.alpha if self.method == "acceleration" else None
        x, y, z, w = predict_orientations(s.q, s.omega, horizon_ns * 1e-9, alpha, s.lag_s).tolist()
        return (x, y, z, w)
