"""The closed loop against closed forms: synthetic head turns whose true orientation at any
instant is known, through the article's strategies (latency.registration)."""

import numpy as np
import pytest

from latency.registration import registration
from tests.latency.synthetic import angle_deg, turn

PIPELINES = [
    ("carmack/vsync", None),
    ("carmack/unsynchronized", None),
    ("carmack/late-input-view-bypass", None),
    ("carmack/timewarp", None),
    ("carmack/continuous-warp", None),
    ("carmack/timewarp", "cv1"),          # 1 kHz jittered sensor, HID polling, OS delay, vblank, low persistence
    ("carmack/vsync", "dk2"),
]
IDS = [f"{p.split('/')[-1]}{'@' + h if h else ''}" for p, h in PIPELINES]


def _run(pipeline, trace, headset=None, **kw):
    """The result, and per line: error (deg), view latency (ns), photon time, sample time, target."""
    got = {k: [] for k in ("error", "view", "photon", "measured", "target", "aim")}

    def keep(loop, c):
        got["error"].append(np.degrees(c.error))
        got["view"].append(c.shown.photon - c.shown.measured)
        got["photon"].append(loop.origin + c.shown.photon)
        got["measured"].append(loop.origin + c.shown.measured)
        target = c.frame_target[np.searchsorted(c.frames, c.shown.frame)]
        got["target"].append(target)
        if c.warps is None:
            aim = target
        else:
            w = np.searchsorted(c.warps, c.shown.warp)
            aim = c.photon_first[w] if not loop.cfg.warp.interpolate_scanlines else loop.origin + c.shown.photon
        got["aim"].append(aim)

    r = registration(pipeline, trace, headset=headset, on_chunk=keep, **kw)
    return r, {k: np.concatenate(v) for k, v in got.items()}


@pytest.mark.parametrize("pipeline, headset", PIPELINES, ids=IDS)
def test_without_prediction_error_is_rate_times_view_latency(pipeline, headset) -> None:
    r, got = _run(pipeline, turn(100.0), headset)
    want = 100.0 * got["view"] * 1e-9
    assert want.min() > 0.05
    np.testing.assert_allclose(got["error"], want, rtol=0.01)
    # the summary reports the same figures (histogram percentiles within 0.25 %)
    assert r.error_deg["all"]["max"] == pytest.approx(want.max(), rel=1e-3)
    assert r.error_deg["all"]["p95"] == pytest.approx(np.percentile(want, 95), rel=3e-3)
    assert r.error_px["all"]["max"] == pytest.approx(want.max() * r.px_per_deg, rel=1e-3)


@pytest.mark.parametrize("pipeline, headset", PIPELINES, ids=IDS)
def test_constant_velocity_prediction_leaves_only_the_aim(pipeline, headset) -> None:
    """Predicted exactly, a line is off by the turn between its photon time and the instant its
    pose was aimed at: the middle of the display interval (plain render), its own photon time
    (per-scanline warp), the first line of the refresh or band (one pose per warp)."""
    r, got = _run(pipeline, turn(100.0), headset, predict="constant-velocity")
    want = 100.0 * np.abs(got["photon"] - got["aim"]) * 1e-9
    np.testing.assert_allclose(got["error"], want, atol=1e-4)


@pytest.mark.parametrize("pipeline, headset, sets", [
    ("carmack/timewarp", None, []),
    ("carmack/timewarp", "cv1", []),
    ("carmack/continuous-warp", None, ["warp.interpolate_scanlines=true"]),
    ("carmack/continuous-warp", "dk2", ["warp.interpolate_scanlines=true"]),
])
def test_constant_velocity_prediction_cancels_a_constant_turn(pipeline, headset, sets) -> None:
    _, got = _run(pipeline, turn(100.0), headset, predict="constant-velocity", sets=sets)
    assert got["error"].max() < 0.05, got["error"].max()
    # negative control: the same run without prediction is far off
    assert _run(pipeline, turn(100.0), headset, sets=sets)[1]["error"].min() > 0.1


@pytest.mark.parametrize("pipeline, headset", [("carmack/vsync", None), ("carmack/view-bypass", None), ("carmack/vsync", "dk2")])
def test_constant_velocity_error_on_constant_acceleration_matches_closed_form(pipeline, headset) -> None:
    rate, acc = 20.0, 60.0
    r, got = _run(pipeline, turn(rate, acc), headset, predict="constant-velocity")
    m, target, photon = got["measured"], got["target"], got["photon"]
    p = r.cfg.sensor.rate_hz and 1e9 / r.cfg.sensor.rate_hz or 1e6   # differencing interval (ns)
    # the predictor's velocity is the backward difference over p: the true rate half a period back
    w_est = rate + acc * (m - p / 2) * 1e-9
    predicted = angle_deg(rate, acc, m) + w_est * (target - m) * 1e-9
    want = np.abs(angle_deg(rate, acc, photon) - predicted)
    assert want.max() > 0.05
    np.testing.assert_allclose(got["error"], want, rtol=1e-3, atol=1e-5)


