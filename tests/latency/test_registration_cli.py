"""``vr-latency registration`` end to end on the shipped real trace, the strategies' ranking, and
bad input (one line, exit 2, nothing written)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from latency import registration
from latency.cli import ARTICLE_ORDER

ROOT = Path(__file__).resolve().parents[2]
TRACE = ROOT / "data" / "head" / "mmsys18-user1-quaternion.txt"
STATS = ["p50", "p95", "p99", "max", "mean"]
POS = ["first", "middle", "last", "all"]


@pytest.fixture(scope="module")
def twelve():
    """The article's strategies on a minute of the real trace, no prediction."""
    return [registration(name, TRACE, start_s=30, seconds=60) for name in ARTICLE_ORDER]


def _dominance_violations(results) -> list[tuple[str, str, float, float]]:
    """Pairs (A, B) where A's mean view latency is lower than B's on every sampled line yet A's
    p95 registration error (all lines) is higher."""
    bad = []
    for a in results:
        for b in results:
            if a is not b and np.all(a.view_line_mean_ms < b.view_line_mean_ms):
                pa, pb = a.error_deg["all"]["p95"], b.error_deg["all"]["p95"]
                if pa > pb:
                    bad.append((a.pipeline, b.pipeline, pa, pb))
    return bad


def test_strategies_rank_as_their_view_latencies_predict(twelve) -> None:
    pairs = sum(1 for a in twelve for b in twelve if a is not b and np.all(a.view_line_mean_ms < b.view_line_mean_ms))
    assert pairs >= 30, pairs                          # the check covers most of the article's comparisons
    assert _dominance_violations(twelve) == []
    by = {r.pipeline: r.error_deg["all"]["p95"] for r in twelve}
    assert by["continuous-warp"] < by["timewarp"] < by["vsync"] < by["pipelined"] < by["two-cpu"]


def test_the_ranking_check_can_fail(twelve) -> None:
    """Negative control: predicting only the slow vsync pipeline breaks the latency ranking."""
    mixed = [r for r in twelve if r.pipeline != "vsync"] + [registration("vsync", TRACE, start_s=30, seconds=60, predict="constant-velocity")]
    assert any(b == "vsync" for _a, b, _pa, _pb in _dominance_violations(mixed))


def test_json_has_the_issue_keys(cli) -> None:
    rc, out, err = cli("registration", "vsync", "timewarp", "--trace", str(TRACE), "--seconds", "20", "--json",
                       "--predict", "constant-velocity")
    assert rc == 0, err
    o = json.loads(out)
    assert o["trace"] == str(TRACE) and o["predictor"] == "constant-velocity" and o["span_s"] == [0.0, 20.0]
    assert [p["pipeline"] for p in o["pipelines"]] == ["vsync", "timewarp"]
    for p in o["pipelines"]:
        for key in ("registration_error_deg", "registration_error_px"):
            assert list(p[key]) == POS and all(list(p[key][q]) == STATS for q in POS)
        assert p["refreshes"] == pytest.approx(20 * 62.5, abs=5) and 0 < p["frames"] <= p["refreshes"] + 2
        assert p["registration_error_px"]["all"]["p99"] == pytest.approx(p["registration_error_deg"]["all"]["p99"] * p["px_per_deg"], rel=1e-3)
        assert p["scan"] == {"direction": "top-to-bottom", "first_edge": "top", "last_edge": "bottom"}
    vs, tw = o["pipelines"]
    assert tw["registration_error_deg"]["all"]["p99"] < vs["registration_error_deg"]["all"]["p99"]


def test_table_markdown_and_plot(cli, tmp_path: Path) -> None:
    plot = tmp_path / "r.png"
    rc, out, err = cli("registration", "--trace", str(TRACE), "--seconds", "5", "--headset", "cv1", "--plot", str(plot))
    assert rc == 0, err
    for name in ARTICLE_ORDER:
        assert f"\n{name.split('/')[1]} " in out
    assert "Oculus Rift CV1" in out and plot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert err == f"wrote the plot to {plot}\n"
    rc, out, err = cli("registration", "timewarp", "--trace", str(TRACE), "--seconds", "5", "--markdown", "--set", "warp.interpolate_scanlines=false")
    assert rc == 0, err
    assert out.count("\n| timewarp |") == 1 and "warp.interpolate_scanlines=false" in out


def test_an_imu_trace_goes_through_fusion(cli) -> None:
    rc, out, err = cli("registration", "timewarp", "--trace", str(ROOT / "data" / "imu" / "xio-fusion-sensor_data.csv"),
                       "--seconds", "10", "--headset", "cv1", "--json")
    assert rc == 0, err
    assert json.loads(out)["pipelines"][0]["registration_error_deg"]["all"]["max"] > 0


