"""latency.measure_model: what a measurement from outside would read, against closed forms and a
brute-force Monte Carlo of onsets and camera frames (an independent representation)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from latency.config import load_pipeline
from latency.errors import LatencyError
from latency.measure_model import LINES, distribution, line_arrays, measured_latency
from latency.metrics import run_budget
from latency.report import scan_order

MS = 1_000_000


def _brute(m: np.ndarray, p: np.ndarray, fps: float | None, n: int = 400_000, seed: int = 1) -> np.ndarray:
    """Motions at random instants over the run, each found in the arrays one by one (the first
    refresh whose sample is at or after the onset), read through a camera grid of random phase."""
    rng = np.random.default_rng(seed)
    r = np.maximum.accumulate(m)
    t0 = rng.uniform(r[0], r[-1], n)
    i = np.searchsorted(r, t0, side="left")
    shown = p[i].astype(np.float64)
    if fps is None:
        return shown - t0
    t = 1e9 / fps
    phase = rng.uniform(0, t, n)
    return (np.ceil((shown - phase) / t) - np.ceil((t0 - phase) / t)) * t


def _once_a_frame(frames: int = 500, period: int = 16 * MS, view: int = 24 * MS) -> tuple[np.ndarray, np.ndarray]:
    m = np.arange(frames, dtype=np.int64) * period
    return m, m + view


def test_once_a_frame_is_the_view_latency_plus_half_a_frame_spread_uniformly():
    m, p = _once_a_frame()
    d = distribution(m, p)
    assert d["mean"] == pytest.approx(24 + 8, abs=1e-4)
    assert d["p50"] == pytest.approx(32, abs=1e-4)
    assert d["std"] == pytest.approx(16 / math.sqrt(12), abs=1e-4)
    assert (d["min"], d["max"]) == (24.0, 40.0)


def test_a_camera_keeps_the_mean_and_adds_its_frames_spread():
    m, p = _once_a_frame()
    fps = 250.0                                   # 4 ms frames: the 16 ms refresh is 4 of them
    d = distribution(m, p, fps)
    t = 4.0
    assert d["mean"] == pytest.approx(32, abs=1e-4)
    # L uniform over whole camera frames: frac(L / T) uniform, E[T^2 f (1 - f)] = T^2 / 6
    assert d["std"] == pytest.approx(math.sqrt(16**2 / 12 + t**2 / 6), abs=1e-4)
    assert d["min"] == 24.0 and d["max"] == 40.0 and d["p50"] % t == pytest.approx(0, abs=1e-4)


@pytest.mark.parametrize("fps", [None, 120.0, 240.0, 1000.0])
def test_exact_figures_match_a_brute_force_monte_carlo(fps):
    cfg = load_pipeline("timewarp", headset="cv1", frames=300, seed=3)     # jittered 1 kHz sensor
    m, p, _pos = line_arrays(cfg, "middle")
    d = distribution(m, p, fps)
    x = _brute(m, p, fps) / 1e6
    assert d["mean"] == pytest.approx(x.mean(), abs=0.03)
    assert d["std"] == pytest.approx(x.std(), abs=0.03)
    assert d["p50"] == pytest.approx(np.median(x), abs=0.05 if fps is None else 1e-3)
    if fps is not None:
        assert d["min"] == pytest.approx(x.min(), abs=1e-3) and d["max"] == pytest.approx(x.max(), abs=1e-3)


def test_negative_control_a_frame_shown_twice_spreads_over_two_frames():
    """Each frame shown on two refreshes (the sample read every other refresh): the mean is
    still the mean view latency plus half a refresh (it is for any regular refresh, see
    docs/measure.md), but the spread is two refreshes wide, not one: the once-a-frame spread
    above is a property of that pipeline, and the check tells the two apart."""
    period, view = 16 * MS, 24 * MS
    m = np.repeat(np.arange(300, dtype=np.int64) * 2 * period, 2)
    p = m + view + np.tile([0, period], 300)
    d = distribution(m, p)
    view_mean = (p - m).mean() / 1e6
    assert d["mean"] == pytest.approx(view_mean + 8, abs=1e-4)
    assert d["std"] == pytest.approx(32 / math.sqrt(12), abs=1e-4)
    assert abs(d["std"] - 16 / math.sqrt(12)) > 4
    x = _brute(m, p, None) / 1e6
    assert d["mean"] == pytest.approx(x.mean(), abs=0.05) and d["std"] == pytest.approx(x.std(), abs=0.05)


def test_negative_control_the_wait_is_the_pipelines_sampling_not_the_sensors():
    """CV1's sensor samples at 1 kHz, but the pipeline reads it once a refresh: the wait is half
    a refresh (5.56 ms at 90 Hz), not half a sensor period (0.5 ms), nor nothing."""
    r = measured_latency("timewarp", "middle", headset="cv1", frames=240)
    assert r.wait_ms == pytest.approx(1000 / 90 / 2, abs=0.02)
    assert abs(r.wait_ms - 0.5) > 4 and abs(r.measured_latency_ms["mean"] - r.view_latency_ms) > 4


def test_negative_control_brute_force_that_takes_the_sample_before_the_onset_disagrees():
    """The brute force, off by one refresh (the newest sample before the onset, which cannot
    have seen it), misses the exact mean by a frame: the comparison above can fail."""
    m, p = _once_a_frame()
    rng = np.random.default_rng(0)
    t0 = rng.uniform(m[1], m[-1], 100_000)
    i = np.searchsorted(m, t0, side="right") - 1
    wrong = (p[i] - t0) / 1e6
    assert abs(wrong.mean() - distribution(m, p)["mean"]) > 15


@pytest.mark.parametrize("name", ["vsync", "timewarp", "continuous-warp"])
def test_pipelines_reading_once_a_frame_measure_view_plus_half_a_frame(name):
    """Independent truth: the budget's own mean view latency at the line (latency.metrics), plus
    half a refresh; camera at 4 frames a refresh: the camera's spread added, the mean kept."""
    cfg = load_pipeline(name, frames=240)
    fig = run_budget(cfg)
    keys, _labels = scan_order(cfg)
    frame_ms = cfg.display.period_ns / 1e6
    for line, key in zip(LINES, keys):
        r = measured_latency(name, line, frames=240)
        assert r.view_latency_ms == pytest.approx(fig.view[key]["mean"], abs=2e-4)
        assert r.measured_latency_ms["mean"] == pytest.approx(fig.view[key]["mean"] + frame_ms / 2, abs=0.02)
        assert r.wait_ms == pytest.approx(frame_ms / 2, abs=0.02)
    fps = 4 * float(cfg.display.refresh_hz)
    cam = measured_latency(name, "middle", fps, frames=240)
    t = 1e3 / fps
    assert cam.measured_latency_ms["mean"] == pytest.approx(fig.view["middle"]["mean"] + frame_ms / 2, abs=0.02)
    assert cam.measured_latency_ms["std"] == pytest.approx(math.sqrt(frame_ms**2 / 12 + t**2 / 6), abs=0.05)
    assert cam.camera_frame_ms == pytest.approx(t, abs=1e-4)


def test_same_arguments_same_figures_and_json_keys():
    a = measured_latency("timewarp", "last", 240, headset="dk2", sets=["gpu.draw_ms=3"], seed=5, frames=120)
    b = measured_latency("timewarp", "last", 240, headset="dk2", sets=["gpu.draw_ms=3"], seed=5, frames=120)
    assert a == b and a.refreshes == 120 and a.line == "last"
    assert set(a.camera_json()) >= {"fps", "line", "measured_latency_ms"}
    assert set(a.measured_latency_ms) == {"p50", "mean", "std", "min", "max"}


@pytest.mark.parametrize("kw, where", [({"line": "top"}, "line"), ({"camera_fps": 0}, "camera_fps"),
                                       ({"camera_fps": float("nan")}, "camera_fps")])
def test_bad_arguments_are_one_line_errors(kw, where):
    with pytest.raises(LatencyError) as e:
        measured_latency("vsync", **kw)
    assert e.value.where == where and "\n" not in str(e.value)
