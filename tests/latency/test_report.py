"""Output a runtime engineer trusts: scan-order rows, 80 columns, titles, legend, per-refresh CSV,
compare formats, plot legends; and the streamed figures against the whole-array ones."""

from __future__ import annotations

import csv
import dataclasses
import json

import numpy as np
import pytest

from latency.config import load_pipeline
from latency.metrics import MAX_BINS, Series, measure, run_budget
from latency.pipeline import simulate
from latency.report import CSV_FIELDS, LEGEND


# -- streamed figures ---------------------------------------------------------------------------

@pytest.mark.parametrize("name, headset", [
    ("carmack/timewarp", None), ("carmack/continuous-warp", None), ("carmack/unsynchronized", None),
    ("carmack/afr", None), ("carmack/timewarp", "cv1"), ("carmack/vsync", "dk2"), ("front-buffer", "crt-desktop"),
])
@pytest.mark.parametrize("chunk", [2048, 97, 1])
def test_streamed_figures_equal_the_whole_run(name, headset, chunk):
    """Measuring chunk by chunk while dropping records gives the figures of the whole arrays."""
    cfg = load_pipeline(name, headset=headset, frames=600 if chunk > 1 else 60)
    whole = dataclasses.asdict(measure(cfg, simulate(cfg)).figures())
    streamed = dataclasses.asdict(run_budget(cfg, chunk=chunk, bands=True))
    for k in ("head", "cfg"):
        whole.pop(k), streamed.pop(k)
    assert streamed == whole


def test_streamed_run_drops_measured_records():
    cfg = load_pipeline("carmack/timewarp", headset="cv1", frames=3000)
    held = []
    run_budget(cfg, chunk=100, on_chunk=lambda b, base, n: held.append((len(b.log.frames), len(b.log.warps), base)))
    assert max(f for f, _w, _b in held) < 300 and max(w for _f, w, _b in held) < 300
    assert held[-1][2] > 2900                          # the frames before were dropped
    # negative control: without dropping, the log would hold every frame
    log = simulate(cfg)
    assert len(log.frames) > 3000


@pytest.mark.parametrize("span", [1, 1000, MAX_BINS - 1, 16_000_000, 64_000_000])
def test_series_quantiles_exact_or_within_a_bin(span):
    rng = np.random.default_rng(span)
    x = rng.integers(5_000_000, 5_000_000 + span, 20_001)
    whole, parts = Series(), Series()
    whole.add(x)
    for c in np.array_split(x, 13):
        parts.add(c)
    width = 1 << whole.shift
    for q in (0, 1, 25, 50, 75, 99, 100):
        assert whole.quantile(q) == parts.quantile(q)          # chunks change nothing
        err = np.percentile(x, q) - whole.quantile(q)
        assert (err == 0) if span < MAX_BINS else (0 <= err < width), (q, err, width)
    assert (whole.lo, whole.hi, whole.total) == (x.min(), x.max(), int(x.sum()))
    assert whole.counts.size <= MAX_BINS


def test_series_negative_control_quantile_of_a_different_series_differs():
    a, b = Series(), Series()
    a.add(np.arange(1000))
    b.add(np.arange(1000) + 1)
    assert a.quantile(50) != b.quantile(50)


# -- the tables -----------------------------------------------------------------------------------

def test_dk2_rows_are_in_scan_order_and_named_by_edge(cli):
    rc, out, err = cli("budget", "timewarp", "--headset", "dk2", "--set", "gpu.draw_ms=3", "--markdown", "--frames", "60")
    assert rc == 0, err
    assert "timewarp on Oculus Rift DK2 --set gpu.draw_ms=3:" in out and "right to left" in out
    header = next(line for line in out.splitlines() if line.startswith("| stage"))
    assert [c.strip() for c in header.split("|")[4:7]] == ["first (right)", "middle", "last (left)"]
    view = next(line for line in out.splitlines() if line.startswith("| view latency"))
    first, middle, last = (float(c) for c in view.split("|")[4:7])
    assert first < middle < last                      # in scan order the range grows


