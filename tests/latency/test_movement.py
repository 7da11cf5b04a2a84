"""latency.movement and ``vr-latency movement``: movement onsets, onset latency and effective
latency, against closed forms on synthetic turns, on the real traces in data/, and end to end."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from devices.trace_format import Trace, empty_rows, write_trace
from devices.pose import angles_between_deg
from latency.errors import LatencyError
from latency.movement import OnsetRule, effective_latencies, find_onsets, movement, onset_latencies
from latency.trace_input import TraceInput

MS = 1_000_000
HEAD = "data/head/mmsys18-user1-quaternion.txt"
IMU = "data/imu/xio-fusion-sensor_data.csv"


def moves(n: int = 8, still_s: float = 0.8, move_s: float = 0.6, rate: float = 100.0, hz: float = 1000.0,
          seed: int = 0, first_still_s: float | None = None) -> tuple[Trace, list[float]]:
    """A pose trace about +Y: still, then a constant turn at ``rate`` deg/s (alternating in sign),
    ``n`` times, then still; each still of a random length around ``still_s``. Returns the trace
    and the instants (s) the turns start."""
    rng = np.random.default_rng(seed)
    segs, starts, t = [], [], 0.0
    for i in range(n):
        s = (still_s if i or first_still_s is None else first_still_s) + rng.uniform(0, 0.05)
        segs.append((s, 0.0))
        starts.append(t + s)
        segs.append((move_s, rate * (1 if i % 2 == 0 else -1)))
        t += s + move_s
    segs.append((still_s, 0.0))
    total = sum(s for s, _ in segs)
    tt = np.arange(0, total, 1 / hz)
    w = np.zeros_like(tt)
    c = 0.0
    for s, r in segs:
        w[(tt >= c) & (tt < c + s)] = r
        c += s
    # the angle of the piecewise-constant rate, exactly at each sample instant
    edges = np.cumsum([0.0] + [s for s, _ in segs])
    rates = np.array([r for _, r in segs] + [0.0])
    seg_i = np.searchsorted(edges, tt, side="right") - 1
    base = np.concatenate([[0.0], np.cumsum([s * r for s, r in segs])])
    angle = base[seg_i] + rates[seg_i] * (tt - edges[seg_i])
    half = np.radians(angle) / 2
    rows = empty_rows("pose", len(tt))
    rows["t_ns"], rows["qx"], rows["qy"], rows["qz"], rows["qw"] = np.round(tt * 1e9).astype(np.int64), 0.0, np.sin(half), 0.0, np.cos(half)
    return Trace("pose", rows, {"source": "synthetic moves"}, "<moves>"), starts


@pytest.fixture(scope="module")
def synthetic():
    trace, starts = moves()
    return TraceInput(trace), starts


def test_onsets_of_a_synthetic_trace_are_where_the_head_is_two_degrees_from_rest(synthetic):
    ti, starts = synthetic
    on = find_onsets(ti)
    assert len(on) == len(starts)
    # 100 deg/s from the turn's start: 2 degrees 20 ms later (the rest within a 1 ms grid of it)
    np.testing.assert_allclose(on.t_ns / 1e9, np.array(starts) + 0.020, atol=1.1e-3)
    ang = angles_between_deg(ti.truth(on.t_ns), on.rest)
    np.testing.assert_allclose(ang, 2.0, atol=1e-5)


def test_negative_control_too_short_a_still_or_a_slow_drift_is_no_onset():
    trace, _ = moves(n=3, still_s=0.15)                  # still for 150-200 ms only, the rule asks 200
    assert len(find_onsets(TraceInput(trace))) == 0
    slow, _ = moves(n=3, rate=8.0)                       # a drift below the still threshold
    assert len(find_onsets(TraceInput(slow))) == 0
    trace, _ = moves(n=3)
    assert len(find_onsets(TraceInput(trace), OnsetRule(still_ms=1000))) == 0


@pytest.mark.parametrize("name, view_ms, frame_ms", [("vsync", 24.0, 16.0), ("timewarp", 10.0, 16.0)])
def test_without_prediction_effective_latency_is_the_view_latency(synthetic, name, view_ms, frame_ms):
    ti, starts = synthetic
    m = movement(name, ti)
    assert m.view_latency_ms == pytest.approx(view_ms, abs=1e-3)       # the article's middle line
    assert m.onset_ns.size >= len(starts) - 1
    eff = m.effective_ns / 1e6
    assert np.isfinite(eff).all()
    np.testing.assert_allclose(eff, view_ms, atol=1.0)
    # onset latency = the first refresh whose sample is at or after the onset, to its photons:
    # the view latency plus the wait for the sample (independent: from the loop's own arrays)
    want = []
    for t in m.onset_ns:
        i = int(np.argmax(np.maximum.accumulate(m.measured_ns) >= t))
        want.append(m.photon_ns[i] - t)
    np.testing.assert_allclose(m.onset_latency_ns, want, atol=1)
    lat = m.onset_latency_ns / 1e6
    assert np.all(lat >= view_ms - 1e-6) and np.all(lat <= view_ms + frame_ms + 1e-6)


def test_negative_control_unlike_thresholds_bias_the_onset_latency(synthetic):
    """Like with like: the display held to 4 degrees against the head's 2 is late by the time the
    head takes to turn 2 more degrees (20 ms at 100 deg/s)."""
    ti, _ = synthetic
    m = movement("vsync", ti)
    on = find_onsets(ti)
    keep = np.isin(on.t_ns, m.onset_ns)
    from latency.movement import Onsets
    used = Onsets(on.t_ns[keep], on.rest_ns[keep], on.rest[keep])
    same = onset_latencies(used, m.photon_ns, m.display, 2.0)
    unlike = onset_latencies(used, m.photon_ns, m.display, 2.0, display_deg=4.0)
    np.testing.assert_allclose(same, m.onset_latency_ns)
    bias = (unlike - same) / 1e6            # 20 ms, seen on 16 ms refreshes: 16 or 32 each
    assert np.all((bias >= 20 - 16) & (bias <= 20 + 16)) and bias.mean() > 10


def test_negative_control_effective_latency_follows_a_shifted_display(synthetic):
    """The display's photon times moved 7 ms later: the fit finds 7 ms more, it is not a constant."""
    ti, _ = synthetic
    m = movement("timewarp", ti)
    from latency.movement import Onsets
    on = find_onsets(ti)
    keep = np.isin(on.t_ns, m.onset_ns)
    used = Onsets(on.t_ns[keep], on.rest_ns[keep], on.rest[keep])
    shifted = effective_latencies(ti, used, m.photon_ns + 7 * MS, m.display)
    np.testing.assert_allclose(shifted / 1e6, 17.0, atol=1.0)