def _write(tmp: Path, name: str, text: str) -> str:
    (tmp / name).write_text(text)
    return str(tmp / name)


BAD = [
    (lambda t: ["--trace", _write(t, "short.csv", "t_ns,qx,qy,qz,qw\n0,0,0,0,1\n10000000,0,0,0,1\n")], "is shorter than the run"),
    (lambda t: ["--trace", str(TRACE), "--seconds", "300"], "shorter than the run: --start 0 s + --seconds 300 s goes past its end"),
    (lambda t: ["--trace", str(TRACE), "--start", "280"], "--start: 280 s is past the end"),
    (lambda t: ["--trace", _write(t, "back.csv", "t_ns,qx,qy,qz,qw\n0,0,0,0,1\n2000000,0,0,0,1\n1000000,0,0,0,1\n")], "back.csv:4: timestamp goes backwards"),
    (lambda t: ["--trace", _write(t, "pos.csv", "t_ns,px,py,pz\n0,0,0,0\n1000000,0,0,0\n")], "pos.csv:1: unknown header 't_ns,px,py,pz'"),
    (lambda t: ["--trace", str(ROOT / "data" / "head" / "mmsys18-user1-euler.txt")], "not a Corbillon head-movement header"),
    (lambda t: ["--trace", str(TRACE), "--predict", "kalman"], "argument --predict: invalid choice: 'kalman'"),
    (lambda t: ["--trace", str(TRACE), "--render"], "error: --render: needs --out DIR"),
    (lambda t: ["--trace", str(TRACE), "--seconds", "1", "--render", "--out", "/proc/nope"], "/proc/nope: --out: cannot make the folder"),
    (lambda t: ["--trace", str(TRACE), "--stats", "p50,p42"], "error: --stats: unknown statistic 'p42'"),
    (lambda t: ["--trace", str(TRACE), "--vmax", "-1"], "error: --vmax: must be > 0 degrees, got -1.0"),
    (lambda t: ["--trace", str(TRACE), "--seconds", "-1"], "error: --seconds: must be > 0 s"),
    (lambda t: ["--trace", str(TRACE), "--set", "sensor.noise_deg=-1"], "sensor.noise_deg: must be >= 0"),
]


@pytest.mark.parametrize("args, what", BAD, ids=[w[:30] for _a, w in BAD])
def test_bad_input_is_one_line_and_exit_2(cli, tmp_path: Path, args, what: str) -> None:
    plot = tmp_path / "never.png"
    rc, out, err = cli("registration", *args(tmp_path), "--plot", str(plot))
    assert rc == 2 and out == ""
    assert err.startswith("error: ") and err.count("\n") == 1 and what in err, err
    assert not plot.exists()


def test_dk2_json_and_table_say_where_the_first_line_is(cli, monkeypatch) -> None:
    """DK2 scans right to left: ``first`` is the right edge's line, whose error is the smallest
    under time warp (its pose is the freshest); the table at 80 columns names it, one line each."""
    rc, out, err = cli("registration", "timewarp", "vsync", "--trace", str(TRACE), "--seconds", "5", "--headset", "dk2", "--json")
    assert rc == 0, err
    tw = json.loads(out)["pipelines"][0]
    assert tw["scan"] == {"direction": "right-to-left", "first_edge": "right", "last_edge": "left"}
    e = tw["registration_error_deg"]
    assert e["first"]["p99"] < e["middle"]["p99"] < e["last"]["p99"]
    monkeypatch.setenv("COLUMNS", "80")
    rc, out, err = cli("registration", "--trace", str(TRACE), "--seconds", "5", "--headset", "dk2")
    lines = out.splitlines()
    assert rc == 0 and max(len(x) for x in lines) <= 80
    assert "first (right)" in out and "last (left)" in out
    for name in ARTICLE_ORDER:                                   # one line per strategy, the name whole
        assert sum(line.startswith(name.split("/")[1] + " ") for line in lines) == 1
    rc, wide, err = cli("registration", "timewarp", "--trace", str(TRACE), "--seconds", "5", "--headset", "dk2", "--wide")
    assert rc == 0 and "error p50 °" in wide and "error max °" in wide
    monkeypatch.delenv("COLUMNS")
    rc, piped, err = cli("registration", "--trace", str(TRACE), "--seconds", "5", "--stats", "p50,p95,p99,max")
    assert rc == 0 and max(len(x) for x in piped.splitlines()) > 100     # a pipe gets the whole row
    assert all(line == line.rstrip() for line in piped.splitlines())     # no padding