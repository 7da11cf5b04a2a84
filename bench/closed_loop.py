"""Benchmark of the closed loop (vr-latency registration) without rendering: one simulated hour.

The article's continuous warp on the CV1 headset (90 Hz, 1 kHz IMU, 16 scanline bands, 129
sampled lines) replays an hour of real head motion: the shipped MMSys'18 trace (272 s), played
forwards and backwards in turn (so the joins are continuous) until it lasts an hour. Reports,
measured in the same run:

* refreshes per wall second of the bare model (``Model.run``: the event log only);
* refreshes per wall second of the whole closed loop (``latency.registration``: the same model
  run, then the registration error of every sampled line of every refresh), and the ratio of
  their costs (the issue's target: at most 3x the bare model);
* the peak memory the analysis allocates (tracemalloc, started once the model has run; in a
  second, untimed run of up to ten minutes) over its first tenth and over the rest: the loop
  streams refresh chunks, so the two are the same size, set by the chunk (refreshes x lines x
  bands), not by the run's length.

With ``--render``: the same loop with the real compositor in it (``vr-latency registration
--render``) for the late time warp on the CV1 headset at 2 x 540 x 600, displayed refreshes per
second next to the compositor alone (per eye per refresh: the eye buffer's upload, as warpd
uploads each frame from shared memory, one warp and the read-back) on the same GL
context; the issue's target is at most 3x, the scene renders and the comparison included.

``--against TREE``: the hour (without the memory run) also run with the code of another checkout
(``git archive COMMIT latency warp devices configs | tar -x -C TREE``), each in its own process,
alternating with this tree, so before and after are timed in the same run; CPU seconds are
printed beside the wall times, and the load average beside every figure (a shared machine).

Usage: ``.venv/bin/python bench/closed_loop.py [--seconds S] [--render] [--against TREE]``
(default 3600 s; 2 s with --render).
"""

from __future__ import annotations

import argparse
import gc
import os
import sys
import time
import tracemalloc
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
if "--tree" in sys.argv:      # --against's child: that checkout's packages first (the data stays this tree's)
    sys.path.insert(0, str(Path(sys.argv[sys.argv.index("--tree") + 1]).resolve()))

from devices.readers import load_trace  # noqa: E402
from devices.trace_format import Trace, empty_rows  # noqa: E402
from latency import registration  # noqa: E402
from latency.config import load_pipeline  # noqa: E402
from latency.pipeline import Model  # noqa: E402
from latency.trace_input import TraceInput  # noqa: E402

TRACE = ROOT / "data" / "head" / "mmsys18-user1-quaternion.txt"
PIPELINE, HEADSET, SETS = "carmack/continuous-warp", "cv1", ["warp.bands=16"]


def hour_trace(seconds: float) -> Trace:
    """The real trace played forwards, backwards, forwards... until it covers ``seconds`` (+ 2 s)."""
    src = load_trace(TRACE)
    t = src.t_ns - src.t_ns[0]
    q = src.quaternions()
    span = int(t[-1])
    ts, qs, k = [], [], 0
    while k * span < (seconds + 2) * 1e9:
        if k % 2 == 0:
            ts.append(k * span + t[:-1])
            qs.append(q[:-1])
        else:
            ts.append(k * span + (span - t[::-1][:-1]))
            qs.append(q[::-1][:-1])
        k += 1
    rows = empty_rows("pose", sum(len(x) for x in ts))
    rows["t_ns"] = np.concatenate(ts)
    qq = np.concatenate(qs)
    rows["qx"], rows["qy"], rows["qz"], rows["qw"] = qq.T
    return Trace("pose", rows, {"source": f"{TRACE.name}, forwards and backwards"}, f"{TRACE.name} x{k}")


def compositor_alone_s(r, run, refreshes: int) -> float:
    """Wall seconds of the compositor alone for ``refreshes`` refreshes on the renderer ``r``'s
    context, at its last run's display and eye-buffer size: per eye per refresh, the eye
    buffer's upload (as warpd uploads each frame from shared memory), one warp and the read-back."""
    from devices.pose import Pose
    from warp.gpu import EyeTextures

    eye = r.scene.render(Pose(), run.src_fov, run.src_w, run.src_h, depth=False)
    src = EyeTextures(r.ctx, eye)
    t0 = time.perf_counter()
    for i in range(refreshes):
        for e in run.eyes:
            src.update(eye)
            a = Pose((0.0, np.sin(0.001 * i), 0.0, np.cos(0.001 * i)), tuple(e))
            b = Pose((0.0, np.sin(0.001 * i + 0.002), 0.0, np.cos(0.001 * i + 0.002)), tuple(e))
            run.comp.composite(src, a, b, age_ns=5_000_000, age_end_ns=20_000_000).read()
    took = time.perf_counter() - t0
    src.release()
    return took


