"""The closed loop's input: a head trace as ground truth, and the simulated sensor's view of it.

Ground truth is the trace's head orientation, slerped between its samples at any instant
(before the first sample: the first sample, held). A pose trace (m2p CSV, .npz, Corbillon)
gives orientations directly; an IMU trace (x-io, EuRoC, m2p IMU) is turned into orientations by
the project's own fusion (:func:`devices.fusion.fuse_arrays`), whose bias-corrected gyro is the
sensor's angular velocity.

The simulated sensor samples that truth at the pipeline's own rate: the model's
:class:`latency.sensor.Sensor` says when the sample a read gets was measured (rate, phase,
jitter, filter, HID polling and OS delay), and :meth:`TraceInput.sensed` says what that sample
held: the orientation at that instant, with optional white noise (``sensor.noise_deg`` of the
config, standard deviation per axis, drawn once per sample), and the velocity and acceleration a
streaming predictor knows then. For a pose trace these are backward differences over the
sensor's sample period (an ``ideal`` sensor is differentiated over :data:`IDEAL_DIFF_NS`), the
unsmoothed case of :class:`devices.predict.Predictor`; for an IMU trace the velocity is the
fused gyro in the world frame at the sample, as :func:`devices.predict.trace_motion` uses it.

:func:`predict` rotates a sensed orientation on to a photon time with the models of
:mod:`devices.predict` (constant velocity, or constant acceleration that also undoes the
differencing lag), with :func:`devices.predict.predict_orientations` (the orientation maths is
:mod:`devices.pose`'s, vectorised).

Times are int ns on the trace's clock; angular velocity rad/s and acceleration rad/s², world
frame.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from devices.fusion import FusionSettings, fuse_arrays
from devices.pose import OrientationTrack, angles_between, angular_velocity, from_rotvec, multiply, rotate_vectors
from devices.history import extrapolate_orientations
from devices.predict import predict_orientations
from devices.readers import hemisphere_align, load_trace
from devices.trace_format import Trace
from latency.errors import LatencyError

__all__ = ["TraceInput", "Sensed", "predict", "PREDICTORS", "IDEAL_DIFF_NS", "load_input"]

IDEAL_DIFF_NS = 1_000_000
"""Differencing interval (ns) of an ``ideal`` sensor, which is read at any instant: 1 ms."""

PREDICTORS = {"none": None, "constant-velocity": "velocity", "constant-acceleration": "acceleration",
              "pose-history": "history"}
"""``--predict`` modes → :data:`devices.predict.Method` (None: the sensed pose as it is;
"history": the compositor daemon's own predictor, ``warpd serve --predict velocity``: the pose
history's extrapolation, constant velocity bounded at 50 ms past the sample, see
:func:`devices.history.extrapolate_orientations`)."""


@dataclass(frozen=True)
class Sensed:
    """What reads got, one row per read: orientation (N, 4) x,y,z,w at the sample's instant
    ``t_ns`` (N,), world angular velocity (N, 3) rad/s and acceleration (N, 3) rad/s², and
    ``lag_s``: how far behind the sample the velocity estimate is (s)."""

    t_ns: np.ndarray
    q: np.ndarray
    omega: np.ndarray
    alpha: np.ndarray
    lag_s: float


def _splitmix64(x: np.ndarray) -> np.ndarray:
    """The splitmix64 finaliser on uint64 arrays (wrapping arithmetic): a counter-based hash, so
    the noise of sample k is the same whichever chunk or read asks for it."""
    with np.errstate(over="ignore"):
        z = x + np.uint64(0x9E3779B97F4A7C15)
        z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
        z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
        return z ^ (z >> np.uint64(31))


def _normals(keys: np.ndarray, seed: int) -> np.ndarray:
    """(N, 3) standard normals, a fixed function of (seed, key) (Box–Muller on hashed uniforms)."""
    k = keys.astype(np.int64).view(np.uint64)[:, None] * np.uint64(4) + np.arange(4, dtype=np.uint64)[None, :]
    with np.errstate(over="ignore"):
        h = _splitmix64(k ^ _splitmix64(np.full(1, seed, dtype=np.uint64)))
    u = ((h >> np.uint64(11)).astype(np.float64) + 0.5) / float(1 << 53)
    r1, r2 = np.sqrt(-2.0 * np.log(u[:, 0])), np.sqrt(-2.0 * np.log(u[:, 2]))
    return np.stack([r1 * np.cos(2 * np.pi * u[:, 1]), r1 * np.sin(2 * np.pi * u[:, 1]), r2 * np.cos(2 * np.pi * u[:, 3])], axis=1)


class TraceInput:
    """Ground truth and simulated sensor for one trace.

    ``noise_deg``: orientation noise of each sensor sample (standard deviation per axis,
    degrees; 0 = none); ``seed`` seeds it. ``fusion``: settings for an IMU trace's fusion.
    Raises LatencyError for a trace the closed loop cannot use (fewer than two samples, no
    orientation).
    """

    def __init__(self, trace: Trace, *, noise_deg: float = 0.0, seed: int = 0, fusion: FusionSettings | None = None) -> None:
        where = trace.path
        if len(trace) < 2:
            raise LatencyError(where, f"a trace needs at least two samples to interpolate, got {len(trace)}")
        if not (np.isfinite(noise_deg) and noise_deg >= 0):
            raise LatencyError("sensor.noise_deg", f"must be >= 0 degrees, got {noise_deg!r}")
        self.path, self.kind, self.meta = where, trace.kind, dict(trace.meta)
        self.t_ns = np.ascontiguousarray(trace.t_ns, dtype=np.int64)
        if np.any(np.diff(self.t_ns) <= 0):
            i = int(np.argmax(np.diff(self.t_ns) <= 0)) + 1
            raise LatencyError(trace.where(i), "time does not increase (the closed loop needs a time-ordered trace)")
        if trace.kind == "imu":
            q, w_body = fuse_arrays(trace, fusion)
            self.q = hemisphere_align(q)
            self.omega: np.ndarray | None = rotate_vectors(self.q, w_body)
        else:
            q = trace.quaternions()
            bad = ~np.isfinite(q).all(axis=1)
            if bad.any():
                raise LatencyError(trace.where(int(np.argmax(bad))), "the trace has no orientation there (the closed loop needs one per sample)")
            self.q = hemisphere_align(q / np.linalg.norm(q, axis=1, keepdims=True))
            self.omega = None
        self.track = OrientationTrack(self.t_ns, self.q)   # each segment's slerp, prepared once
        self.noise_rad = float(np.radians(noise_deg))
        self.seed = int(seed)

    @property
    def first_ns(self) -> int:
        return int(self.t_ns[0])

    @property
    def last_ns(self) -> int:
        return int(self.t_ns[-1])

    @property
    def duration_s(self) -> float:
        return (self.last_ns - self.first_ns) / 1e9

    def truth(self, t_ns: np.ndarray) -> np.ndarray:
        """True head orientation (…, 4) at instants (…) ns: slerp between the samples around each
        (held at the first and last sample outside the trace)."""
        return self.track.at(t_ns)

    def angular_speed_deg_s(self, t_ns: np.ndarray) -> np.ndarray:
        """The true head's angular speed (deg/s) at instants ns: that of the segment holding each."""
        i, _ = self.track.segment(np.asarray(t_ns, dtype=np.int64).reshape(-1))
        dt = (self.t_ns[i + 1] - self.t_ns[i]) * 1e-9
        return np.degrees(angles_between(self.q[i], self.q[i + 1]) / dt)

    def _sample(self, t: np.ndarray, period_ns: int | None) -> np.ndarray:
        q = self.truth(t)
        if self.noise_rad == 0.0:
            return q
        keys = t if period_ns is None else np.rint(t / period_ns).astype(np.int64)
        return multiply(from_rotvec(self.noise_rad * _normals(keys, self.seed)), q)

    def _gyro(self, t: np.ndarray) -> np.ndarray:
        assert self.omega is not None
        i, f = self.track.segment(t)
        return self.omega[i] * (1.0 - f)[:, None] + self.omega[i + 1] * f[:, None]

    def sensed(self, measured_ns: np.ndarray, period_ns: int | None) -> Sensed:
        """What the sensor's samples measured at ``measured_ns`` (N,) held: see the module
        docstring. ``period_ns``: the sensor's sample period (None: an ideal sensor)."""
        m = np.asarray(measured_ns, dtype=np.int64).reshape(-1)
        p = IDEAL_DIFF_NS if period_ns is None else int(period_ns)
        q0 = self._sample(m, period_ns)
        if self.omega is not None:
            w0 = self._gyro(m)
            return Sensed(m, q0, w0, (w0 - self._gyro(m - p)) / (p * 1e-9), 0.0)
        q1, q2 = self._sample(m - p, period_ns), self._sample(m - 2 * p, period_ns)
        dt = p * 1e-9
        w0 = angular_velocity(q1, q0, dt)
        w1 = angular_velocity(q2, q1, dt)
        return Sensed(m, q0, w0, (w0 - w1) / dt, 0.5 * dt)


