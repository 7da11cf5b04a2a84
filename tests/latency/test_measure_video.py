"""vr-latency measure-video on videos the tests render from a known delay: a moving marker and a
display (a second marker, or a patch whose brightness follows the motion) filmed at 120 and
240 fps with exposure and a rolling shutter; the delay recovered within one camera frame; the
negative control; bad input."""

from __future__ import annotations

import json

import numpy as np
import pytest

from latency.onsets import align
from latency.video import parse_region, read_video
from tests.latency.measure_synth import Moves, render_video

DELAY_S = 0.0437
KEYS = {"fps", "frames", "events", "onset_latency_ms", "xcorr_latency_ms", "camera_frame_ms", "model",
        "model_difference_ms"}
SIZE = (128, 96)


@pytest.fixture(scope="module")
def videos(tmp_path_factory):
    d = tmp_path_factory.mktemp("video")
    rng = np.random.default_rng(11)
    moves = Moves.make(6.0, rng, amp_deg=12.0, every_s=0.7)
    out = {}
    for fps, kind in ((120, "marker"), (240, "marker"), (240, "brightness")):
        path = str(d / f"{kind}-{fps}.mp4")
        regions = render_video(path, moves, fps=fps, seconds=6.0, delay_s=DELAY_S, size=SIZE, readout_s=0.8 / fps,
                               kind=kind, subsamples=4, phase_s=0.3 / fps)
        out[(fps, kind)] = (path, regions)
    return moves, out


@pytest.mark.parametrize("fps, kind", [(120, "marker"), (240, "marker"), (240, "brightness")])
def test_recovers_the_delay_within_one_camera_frame(videos, cli, fps, kind):
    moves, vids = videos
    path, r = vids[(fps, kind)]
    readout_ms = 0.8 / fps * 1e3
    rc, out, err = cli("measure-video", path, "--motion", r["motion"], "--display", r["display"], "--json",
                       "--display-kind", kind, "--readout-ms", f"{readout_ms:.6f}")
    assert rc == 0, err
    j = json.loads(out)
    assert set(j) == KEYS and set(j["onset_latency_ms"]) == {"p50", "mean", "std", "min", "max"}
    frame_ms = 1e3 / fps
    assert j["fps"] == pytest.approx(fps) and j["camera_frame_ms"] == pytest.approx(frame_ms, abs=1e-3)
    assert j["frames"] == int(6.0 * fps)
    assert j["events"] == moves.starts_s.size
    for key in ("p50", "mean", "min", "max"):
        assert abs(j["onset_latency_ms"][key] - DELAY_S * 1e3) < frame_ms, (key, j)
    assert abs(j["xcorr_latency_ms"] - DELAY_S * 1e3) < frame_ms
    assert j["model"]["pipeline"] == "warpd"


def test_text_output_fits_80_columns_and_names_the_camera_frame(videos, cli, tmp_path):
    _moves, vids = videos
    path, r = vids[(240, "marker")]
    png = tmp_path / "v.png"
    rc, out, err = cli("measure-video", path, "--motion", r["motion"], "--display", r["display"], "--plot", str(png))
    assert rc == 0, err
    assert "one camera frame is 4.17 ms" in out and "model: warpd" in out
    assert max(len(line) for line in out.splitlines()) <= 80
    assert png.read_bytes()[:4] == b"\x89PNG"


def test_negative_control_speed_threshold_against_level_threshold_is_biased(videos):
    """The marker's speed crossing a threshold against the display's position crossing one: not
    like with like, off by several camera frames; the same video read like with like is not."""
    _moves, vids = videos
    path, r = vids[(240, "marker")]
    sig = read_video(path, parse_region(r["motion"], "m"), parse_region(r["display"], "d"))
    t = sig.t_ns
    speed = np.abs(np.gradient(sig.motion, t * 1e-9))
    level = np.abs(sig.display - np.median(sig.display[:30]))
    naive = []
    i = 0
    while True:
        fast = np.flatnonzero(speed[i:] > 30.0)           # px/s
        if fast.size == 0:
            break
        m = i + int(fast[0])
        rest = np.median(sig.display[max(0, m - 10):m])
        d = m + int(np.flatnonzero(np.abs(sig.display[m:] - rest) > 0.1 * np.ptp(level))[0])
        naive.append((t[d] - t[m]) / 1e6)
        i = m + int(0.5 * sig.fps)
    frame_ms = 1e3 / sig.fps
    good = align(t, sig.motion, sig.display)
    assert abs(np.median(good.latencies_ns) / 1e6 - DELAY_S * 1e3) < frame_ms
    assert np.median(naive) - DELAY_S * 1e3 > 3 * frame_ms


def test_no_movement(tmp_path, cli):
    still = Moves(np.zeros(0), np.zeros(0), 0.2)
    path = str(tmp_path / "still.mp4")
    r = render_video(path, still, fps=120, seconds=1.0, delay_s=0.0, size=SIZE, subsamples=1)
    rc, out, err = cli("measure-video", path, "--motion", r["motion"], "--display", r["display"])
    assert rc == 2 and out == "" and err.count("\n") == 1 and "no movement" in err


@pytest.mark.parametrize("region, what", [("0,0,129,40", "outside the 128x96 frame"), ("0,90,10,7", "outside"),
                                          ("1,2,3", "expected X,Y,W,H"), ("0,0,0,5", "W, H >= 1")])
def test_region_outside_the_frame(videos, cli, region, what):
    _moves, vids = videos
    path, r = vids[(120, "marker")]
    rc, out, err = cli("measure-video", path, "--motion", region, "--display", r["display"])
    assert rc == 2 and err.count("\n") == 1 and what in err and err.startswith("error: --motion")


def test_not_a_video(tmp_path, cli):
    p = tmp_path / "clip.mp4"
    p.write_bytes(b"this is not a video\n" * 100)
    rc, out, err = cli("measure-video", str(p), "--motion", "0,0,10,10", "--display", "0,10,10,10")
    assert rc == 2 and err.count("\n") == 1 and err.startswith(f"error: {p}: not a video")
    rc, out, err = cli("measure-video", str(tmp_path / "missing.mp4"), "--motion", "0,0,10,10", "--display", "0,10,10,10")
    assert rc == 2 and "no such file" in err


def test_a_marker_that_is_never_seen(videos, cli):
    _moves, vids = videos
    path, r = vids[(120, "marker")]
    rc, _out, err = cli("measure-video", path, "--motion", r["motion"], "--display", r["display"], "--level", "250")
    assert rc == 2 and err.count("\n") == 1 and "no marker brighter" in err
