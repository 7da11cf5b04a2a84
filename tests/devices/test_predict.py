"""Prediction: exact on the motions each model assumes, streaming equals vectorised, and the
prediction-error measurement on IMU and pose traces."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from devices.predict import PredictError, Predictor, angles_between_deg, prediction_error, trace_motion
from devices.trace_format import Trace, empty_rows

MS = 1_000_000


def _pose_trace(angle_of_t, n: int = 400, hz: int = 200, axis=(0.3, 1.0, -0.2)) -> Trace:
    t = np.arange(n) * (1_000_000_000 // hz)
    ax = np.asarray(axis) / np.linalg.norm(axis)
    q = Rotation.from_rotvec(np.outer(angle_of_t(t * 1e-9), ax)).as_quat()
    rows = empty_rows("pose", n)
    rows["t_ns"] = t
    for j, c in enumerate(("qx", "qy", "qz", "qw")):
        rows[c] = q[:, j]
    return Trace("pose", rows, {}, "synthetic")


def test_constant_velocity_is_exact_on_constant_rotation() -> None:
    rate = 2.0  # rad/s
    res = prediction_error(_pose_trace(lambda t: rate * t), horizon_ms=50, time_constant_s=0.0)
    hold = np.degrees(rate * 0.05)
    for p in ("p50", "p95", "p99"):
        assert res["hold"][p] == pytest.approx(hold, abs=1e-3)
        assert res["predicted"][p] < 1e-6


def test_constant_acceleration_beats_velocity_when_accelerating() -> None:
    trace = _pose_trace(lambda t: 3.0 * t * t)  # α = 6 rad/s²
    vel = prediction_error(trace, 30, "velocity", time_constant_s=0.0)
    acc = prediction_error(trace, 30, "acceleration", time_constant_s=0.0)
    # the missed ½αh², plus the half-sample lag of a backward difference (α · dt/2 · h)
    expected = 6.0 * (0.5 * 0.03 ** 2 + 0.0025 * 0.03)
    assert vel["predicted"]["p50"] == pytest.approx(np.degrees(expected), rel=0.02)
    assert acc["predicted"]["p99"] < vel["predicted"]["p50"] / 10


def test_streaming_predictor_matches_vectorised_model() -> None:
    trace = _pose_trace(lambda t: 1.5 * t + 0.5 * np.sin(3 * t), n=200)
    q, w, _, _ = trace_motion(trace, time_constant_s=0.02)
    p = Predictor("velocity", time_constant_s=0.02)
    for i in range(len(trace)):
        p.update(int(trace.t_ns[i]), tuple(trace.quaternions()[i]))
    pred = Rotation.from_rotvec(w[-1] * 0.02) * Rotation.from_quat(q[-1])
    assert angles_between_deg(np.array([p.predict(20 * MS)]), pred.as_quat()[None])[0] < 1e-6


def test_imu_trace_prediction_beats_holding(data_dir) -> None:
    from devices.readers import load_trace

    res = prediction_error(load_trace(data_dir / "euroc-imu-synthetic.csv"), 20)
    assert res["hold"]["p50"] == pytest.approx(np.degrees(0.5 * 0.02), rel=0.05)
    assert res["predicted"]["p95"] < res["hold"]["p50"] / 5
    assert set(res) >= {"horizon_ms", "hold", "predicted"}


@pytest.mark.parametrize("h, tau", [(0.0, 0.02), (-5.0, 0.02), (float("nan"), 0.02), (float("inf"), 0.02),
                                    (1e300, 0.02), (20.0, float("nan")), (20.0, -0.001), (20.0, float("inf"))])
def test_bad_horizon_or_smoothing(h: float, tau: float) -> None:
    with pytest.raises(PredictError) as exc:
        prediction_error(_pose_trace(lambda t: t), h, time_constant_s=tau)
    assert exc.value.where == ("horizon_ms" if tau == 0.02 else "time_constant_s")


def test_horizon_longer_than_trace() -> None:
    with pytest.raises(PredictError) as exc:
        prediction_error(_pose_trace(lambda t: t, n=10), 500)
    assert "shorter than the horizon" in exc.value.what


@pytest.mark.parametrize("method", ["velocity", "acceleration"])
def test_predictor_rejects_time_going_backwards(method: str) -> None:
    p = Predictor(method)
    p.update(10, (0.0, 0.0, 0.0, 1.0))
    with pytest.raises(PredictError):
        p.update(10, (0.0, 0.0, 0.0, 1.0))