def test_per_scanline_interpolation_removes_the_shear() -> None:
    on, got_on = _run("carmack/timewarp", turn(100.0), predict="constant-velocity", sets=["warp.interpolate_scanlines=true"])
    off, got_off = _run("carmack/timewarp", turn(100.0), predict="constant-velocity", sets=["warp.interpolate_scanlines=false"])
    top, bottom = on.error_deg["first"]["mean"], on.error_deg["last"]["mean"]
    assert abs(bottom - top) < 0.05 and max(top, bottom) < 0.05
    # one pose for the whole refresh, aimed at the first scanline: the bottom lags by the scanout
    photon = got_off["photon"]
    scanout_s = float(np.mean(photon[:, -1] - photon[:, 0])) * 1e-9
    shear = off.error_deg["last"]["mean"] - off.error_deg["first"]["mean"]
    assert shear == pytest.approx(100.0 * scanout_s, rel=0.02)
    assert off.error_deg["first"]["mean"] < 0.05


def test_sensor_noise_is_seeded_per_sample_and_of_its_size() -> None:
    sigma = 0.2
    _, clean = _run("carmack/vsync", turn(100.0))
    _, noisy = _run("carmack/vsync", turn(100.0), sets=[f"sensor.noise_deg={sigma}"])
    _, again = _run("carmack/vsync", turn(100.0), sets=[f"sensor.noise_deg={sigma}"])
    _, other = _run("carmack/vsync", turn(100.0), sets=[f"sensor.noise_deg={sigma}"], seed=9)
    np.testing.assert_array_equal(noisy["error"], again["error"])        # same seed, same run
    assert np.abs(noisy["error"] - other["error"]).mean() > 0.1 * sigma  # another seed, other noise
    shift = np.abs(noisy["error"] - clean["error"]).mean()
    assert 0.2 * sigma < shift < 3 * sigma, shift


def test_continuous_warp_with_an_exact_predictor_is_exact_at_every_line() -> None:
    """carmack/continuous-warp interpolates each band between its first and last line's poses
    (as warpd serve --continuous does): a constant turn predicted at constant velocity is exact at
    every line. One pose per band (the old default) leaves the closed-form saw-tooth below."""
    r, got = _run("carmack/continuous-warp", turn(100.0), predict="constant-velocity")
    assert r.cfg.warp.interpolate_scanlines and r.cfg.warp.bands == 16
    assert got["error"].max() < 1e-6, got["error"].max()
    # negative control, one pose per band aimed at its first line: every line lags by the turn since
    # its band's first line, 100 deg/s x (i - first(i)) lines x 16 ms / 1080 (progressive, no vblank)
    off, got_off = _run("carmack/continuous-warp", turn(100.0), predict="constant-velocity",
                        sets=["warp.interpolate_scanlines=false"])
    i = off.positions.astype(np.int64)
    lines, bands, line_s = 1080, 16, (1 / 62.5) / 1080
    first = -((-(i * bands // lines) * lines) // bands)      # ceil(band * 67.5): 0, 68, ..., 540, ..., 1013
    want = 100.0 * (i - first) * line_s
    np.testing.assert_allclose(got_off["error"], np.broadcast_to(want, got_off["error"].shape), atol=1e-6)
    # the figures: the first and middle lines start bands (exact), the last line is 66 lines in
    cols = {"first": int(np.argmin(i)), "middle": int(np.argsort(i)[len(i) // 2]), "last": int(np.argmax(i))}
    assert i[cols["middle"]] == 540 and got_off["error"][:, cols["middle"]].max() < 1e-6
    assert got_off["error"][:, cols["first"]].max() < 1e-6
    assert got_off["error"][:, cols["last"]].min() == pytest.approx(0.0978, abs=1e-4)


def test_the_daemon_pipeline_predicts_with_the_daemons_own_code(monkeypatch) -> None:
    """``--predict pose-history`` is the pose history's extrapolation, which ``warpd serve`` runs:
    on m2p's own daemon pipeline every horizon is under its 50 ms bound, so it gives the
    constant-velocity figures; a bound shorter than the horizons changes them (negative control:
    the bound is applied, by the history's own function)."""
    import devices.history
    import latency.trace_input

    trace = turn(100.0, 400.0, seconds=0.6)
    _, cv = _run("warpd", trace, predict="constant-velocity")
    _, hist = _run("warpd", trace, predict="pose-history")
    np.testing.assert_array_equal(hist["error"], cv["error"])
    assert (hist["photon"] - hist["measured"]).max() < 50e6
    bounded = devices.history.extrapolate_orientations
    monkeypatch.setattr(latency.trace_input, "extrapolate_orientations",
                        lambda q, w, dt: bounded(q, w, dt, max_extrapolation_ns=1_000_000))
    _, short = _run("warpd", trace, predict="pose-history")
    assert short["error"].mean() > cv["error"].mean() + 0.05


def test_a_pipeline_names_its_own_predictor_and_predict_overrides_it() -> None:
    """warpd's pipeline predicts as the daemon does (``run.predict = "pose-history"``): without
    ``predict`` the closed loop uses it, to the bit what ``predict="pose-history"`` gives; ``none``
    (the negative control) differs, and a pipeline that says nothing predicts nothing."""
    from latency.schema import SCHEMA
    from latency.trace_input import PREDICTORS

    assert set(SCHEMA["run.predict"].choices) == set(PREDICTORS)
    trace = turn(100.0, seconds=0.6)
    own = registration("warpd", trace)
    named = registration("warpd", trace, predict="pose-history")
    none = registration("warpd", trace, predict="none")
    assert own.predictor == named.predictor == "pose-history" and none.predictor == "none"
    assert own.error_deg == named.error_deg
    assert none.error_deg["all"]["p99"] > 2 * own.error_deg["all"]["p99"]
    assert registration("carmack/timewarp", trace).predictor == "none"
