"""``vr-latency`` end to end: the default budget, one-pipeline tables, JSON, markdown, plots, compare."""

from __future__ import annotations

import io
import json

import pytest
from rich.console import Console

import configs

from latency.cli import ARTICLE_ORDER, _Progress

STATS = {"min", "mean", "p50", "p99", "max"}


def test_budget_with_no_arguments_runs_the_twelve_strategies(cli):
    rc, out, err = cli("budget", "--frames", "60")
    assert rc == 0, err
    for name in ARTICLE_ORDER:
        assert f"\n{name.split('/')[1]} " in out            # one line each, the name whole
    assert sum(line.endswith(" yes") for line in out.splitlines()) == 12 and " NO" not in out


def test_budget_json_of_the_twelve_is_a_list_that_matches_the_article(cli):
    rc, out, _ = cli("budget", "--json", "--frames", "60")
    objs = json.loads(out)
    assert rc == 0 and [o["pipeline"] for o in objs] == [n.split("/")[1] for n in ARTICLE_ORDER]
    assert all(o["article"]["check"] == "ok" for o in objs)


def test_budget_json_fields_and_stage_sum(cli):
    rc, out, _ = cli("budget", "timewarp", "--headset", "cv1", "--json", "--frames", "100")
    o = json.loads(out)
    assert rc == 0
    assert o["pipeline"] == "timewarp" and o["headset"] == "Oculus Rift CV1"
    assert o["frame_ms"] == pytest.approx(1000 / 90, abs=1e-3) and o["frames"] == 100
    for key in ("view_latency_ms", "action_latency_ms", "content_age_ms"):
        assert set(o[key]) == {"first", "middle", "last", "all"}
        assert all(set(v) == STATS for v in o[key].values())
    assert {"frames_dropped", "frames_repeated"} <= set(o)
    assert sum(s["mean_ms"] for s in o["stages"]) == pytest.approx(o["view_latency_ms"]["all"]["mean"], abs=1e-3)
    assert {s["name"] for s in o["stages"]} >= {"sensor", "warp", "scanout", "display"}


def test_set_overrides_a_key(cli):
    _rc, out, _ = cli("budget", "vsync", "--set", "display.refresh_hz=90", "--json", "--frames", "30")
    o = json.loads(out)
    assert o["frame_ms"] == pytest.approx(11.1111, abs=1e-4)
    assert o["view_latency_ms"]["first"]["mean"] == pytest.approx(11.111, abs=1e-3)


def test_one_pipeline_table_has_a_row_per_stage_adding_up(cli):
    rc, out, _ = cli("budget", "pipelined", "--markdown", "--frames", "30")
    rows = [r.split("|")[1:-1] for r in out.splitlines() if r.startswith("| ") and "---" not in r][1:]
    stages = [r for r in rows if r[0].strip() not in ("view latency", "action latency", "content age")]
    total = next(r for r in rows if r[0].strip() == "view latency")
    assert rc == 0 and {r[0].strip() for r in stages} == {"input", "simulation", "render", "gpu", "wait", "scanout"}
    for col in (1, 3, 4, 5):        # mean, first, middle, last
        assert sum(float(r[col]) for r in stages) == pytest.approx(float(total[col]), abs=0.005)
    assert float(total[3]) == pytest.approx(32.0) and float(total[5]) == pytest.approx(47.985, abs=0.01)


def test_plot_writes_a_png(cli, tmp_path):
    target = tmp_path / "budget.png"
    rc, _out, err = cli("budget", "timewarp", "continuous-warp", "--frames", "30", "--plot", str(target))
    assert rc == 0, err
    assert target.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert [p.name for p in tmp_path.iterdir()] == ["budget.png"]      # no temporary left behind


def test_plot_to_a_missing_folder_is_one_error_line(cli, tmp_path):
    rc, _out, err = cli("budget", "vsync", "--frames", "20", "--plot", str(tmp_path / "no" / "x.png"))
    assert rc == 2 and err.startswith("error: ") and len(err.splitlines()) == 1


def test_compare_says_what_b_saves(cli):
    rc, out, _ = cli("compare", "vsync", "timewarp", "--json", "--frames", "30")
    saved = json.loads(out)["saved_ms"]
    assert rc == 0
    assert saved["view first"] == pytest.approx(14.0, abs=0.01)
    assert saved["action all"] == pytest.approx(-16.0, abs=0.01)   # warping does not speed up actions
    rc, text, _ = cli("compare", "pipelined", "view-bypass", "--frames", "30")
    assert rc == 0 and "view-bypass" in text and "stage scanout" in text


def test_progress_bar_appears_on_stderr_after_a_second():
    times = iter([0.0, 0.4, 1.5, 2.0, 2.5])
    buf = io.StringIO()
    bar = _Progress(2, clock=lambda: next(times), console=Console(file=buf, force_terminal=True))
    bar.update(0.5)
    assert not bar.shown            # quick runs show nothing
    bar.update(0.9)
    assert bar.shown
    bar.next()
    bar.update(0.5)
    bar.close()
    assert "simulating" in buf.getvalue()


def test_budget_json_headset_is_null_without_a_headset(cli):
    rc, out, _ = cli("budget", "vsync", "--json", "--frames", "20")
    o = json.loads(out)
    assert rc == 0 and "headset" in o and o["headset"] is None


@pytest.mark.parametrize("argv", [(), ("budget",), ("timeline",), ("compare",), ("sweep",)])
def test_help_teaches_examples_names_units_and_where_the_keys_are(capsys, argv):
    from latency.cli import main
    with pytest.raises(SystemExit) as exit_:
        main([*argv, "--help"])
    text = capsys.readouterr().out
    assert exit_.value.code == 0
    prog = " ".join(("vr-latency", *argv))
    lines = text.split("examples:\n", 1)[1].split("\n\n", 1)[0].splitlines()
    # a long example goes on over lines ending in a backslash (every help fits 80 columns)
    examples = [x for i, x in enumerate(lines) if i == 0 or not lines[i - 1].endswith("\\")]
    assert examples and all(line.startswith(f"  {prog}") or line.startswith("  vr-latency ") for line in examples)
    if argv:
        assert all(line.startswith(f"  {prog}") for line in examples)
    for name in configs.names("pipelines") + configs.names("headsets"):
        assert name in text
    assert "--set display.refresh_hz=90" in text and "ms" in text and "docs/config.md" in text
