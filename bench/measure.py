"""Benchmark: ``vr-latency measure-video`` on a 60 s 240 fps 1080p video (goal: at least real
time, i.e. 240 frames decoded and analysed a second) and ``vr-latency measure-rig`` on a
one-hour recording at 1 kHz (goal: under 10 s). Both inputs are generated here, in a temporary
folder, with a known delay (checked in the output: the benchmark times a correct measurement).

Each command is run as a user runs it (a subprocess of the console script, start-up and the
model's figure included) and timed by wall clock; the load average is printed beside each figure
(the development machine is shared). Generation is not timed.

Usage: .venv/bin/python bench/measure.py [--video-seconds 60] [--rig-seconds 3600] [--only video|rig]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

DELAY_S = 0.0413


def _load() -> str:
    return "load average " + " ".join(f"{x:.2f}" for x in os.getloadavg())


def _moves(seconds: float, rng: np.random.Generator):
    from tests.latency.measure_synth import Moves

    return Moves.make(seconds, rng)


def make_video(path: str, seconds: float, fps: int = 240, size=(1920, 1080)) -> tuple[str, str, int]:
    """A video of a bright bar (rows 100-299) moving with the head and a display bar (rows 600-799)
    moving DELAY_S later, written as yuv420p planes straight into H.264 (ultrafast)."""
    import av

    rng = np.random.default_rng(1)
    moves = _moves(seconds, rng)
    w, h = size
    frames = int(seconds * fps)
    t = np.arange(frames) / fps
    xm = 800 + 8 * moves.angle(t)
    xd = 900 - 6 * moves.angle(t - DELAY_S)
    out = av.open(path, mode="w")
    st = out.add_stream("libx264", rate=fps)
    st.width, st.height, st.pix_fmt = w, h, "yuv420p"
    st.options = {"preset": "ultrafast", "crf": "18"}
    yuv = np.full((h * 3 // 2, w), 128, np.uint8)
    for k in range(frames):
        yuv[:h] = 16
        a, b = int(xm[k]), int(xd[k])
        yuv[100:300, a:a + 24] = 235
        yuv[100:300, a + 24] = 16 + int(219 * (xm[k] - a))       # the bar's sub-pixel edge
        yuv[600:800, b:b + 24] = 235
        yuv[600:800, b + 24] = 16 + int(219 * (xd[k] - b))
        for pkt in st.encode(av.VideoFrame.from_ndarray(yuv, format="yuv420p")):
            out.mux(pkt)
    for pkt in st.encode():
        out.mux(pkt)
    out.close()
    return "400,100,1200,200", "400,600,1200,200", frames


def make_rig(path: str, seconds: float) -> int:
    """A rig recording at 1 kHz (the tests' synthesis: turns every 0.8 s, 1.5-count photodiode
    noise), its 32-bit microsecond counter wrapping once an hour in."""
    from tests.latency.measure_synth import rig_lines

    rng = np.random.default_rng(2)
    lines = rig_lines(_moves(seconds, rng), seconds, DELAY_S, rng, start_us=(1 << 32) - 60_000_000, jitter_us=0)
    with open(path, "w") as f:
        f.write("# bench/measure.py: a synthetic rig\n")
        f.write("\n".join(lines) + "\n")
    return len(lines)


def _run(args: list[str]) -> tuple[float, dict]:
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    exe = Path(sys.executable).with_name("vr-latency")
    t0 = time.perf_counter()
    p = subprocess.run([str(exe), *args, "--json"], capture_output=True, text=True, env=env)
    wall = time.perf_counter() - t0
    if p.returncode != 0:
        raise SystemExit(f"failed: {' '.join(args)}: {p.stderr.strip()}")
    return wall, json.loads(p.stdout)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--video-seconds", type=float, default=60.0)
    ap.add_argument("--rig-seconds", type=float, default=3600.0)
    ap.add_argument("--only", choices=("video", "rig"))
    a = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        if a.only in (None, "video"):
            video = os.path.join(tmp, "bench.mp4")
            t0 = time.perf_counter()
            motion, display, frames = make_video(video, a.video_seconds)
            print(f"generated {frames} frames of 1920x1080 at 240 fps in {time.perf_counter() - t0:.0f} s "
                  f"({os.path.getsize(video) / 1e6:.1f} MB)", flush=True)
            print(f"  before: {_load()}", flush=True)
            wall, j = _run(["measure-video", video, "--motion", motion, "--display", display])
            fps = frames / wall
            print(f"measure-video: {frames} frames in {wall:.1f} s = {fps:.0f} frames/s = "
                  f"{fps / 240:.2f} x real time; {_load()}")
            print(f"  onset latency p50 {j['onset_latency_ms']['p50']} ms, xcorr {j['xcorr_latency_ms']} ms "
                  f"(truth {DELAY_S * 1e3} ms, one frame {j['camera_frame_ms']} ms), {j['events']} events", flush=True)
        if a.only in (None, "rig"):
            rec = os.path.join(tmp, "rig.csv")
            t0 = time.perf_counter()
            n = make_rig(rec, a.rig_seconds)
            print(f"generated {n} rig samples in {time.perf_counter() - t0:.0f} s "
                  f"({os.path.getsize(rec) / 1e6:.0f} MB)", flush=True)
            print(f"  before: {_load()}", flush=True)
            wall, j = _run(["measure-rig", rec])
            print(f"measure-rig: {j['samples']} samples ({j['samples'] / j['rate_hz'] / 3600:.2f} h) in {wall:.1f} s; "
                  f"{_load()}")
            print(f"  onset latency p50 {j['onset_latency_ms']['p50']} ms, xcorr {j['xcorr_latency_ms']} ms "
                  f"(truth {DELAY_S * 1e3} ms), {j['events']} events", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