def predict(s: Sensed, target_ns: np.ndarray, method: str | None) -> np.ndarray:
    """Orientations (N, 4) predicted from each sensed sample to ``target_ns`` (N,): None holds
    the sample; "velocity" rotates on by ω h; "acceleration" by (ω + α lag) h + ½ α h²
    (devices.predict's models; h = target − sample time, s); "history" as the daemon does, by
    ω h with h at most 50 ms (the pose history's bound)."""
    if method is None:
        return s.q
    h = (np.asarray(target_ns, dtype=np.int64) - s.t_ns) * 1e-9
    if method == "velocity":
        return predict_orientations(s.q, s.omega, h)
    if method == "acceleration":
        return predict_orientations(s.q, s.omega, h, s.alpha, s.lag_s)
    if method == "history":
        return extrapolate_orientations(s.q, s.omega, np.asarray(target_ns, dtype=np.int64) - s.t_ns)[0]
    raise LatencyError("--predict", f"unknown predictor {method!r}")


def load_input(trace: str | Path | Trace, *, noise_deg: float = 0.0, seed: int = 0) -> TraceInput:
    """A :class:`TraceInput` from a trace file (any format ``vr-trace`` reads) or a Trace."""
    t = trace if isinstance(trace, Trace) else load_trace(trace)
    return TraceInput(t, noise_deg=noise_deg, seed=seed)