def render_bench(seconds: float) -> int:
    """--render: the closed loop with the compositor in it at 2 x 540 x 600, against the compositor alone.

    In one run: the compositor alone, then the closed loop with the loop's default renders (no
    multisampling) and with 4x multisampled renders, each on its own GL context."""
    import tempfile

    from latency.registration_render import COMPARE_LINES, SAMPLES, Renderer

    start = 38.0              # a fast head turn of the real trace
    loops = []
    with tempfile.TemporaryDirectory() as tmp:
        for k, samples in enumerate((SAMPLES, 4)):
            r = Renderer(Path(tmp) / f"out{k}", eyes=2, video=False, samples=samples)
            try:
                t0 = time.perf_counter()
                res = r.replay("carmack/timewarp", TRACE, headset="cv1", predict="constant-velocity", start_s=start, seconds=seconds)
                loops.append((samples, time.perf_counter() - t0, res))
                run = r.runs[-1]
                n = res.refreshes
                if k == 0:
                    comp_s = compositor_alone_s(r, run, n)
                    d, first = run.display, run
            finally:
                r.close()
    print(f"closed loop --render: timewarp on cv1, constant-velocity prediction, {seconds:g} s of {TRACE.name} from {start:g} s, "
          f"2 x {d.width_px} x {d.height_px} (eye buffers {first.src_w} x {first.src_h}), {os.cpu_count()} CPUs, Mesa llvmpipe")
    print(f"  compositor alone      {n:>5} refreshes in {comp_s:7.2f} s: {n / comp_s:7.1f} refreshes/s (eye-buffer upload + warp + read-back, both eyes)")
    for samples, loop_s, res in loops:
        print(f"  closed loop, {samples}x MSAA  {res.refreshes:>5} refreshes in {loop_s:7.2f} s: {res.refreshes / loop_s:7.1f} refreshes/s, "
              f"ratio {loop_s / comp_s:.2f}x the compositor alone (target <= 3x); image error mae "
              f"{res.image_error['mae_255']['mean']:.2f}/255, PSNR {res.image_error['psnr_db']['mean']:.1f} dB")
    print(f"  (closed loop: model, app frames once each, warps, truth at the middle {COMPARE_LINES} lines of each of "
          f"{len(first.truth_bands)} bands, comparison; {'0x MSAA is the default' if SAMPLES == 0 else ''})")
    return 0


def load() -> str:
    return f"load average {os.getloadavg()[0]:.1f}"


