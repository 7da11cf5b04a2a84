"""Plain-text tables: fitted to a terminal with names whole and a left-out column named, whole
and unpadded in a pipe (latency/textable.py), and the commands that print them."""

from __future__ import annotations

import pytest

from latency.textable import output_width, render, wrap

HEADER = ["pipeline", "article diagram", "view\nfirst–last", "match"]
ROWS = [["late-input-view-bypass", "Late frame input sampled view bypass", "12.0–28.0", "yes"],
        ["vsync", "Ample performance, vsync", "16.0–32.0", "yes"]]


def test_a_pipe_gets_the_whole_table_unpadded():
    title, note = "a title that is long " * 6, "a note " * 20
    text = render(title, HEADER, ROWS, notes=[note])
    lines = text.splitlines()
    assert lines[0] == title.rstrip()                         # one line, not wrapped
    assert all(line == line.rstrip() for line in lines)
    assert any("Late frame input sampled view bypass" in line for line in lines)
    assert lines[-1] == note.rstrip()


def test_a_terminal_gets_the_width_names_whole_and_what_was_left_out():
    text = render("title", HEADER, ROWS, width=50, text_columns=2, optional=(1,), what={1: "the diagram names"})
    lines = text.splitlines()
    assert max(len(x) for x in lines) <= 50
    assert "Late frame" not in text and "left out to fit 50 columns: the diagram names" in " ".join(lines)
    assert any(line.startswith("late-input-view-bypass  ") for line in lines)      # the name whole
    # figures right-aligned in their column: both ranges end at the same column
    ends = {line.index("yes") for line in lines if line.endswith("yes")}
    assert len(ends) == 1


def test_wide_enough_keeps_every_column_and_names_nothing():
    text = render("title", HEADER, ROWS, width=120, optional=(1,))
    assert "Late frame input sampled view bypass" in text and "left out" not in text


def test_a_table_that_cannot_fit_is_printed_whole_not_folded():
    """Negative control of the width check: nothing optional, so the lines pass the width, but no
    cell is cut."""
    text = render("t", HEADER, ROWS, width=30)
    assert max(len(x) for x in text.splitlines()) > 30
    assert "Late frame input sampled view bypass" in text and "late-input-view-bypass" in text


def test_wrap_breaks_between_words_never_in_a_name():
    lines = wrap("minimal-gpu-buffering and late-input-view-bypass " * 4, 30)
    assert all(len(x) <= 30 or " " not in x.strip() for x in lines)
    words = " ".join(lines).split()
    assert "minimal-gpu-buffering" in words and "late-input-view-bypass" in words
    assert wrap("one line", None) == ["one line"]


def test_output_width_is_the_terminal_or_columns_else_none(monkeypatch):
    import io
    monkeypatch.delenv("COLUMNS", raising=False)
    assert output_width(io.StringIO()) is None
    monkeypatch.setenv("COLUMNS", "80")
    assert output_width(io.StringIO()) == 80


@pytest.mark.parametrize("argv", [("budget", "--frames", "30"), ("budget", "timewarp", "--headset", "dk2", "--frames", "30"),
                                  ("compare", "vsync", "timewarp", "--frames", "30"), ("budget", "--explain"),
                                  ("timeline", "late-input-view-bypass")])
def test_commands_fit_80_columns_and_a_pipe_gets_whole_lines(cli, monkeypatch, argv):
    monkeypatch.setenv("COLUMNS", "80")
    rc, out, err = cli(*argv)
    assert rc == 0, err
    assert max(len(x) for x in out.splitlines()) <= 80
    monkeypatch.delenv("COLUMNS")
    rc, piped, err = cli(*argv)
    assert rc == 0 and all(line == line.rstrip() for line in piped.splitlines())
    if argv == ("budget", "--frames", "30"):
        assert "left out to fit 80 columns: the article's diagram names" in out.replace("\n  ", " ")
        assert "Late frame input sampled view bypass" in piped and "left out" not in piped
        for name in ("minimal-gpu-buffering", "late-input-view-bypass", "late-frame-scheduling"):
            assert any(line.startswith(name + " ") for line in out.splitlines())


def test_sweep_best_points_keep_the_swept_keys_at_80_columns():
    from latency.report import sweep_table

    rows = [{"pipeline": "carmack/late-frame-scheduling", "headset": "cv1", "display.refresh_hz": 90 + i,
             "gpu.draw_ms": 2.0 + i, "view_latency_ms.all.mean": 10.0 + i, "view_latency_ms.all.p99": 12.0,
             "action_latency_ms.all.mean": 30.0, "content_age_ms.all.mean": 28.0} for i in range(6)]
    text = sweep_table(rows, ["display.refresh_hz", "gpu.draw_ms"], width=80)
    lines = text.splitlines()
    assert max(len(x) for x in lines) <= 80
    header = next(line for line in lines if line.startswith("pipeline"))
    assert "display.refresh_hz" in header and "gpu.draw_ms" in header and "view" in header
    assert "left out to fit 80 columns: content age, action latency, view p99" in text.replace("\n  ", " ")
    assert "the Parquet file has every figure" in text.replace("\n  ", " ")
    assert all(h in sweep_table(rows, ["display.refresh_hz", "gpu.draw_ms"]) for h in ("action", "age", "view p99"))