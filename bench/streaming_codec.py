"""Benchmark of the codec in the closed loop: ``vr-latency registration --render`` on a streamed
pipeline (H.264 through PyAV between the server's render and the client's warp) against the same
pipeline played locally and against the compositor alone, at 2 x 540 x 600, in one run.

``streaming/wifi6-alvr`` (Wi-Fi 6 as ALVR runs it, 30 Mbit/s) replays a fast turn of the shipped
head trace; ``--set stream.enabled=false`` plays the same file as a local pipeline (no server,
link or codec). Reported: displayed refreshes per wall second of each, the compositor alone on the
same context (bench/closed_loop.py's measure), the streamed loop's cost over each, and the
codec's own figures from the run's JSON (encode and decode ms per frame, PSNR).

Usage: ``.venv/bin/python bench/streaming_codec.py [--seconds S]`` (default 1 s of the trace).
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from closed_loop import TRACE, compositor_alone_s  # noqa: E402  (the one compositor-alone measure)

PIPELINE = "streaming/wifi6-alvr"
START_S = 38.0            # a fast head turn of the real trace


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=1.0, help="seconds of the trace replayed (default 1)")
    args = ap.parse_args()
    from latency.registration_render import Renderer

    runs = {}
    with tempfile.TemporaryDirectory() as tmp:
        r = Renderer(Path(tmp) / "out", eyes=2, video=False)
        try:
            for label, sets in (("local", ["stream.enabled=false"]), ("streamed", [])):
                t0 = time.perf_counter()
                res = r.replay(PIPELINE, TRACE, start_s=START_S, seconds=args.seconds, sets=sets)
                runs[label] = (time.perf_counter() - t0, res)
            run = r.runs[-1]
            comp_s = compositor_alone_s(r, run, runs["streamed"][1].refreshes)
        finally:
            r.close()
    d = run.display
    load = os.getloadavg()[0]
    print(f"codec in the closed loop: {PIPELINE}, {args.seconds:g} s of {TRACE.name} from {START_S:g} s, "
          f"2 x {d.width_px} x {d.height_px}, {os.cpu_count()} CPUs, Mesa llvmpipe, load {load:.1f}")
    n = runs["streamed"][1].refreshes
    print(f"  compositor alone  {n:>5} refreshes in {comp_s:7.2f} s: {n / comp_s:7.1f} refreshes/s")
    for label, (wall, res) in runs.items():
        e = res.image_error
        print(f"  closed loop, {label:<8} {res.refreshes:>5} refreshes in {wall:7.2f} s: {res.refreshes / wall:7.1f} "
              f"refreshes/s, {wall / comp_s:.2f}x the compositor alone; image error {e['mae_255']['mean']:.2f}/255")
    streamed, local = runs["streamed"][0], runs["local"][0]
    codec = runs["streamed"][1].image_error["codec"]
    print(f"  the codec's cost: streamed / local {streamed / local:.2f}x (same context, same run)")
    enc, dec, q = codec["encode_ms"], codec["decode_ms"], codec["psnr_db"]
    print(f"  codec: {codec['codec']}, {codec['frames']} frames of {codec['size_px'][0]} x {codec['size_px'][1]} "
          f"(the eye buffers) at {codec['bitrate_mbps_per_eye']:g} Mbit/s an eye")
    print(f"    encode {enc['p50']:.1f} ms p50, {enc['mean']:.1f} mean; decode {dec['p50']:.1f} ms p50, {dec['mean']:.1f} mean; "
          f"PSNR {q['p50']:.1f} dB p50, {q['p5']:.1f} p5")
    return 0


if __name__ == "__main__":
    sys.exit(main())