@pytest.mark.parametrize("name", ["vsync", "timewarp"])
def test_constant_velocity_on_a_constant_turn_is_near_zero_after_the_window(synthetic, name):
    ti, _ = synthetic
    m = movement(name, ti, predict="constant-velocity")
    since = np.array(m.since_ms)
    eff = m.effective_ns / 1e6
    late = since >= 30                     # the fit's window (50 ms) clear of the onset's corner
    assert np.abs(eff[:, late]).max() < 1.0
    # negative control: the same strategy without prediction lags by its view latency
    plain = movement(name, ti).effective_ns / 1e6
    assert np.abs(plain[:, late]).min() > 9.0


def test_a_sensor_rate_adds_its_wait_and_the_predictor_needs_its_samples(synthetic):
    """CV1 (1 kHz sensor, 90 Hz): the onset latency spreads over a refresh, not a sensor period."""
    ti, _ = synthetic
    m = movement("timewarp", ti, headset="cv1")
    lat = m.onset_latency_ns / 1e6
    frame = 1000 / 90
    assert lat.min() >= m.view_latency_ms - 1.0 and lat.max() <= m.view_latency_ms + frame + 1.0
    np.testing.assert_allclose(m.effective_ns / 1e6, m.view_latency_ms, atol=1.0)


@pytest.mark.parametrize("trace, seconds", [(HEAD, 90.0), (IMU, None)])
def test_real_traces(trace, seconds):
    plain = movement("timewarp", trace, headset="cv1", seconds=seconds)
    pred = movement("timewarp", trace, headset="cv1", seconds=seconds, predict="constant-velocity")
    assert plain.onset_ns.size >= 5
    view = plain.view_latency_ms
    # without prediction: the view latency through the movement, whatever the head does
    means = np.array([e["mean"] for e in plain.effective_json()])
    np.testing.assert_allclose(means, view, atol=1.0)
    s = plain.to_json()["onset_latency_ms"]
    assert view <= s["p50"] <= view + 1000 / 90
    # with prediction: lower once the predictor has the velocity (Warburton et al.'s finding);
    # the negative control is the plain strategy's effective latency above
    later = np.array([e["mean"] for e in pred.effective_json() if e["since_onset_ms"] >= 100])
    assert later.mean() < view / 2 < means.mean()
    assert pred.to_json()["onset_latency_ms"]["mean"] < s["mean"]