def test_dk2_summary_range_reads_first_to_last(cli):
    rc, out, _ = cli("budget", "timewarp", "vsync", "--headset", "dk2", "--markdown", "--frames", "60")
    row = next(line for line in out.splitlines() if line.startswith("| timewarp"))
    lo, hi = (float(x) for x in row.split("|")[4].split("–"))
    assert rc == 0 and lo < hi and "right to left" in out


@pytest.mark.parametrize("columns", [80, 160])
def test_side_by_side_table_fits_the_terminal(cli, monkeypatch, columns):
    monkeypatch.setenv("COLUMNS", str(columns))
    rc, out, _ = cli("budget", "--frames", "30")
    lines = out.splitlines()
    assert rc == 0 and max(len(x) for x in lines) <= columns
    assert sum(line.endswith(" yes") for line in lines) == 12
    if columns >= 110:
        assert "Ample performance, vsync" in out and max(len(x) for x in lines) > 110   # uses the width


def test_legend_and_explain(cli):
    rc, out, _ = cli("budget", "--explain")
    assert rc == 0 and out.splitlines() == [f"{n}: {w}" for n, w in LEGEND]
    rc, out, _ = cli("budget", "vsync", "--frames", "30")
    assert rc == 0 and all(f"{n}:" in out for n, _w in LEGEND)


def test_continuous_warp_figures_are_explained_where_they_appear(cli):
    rc, out, _ = cli("budget", "continuous-warp", "--markdown", "--frames", "60")
    assert rc == 0 and "refreshes show two frames" in out and "bands before still show the previous frame" in out
    rc, out, _ = cli("budget", "timewarp", "--markdown", "--frames", "60")
    assert "two frames" not in out                      # negative control: one frame per refresh


def test_plot_says_where_it_wrote(cli, tmp_path):
    target = tmp_path / "b.png"
    rc, _out, err = cli("budget", "vsync", "--frames", "30", "--plot", str(target))
    assert rc == 0 and err == f"wrote the plot to {target}\n" and target.exists()


def test_gantt_has_a_legend_for_lanes_and_shading(run_budget):
    import matplotlib.pyplot as plt
    from latency.plot import _gantt

    fig, ax = plt.subplots()
    _gantt(ax, run_budget("carmack/timewarp", frames=30), 3)
    texts = [t.get_text() for t in ax.get_legend().get_texts()]
    plt.close(fig)
    assert any(t.startswith("G GPU") for t in texts) and any("consecutive frames" in t for t in texts)


def test_timeline_says_its_figure_is_the_frame_drawn(cli):
    rc, out, _ = cli("timeline", "vsync")
    assert rc == 0 and "(this frame, first to last line showing it" in out


# -- per-refresh CSV --------------------------------------------------------------------------------

def test_csv_one_row_per_displayed_refresh(cli, tmp_path, run_budget):
    target = tmp_path / "frames.csv"
    rc, _out, err = cli("budget", "carmack/timewarp", "--frames", "50", "--csv", str(target))
    assert rc == 0 and f"wrote one row per displayed refresh to {target}" in err
    with open(target, newline="") as f:
        rows = list(csv.DictReader(f))
    assert tuple(rows[0]) == CSV_FIELDS and len(rows) == 50
    b = run_budget("carmack/timewarp", frames=50)
    for i, r in enumerate(rows):
        assert int(r["refresh"]) == b.cfg.warmup_frames + i
        assert float(r["vsync_ms"]) == pytest.approx(b.vsync[i] / 1e6, abs=1e-6)
        assert int(r["frame"]) == b.frame[i, 0]
        assert float(r["photon_first_ms"]) == pytest.approx(b.photon[i, 0] / 1e6, abs=1e-6)
        assert float(r["view_last_ms"]) == pytest.approx(b.view[i, -1] / 1e6, abs=1e-6)
        assert float(r["action_first_ms"]) == pytest.approx(b.action[i, 0] / 1e6, abs=1e-6)
        assert float(r["age_last_ms"]) == pytest.approx(b.age[i, -1] / 1e6, abs=1e-6)
        f = b.log.frames[int(r["frame"])]
        assert float(r["gpu_end_ms"]) == pytest.approx(f.gpu_end / 1e6, abs=1e-6) and r["late_input_start_ms"] == ""
        assert float(r["warp_start_ms"]) <= float(r["vsync_ms"])
    repeated = sum(r["new"] == "0" for r in rows[1:])
    assert repeated == b.frames_repeated


