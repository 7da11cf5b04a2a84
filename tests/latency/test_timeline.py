"""The ASCII timeline, drawn from the event log, against golden text checked by eye against the
article's diagrams (same lanes, same letters, same columns for the stages and the scanout)."""

from __future__ import annotations

import math
from fractions import Fraction
from pathlib import Path

import pytest

from latency.timeline import render_timeline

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


# -- a streamed pipeline's lanes, against the FrameRecord's own fields --------------------------

_MS = 1_000_000
#: each new lane of a streamed pipeline: its letter and the FrameRecord fields it spans
_STREAM_LANES = {"UP  ": ("U", "view_sent", "view_read"), "SRV ": ("C", "sc_start", "sc_end"),
                 "ENC ": ("E", "enc_start", "enc_end"), "NET ": ("N", "net_start", "net_end"),
                 "DEC ": ("D", "dec_start", "dec_end")}


def _vsync(hz: Fraction, n: int) -> int:
    """Vsync n in ns: floor(n * 1e9 / hz), exactly."""
    return n * 10**9 * hz.denominator // hz.numerator


def _expected_columns(hz: Fraction, n0: int, refreshes: int, a: int, b: int) -> set[int]:
    """Columns a stage [a, b) must be drawn in, by the rule of the timeline's docstring: one
    character per ms from each vsync, ceil(period_ms) characters and a bar per refresh; a
    character shows the stage when the stage covers its middle or lies wholly inside it."""
    cells = math.ceil(Fraction(1000) / hz)
    out = set()
    for n in range(n0, n0 + refreshes):
        v, v1 = _vsync(hz, n), _vsync(hz, n + 1)
        for i in range(cells):
            lo = v + i * _MS
            if lo >= v1:
                break
            hi = min(lo + _MS, v1)
            if a <= (lo + hi) // 2 < b or (lo <= a and b <= hi and a < hi):
                out.add((n - n0) * (cells + 1) + i)
    return out


def _stream_lanes(b, frames: int) -> tuple[dict[str, set[int]], dict[str, set[int]]]:
    """Draw ``frames`` frames of streamed budget ``b``: each new lane's letter columns as drawn,
    and as computed from the FrameRecords' fields and the vsync clock alone."""
    cfg = b.cfg
    hz = Fraction(cfg.display.refresh_hz)
    cells = math.ceil(Fraction(1000) / hz)
    first = int(b.frame[0, 0])
    fr = [b.log.frames[i] for i in range(first, first + frames)]
    # the diagram starts at the vsync at or before the earliest time it draws: here a CPU start or a
    # pose sent (the client warps, so the sensor sample of the first line is much later)
    t0 = min([f.cpu_start for f in fr] + [f.view_sent for f in fr])
    assert int((b.photon - b.view)[b.frame == first].min()) > t0
    n0 = max(n for n in range(0, t0 // _MS + 1) if _vsync(hz, n) <= t0)
    out = render_timeline(b, frames=frames)
    lanes = {line[:4]: line[5:] for line in out.splitlines() if line[4:5] == ":"}
    assert list(lanes) == ["UP  ", "CPU1", "GPU ", "SRV ", "ENC ", "NET ", "DEC ", "WARP", "VID "]
    drawn, want = {}, {}
    for name, (letter, a_name, b_name) in _STREAM_LANES.items():
        text = lanes[name]
        refreshes = len(text) // (cells + 1)
        assert [c for c, ch in enumerate(text) if ch == "|"] == [j * (cells + 1) + cells for j in range(refreshes)]
        assert set(text) <= {letter, "-", " ", "|"}, (name, text)
        drawn[name] = {c for c, ch in enumerate(text) if ch == letter}
        want[name] = set()
        for f in fr:
            want[name] |= _expected_columns(hz, n0, 20, getattr(f, a_name), getattr(f, b_name))   # 278 ms
        assert want[name], name          # every lane has something to check
    return drawn, want


@pytest.fixture(scope="module")
def streamed(run_budget):
    """wifi6-alvr with whole frames and with 4 slices, over a short run."""
    return {n: run_budget("streaming/wifi6-alvr", sets=[f"encoder.slices={n}"], frames=24) for n in (1, 4)}


@pytest.mark.parametrize("slices", [1, 4])
def test_streamed_lanes_lie_over_the_records_intervals(streamed, slices):
    b = streamed[slices]
    drawn, want = _stream_lanes(b, frames=2)
    for lane in _STREAM_LANES:
        assert drawn[lane] == want[lane], lane
    f = b.log.frames[int(b.frame[0, 0])]
    one, _ = _stream_lanes(b, frames=1)
    if slices == 1:         # whole frames: the link carries the frame after it is encoded
        assert f.enc_end <= f.net_start
        assert max(one["ENC "]) < min(one["NET "])
    else:                   # slices leave as they are encoded: the link starts before the encoder ends
        assert f.net_start < f.enc_end
        assert min(one["NET "]) < max(one["ENC "])


def test_streamed_lanes_move_with_their_record(streamed):
    """Negative control: the record shifted 2 ms later moves its letters on every new lane, so
    the check against the record's own times fails there, and passes against the shifted times."""
    b = streamed[4]
    f = b.log.frames[int(b.frame[0, 0])]
    before, want = _stream_lanes(b, frames=1)
    for lane in _STREAM_LANES:
        assert before[lane] == want[lane], lane
    names = [n for _l, a, e in _STREAM_LANES.values() for n in (a, e)]
    saved = {n: getattr(f, n) for n in names}
    try:
        for n in names:
            setattr(f, n, saved[n] + 2 * _MS)
        after, want_shifted = _stream_lanes(b, frames=1)
    finally:
        for n, v in saved.items():
            setattr(f, n, v)
    for lane in _STREAM_LANES:
        assert after[lane] == want_shifted[lane], lane
        assert after[lane] != want[lane], lane
    assert _stream_lanes(b, frames=1)[0] == before