def against(tree: str, seconds: float, repeat: int) -> int:
    """--against: this bench without the memory run, in child processes alternating between
    ``tree`` and this checkout; the best of each, and the speed-up."""
    import subprocess

    runs: dict[str, list[tuple[float, ...]]] = {tree: [], "this tree": []}
    for _ in range(repeat):
        for name in runs:
            argv = [sys.executable, __file__, "--seconds", str(seconds), "--no-memory"]
            if name == tree:
                argv += ["--tree", tree]
            out = subprocess.run(argv, capture_output=True, text=True, check=True).stdout
            print(f"--- {name}:\n{out}", end="", flush=True)
            runs[name].append(tuple(float(x) for x in out.rsplit("RESULT", 1)[1].split()))
    print(f"best of {repeat} ({load()} at the end):")
    best = {name: min(r, key=lambda x: x[1]) for name, r in runs.items()}
    for name, (bare_s, loop_s, bare_cpu, loop_cpu) in best.items():
        print(f"  {name + ':':12} closed loop {loop_s:7.2f} s wall ({loop_cpu:6.2f} s CPU), bare model {bare_s:7.2f} s wall "
              f"({bare_cpu:6.2f} s CPU)" + (f"; goal under 60 s: {'met' if loop_s < 60 else 'NOT met'}" if seconds >= 3600 else ""))
    (b0, l0, bc0, lc0), (b1, l1, bc1, lc1) = best[tree], best["this tree"]
    print(f"  speed-up:    closed loop {l0 / l1:.2f}x wall, {lc0 / lc1:.2f}x CPU; bare model {b0 / b1:.2f}x wall, {bc0 / bc1:.2f}x CPU")
    return 0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=float, default=None, help="simulated seconds (default one hour; --render: 2 s)")
    ap.add_argument("--render", action="store_true", help="benchmark --render (the compositor in the loop) instead")
    ap.add_argument("--against", metavar="TREE", help="also time the hour with the code of this checkout, alternating")
    ap.add_argument("--repeat", type=int, default=1, help="with --against: runs per tree (best reported)")
    ap.add_argument("--no-memory", action="store_true", help="skip the memory run")
    ap.add_argument("--tree", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.render:
        return render_bench(args.seconds or 2.0)
    args.seconds = args.seconds or 3600.0
    if args.against:
        return against(args.against, args.seconds, args.repeat)
    ti = TraceInput(hour_trace(args.seconds))
    # the bare model: the same config and refresh count the closed loop runs
    probe = registration(PIPELINE, ti, headset=HEADSET, sets=SETS, seconds=1.0)
    frames = int(args.seconds * float(probe.cfg.display.refresh_hz))
    cfg = load_pipeline(PIPELINE, headset=HEADSET, sets=SETS, frames=frames)
    t0, c0 = time.perf_counter(), time.process_time()
    Model(cfg).run()
    bare_s, bare_cpu = time.perf_counter() - t0, time.process_time() - c0
    bare_load = load()
    del cfg
    gc.collect()          # the bare run's model (simpy processes hold cycles) goes before the timed loop starts

    model_end = []

    def note(fraction: float) -> None:    # the model's run reports 1.0 as it ends
        if fraction >= 1.0:
            model_end.append(time.perf_counter())

    t0, c0 = time.perf_counter(), time.process_time()
    r = registration(PIPELINE, ti, headset=HEADSET, sets=SETS, seconds=args.seconds, progress=note)
    loop_s, loop_cpu = time.perf_counter() - t0, time.process_time() - c0
    model_s = model_end[0] - t0
    loop_load = load()
    n = r.refreshes
    print(f"closed loop: {r.pipeline} on {HEADSET}, {r.cfg.warp.bands} bands, {len(r.positions)} sampled lines, "
          f"{args.seconds:g} s of {ti.path} ({os.cpu_count()} CPUs, shared)")
    print(f"  bare model      {frames:>9,} refreshes in {bare_s:7.2f} s: {frames / bare_s:9,.0f} refreshes/s "
          f"({bare_cpu:.2f} s CPU; {bare_load})")
    print(f"  closed loop     {n:>9,} refreshes in {loop_s:7.2f} s: {n / loop_s:9,.0f} refreshes/s "
          f"(model + registration of {n * len(r.positions):,} line-refreshes; {loop_cpu:.2f} s CPU; {loop_load})")
    print(f"    of which      config + model run {model_s:7.2f} s, then the analysis {loop_s - model_s:7.2f} s "
          f"({(loop_s - model_s) / n * 1e6:.1f} us per refresh)")
    ratio = (loop_s / n) / (bare_s / frames)
    print(f"  cost ratio      {ratio:.2f}x the bare model per refresh (target <= 3x)")
    print(f"  registration error, all lines: p50 {r.error_deg['all']['p50']:.4f} deg, p99 {r.error_deg['all']['p99']:.4f} deg")
    if args.no_memory:
        print(f"RESULT {bare_s} {loop_s} {bare_cpu} {loop_cpu}")
        return 0

    # memory, in a second run (tracemalloc slows numpy down, so it is not on during the timing)
    marks: dict[str, int] = {}
    count = [0]
    tenth = [1]

    def watch(loop, chunk):
        if count[0] == 0:
            tracemalloc.start()
            tenth[0] = max(1, -(-loop.refreshes // len(chunk.shown.refresh)) // 10)
        count[0] += 1
        if count[0] == tenth[0]:
            marks["first tenth"] = tracemalloc.get_traced_memory()[1]
            tracemalloc.reset_peak()

    mem_s = min(args.seconds, 600.0)
    registration(PIPELINE, ti, headset=HEADSET, sets=SETS, seconds=mem_s, on_chunk=watch)
    marks["rest"] = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    print(f"  analysis memory peak ({mem_s:g} s run, tracemalloc): first tenth {marks.get('first tenth', 0) / 2**20:.1f} MiB, "
          f"the other nine tenths {marks['rest'] / 2**20:.1f} MiB (bounded by the chunk, not the run)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