def test_csv_of_two_pipelines_and_a_bad_path(cli, tmp_path):
    target = tmp_path / "two.csv"
    rc, _out, _err = cli("budget", "vsync", "continuous-warp", "--frames", "20", "--csv", str(target))
    rows = list(csv.DictReader(open(target, newline="")))
    assert rc == 0 and [r["pipeline"] for r in rows] == ["vsync"] * 20 + ["continuous-warp"] * 20
    assert all(r["frames"] == "2" for r in rows[20:])          # continuous warp shows two frames a refresh
    rc, _out, err = cli("budget", "vsync", "--frames", "20", "--csv", str(tmp_path / "no" / "x.csv"))
    assert rc == 2 and err.startswith("error: ") and err.count("\n") == 1
    assert sorted(p.name for p in tmp_path.iterdir()) == ["two.csv"]


# -- compare ------------------------------------------------------------------------------------------

def test_compare_markdown_json_plot(cli, tmp_path):
    rc, out, _ = cli("compare", "vsync", "timewarp", "--markdown", "--frames", "30", "--headset", "cv1")
    assert rc == 0 and out.startswith("**what timewarp saves over vsync on Oculus Rift CV1 (ms, means)**")
    assert "| view first |" in out and "view latency:" in out
    rc, out, _ = cli("compare", "vsync", "timewarp", "--json", "--frames", "30")
    o = json.loads(out)
    assert rc == 0 and set(o) == {"a", "b", "saved_ms"}
    assert o["saved_ms"]["view first"] == pytest.approx(o["a"]["view_latency_ms"]["first"]["mean"] - o["b"]["view_latency_ms"]["first"]["mean"], abs=1e-3)
    target = tmp_path / "c.png"
    rc, _out, err = cli("compare", "vsync", "timewarp", "--frames", "30", "--plot", str(target))
    assert rc == 0 and target.read_bytes()[:4] == b"\x89PNG" and f"wrote the plot to {target}" in err


def test_markdown_rows_are_one_line_each(cli):
    rc, out, _ = cli("budget", "--markdown", "--frames", "30")
    table = [line for line in out.splitlines() if line.startswith("|")]
    assert rc == 0 and len(table) == 2 + 12 and all(line.endswith("|") for line in table)
    assert table[0] == "| pipeline | article diagram | article ms | view first–last | every line min–max | action first–last | match |"


@pytest.mark.parametrize("name", ["carmack/vsync", "carmack/timewarp", "carmack/afr", "carmack/unsynchronized",
                                  "carmack/continuous-warp", "front-buffer"])
def test_one_image_per_refresh_is_what_the_lines_show(name):
    """The metrics' shortcut (stages per refresh, broadcast along the lines) is taken exactly
    when every line of every refresh shows the same frame, warp and segment."""
    from latency.metrics import one_image_per_refresh
    from latency.shown import Showing, scan_positions

    cfg = load_pipeline(name, frames=60)
    sh = Showing(cfg, simulate(cfg)).refreshes(cfg.warmup_frames, cfg.frames, scan_positions(cfg))
    same = all(bool((a == a[:, :1]).all()) for a in (sh.frame, sh.warp, sh.segment, sh.read, sh.measured))
    assert one_image_per_refresh(cfg) == same