def test_bad_rule_values_are_one_line():
    with pytest.raises(LatencyError) as e:
        OnsetRule(onset_deg=0).check()
    assert e.value.where == "--onset-deg"
    with pytest.raises(LatencyError) as e:
        OnsetRule(still_ms=float("nan")).check()
    assert e.value.where == "--still-ms"


# -- the command line ----------------------------------------------------------------------------


@pytest.fixture(scope="module")
def trace_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("movement") / "moves.csv"
    trace, _ = moves(n=5)
    write_trace(trace, path)
    return str(path)


def test_cli_json(cli, trace_file):
    rc, out, err = cli("movement", "vsync", "timewarp", "--trace", trace_file, "--predict", "none,constant-velocity",
                       "--json")
    assert rc == 0, err
    o = json.loads(out)
    assert o["rule"]["onset_deg"] == 2.0 and o["line"] == "middle"
    ps = o["pipelines"]
    assert [(p["pipeline"], p["predictor"]) for p in ps] == [
        ("vsync", "none"), ("vsync", "constant-velocity"), ("timewarp", "none"), ("timewarp", "constant-velocity")]
    for p in ps:
        assert p["onsets"] >= 4 and set(p["onset_latency_ms"]) == {"p50", "mean", "std", "min", "max"}
        eff = p["effective_latency_ms"]
        assert eff[0]["since_onset_ms"] == 0 and eff[-1]["since_onset_ms"] >= 300
        assert all(set(e) == {"since_onset_ms", "p50", "mean"} for e in eff)
    assert ps[0]["effective_latency_ms"][10]["mean"] == pytest.approx(24.0, abs=1.0)
    assert abs(ps[1]["effective_latency_ms"][10]["mean"]) < 1.0


def test_cli_table_fits_80_columns_and_plot(cli, trace_file, tmp_path, monkeypatch):
    monkeypatch.setenv("COLUMNS", "80")      # an 80-column terminal (captured output is a pipe)
    png = tmp_path / "m.png"
    rc, out, err = cli("movement", "late-input-view-bypass", "--trace", trace_file, "--predict",
                       "none,constant-acceleration", "--plot", str(png))
    assert rc == 0, err
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "late-input-view-bypass" in out and "accel." in out
    assert max(len(line) for line in out.splitlines()) <= 80


def test_plot_has_a_title_axis_labels_with_units_and_a_line_per_strategy(synthetic):
    import matplotlib.pyplot as plt

    from latency.movement_cli import figure

    ti, _ = synthetic
    results = [movement("vsync", ti), movement("vsync", ti, predict="constant-velocity")]
    fig = figure(results)
    try:
        ax = fig.axes[0]
        assert "Effective latency" in ax.get_title()
        assert ax.get_xlabel() == "time since movement onset (ms)" and ax.get_ylabel() == "effective latency (ms)"
        labels = [t.get_text() for t in ax.get_legend().get_texts()]
        assert labels[0].startswith("vsync (") and labels[1].startswith("vsync + constant-velocity (")
        means = ax.get_lines()[0].get_ydata()
        np.testing.assert_allclose(means, 24.0, atol=1.0)       # the plotted line is the figure
    finally:
        plt.close(fig)


def test_cli_a_recording_with_no_movement_is_one_line(cli, tmp_path):
    still, _ = moves(n=2, rate=0.0)
    path = tmp_path / "still.csv"
    write_trace(still, path)
    rc, out, err = cli("movement", "vsync", "--trace", str(path))
    assert rc == 2 and out == "" and err.count("\n") == 1 and "no movement onset" in err


@pytest.mark.parametrize("argv, where", [
    (["--predict", "psychic"], "--predict"), (["--onset-deg", "-1"], "--onset-deg"),
    (["--window-ms", "0"], "--window-ms"), (["--plot", "x.svg"], "--plot"),
])
def test_cli_bad_arguments(cli, trace_file, argv, where):
    rc, out, err = cli("movement", "vsync", "--trace", trace_file, *argv)
    assert rc == 2 and err.startswith(f"error: {where}") and err.count("\n") == 1


def test_cli_help_fits_80_columns_with_examples(capsys, monkeypatch):
    from latency.cli import main
    monkeypatch.setenv("COLUMNS", "80")
    for cmd in ("movement", "budget"):
        with pytest.raises(SystemExit):
            main([cmd, "--help"])
        text = capsys.readouterr().out
        assert "examples:" in text and f"vr-latency {cmd} " in text
        assert max(len(line) for line in text.splitlines()) <= 80
