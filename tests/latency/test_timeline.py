"""The ASCII timeline, drawn from the event log, against golden text checked by eye against the
article's diagrams (same lanes, same letters, same columns for the stages and the scanout)."""

from __future__ import annotations

from pathlib import Path

import pytest

GOLDEN = Path(__file__).parent / "golden"


@pytest.mark.parametrize("argv, golden", [
    (("vsync",), "vsync.txt"),
    (("pipelined",), "pipelined.txt"),
    (("timewarp",), "timewarp.txt"),
    (("continuous-warp",), "continuous-warp.txt"),
    (("afr", "--frames", "2"), "afr-2.txt"),
])
def test_timeline_matches_golden(cli, argv, golden):
    rc, out, err = cli("timeline", *argv)
    assert rc == 0, err
    assert out == (GOLDEN / golden).read_text()


@pytest.mark.parametrize("name, lane, text", [
    # lanes copied from the article's diagrams where the model's stage times match them exactly
    ("pipelined", "CPU1", "ISSSSSRRRRRR----|"),
    ("pipelined", "VID ", "                |                |VVVVVVVVVVVVVVVV|"),
    ("two-cpu", "CPU1", "ISSSSSSSS-------|"),
    ("two-cpu", "CPU2", "                |RRRRRRRRR-------|"),
    ("minimal-gpu-buffering", "GPU ", "                |-GGGGGGGGGG-----|"),
    ("view-bypass", "CPU2", "                |IRRRRRRRRR------|"),
    ("late-input-view-bypass", "CPU2", "                |----IRRRRRRRR---|"),
    ("timewarp", "GPU ", "                |-GGGGGGGGGG-----|"),
])
def test_timeline_lanes_follow_the_article(cli, name, lane, text):
    rc, out, _ = cli("timeline", name)
    lanes = {line[:4]: line[5:] for line in out.splitlines() if line[4:5] == ":"}
    assert lanes[lane] == text


@pytest.mark.parametrize("name, start, length", [
    ("vsync", 0, 18),          # I at column 0 to the first V: 16 ms + the vsync bar
    ("pipelined", 0, 35),
    ("timewarp", 31, 4),       # the warp's sample 2 ms before vsync
])
def test_latency_span_runs_from_the_sample_to_the_first_photon(cli, name, start, length):
    _rc, out, _ = cli("timeline", name)
    dots = out.splitlines()[-1][5:]
    assert len(dots) - len(dots.lstrip(" ")) == start
    assert dots.strip().split(" ")[0] == "." * length
