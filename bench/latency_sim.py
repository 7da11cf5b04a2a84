"""Benchmark of the latency model: simulated frames per wall second, next to simpy's raw timeout rate.

One simulated hour (``--quick``: one minute) of a 90 Hz pipeline (the article's late-scheduled
time warp on the CV1 headset: 1 kHz IMU over 1 kHz HID polling, OS delay 0-1 ms) with jittered
stage times (normal simulation, render and GPU times, a lognormal warp). Reports:

* simulated frames (refreshes) per wall second of the model alone, and with the metrics;
* the raw rate of bare ``env.timeout`` events in a trivial simpy process, measured in this run;
* their ratio: how many bare timeouts the model costs per frame (the issue's budget: <= ~25),
  and the simpy events the model really schedules per frame (counted in a short extra run);
* the objects the cyclic garbage collector finds after the run (the model pauses it): a constant
  few hundred from loading, the same for a minute or an hour, so nothing piles up per frame.

Usage: ``.venv/bin/python bench/latency_sim.py [--quick] [--seconds S]``
"""

from __future__ import annotations

import argparse
import gc
import sys
import time

import simpy

from latency.config import load_pipeline
from latency.metrics import measure
from latency.pipeline import Model

SETS = [
    'cpu.simulation_ms={dist="normal", mean_ms=3.5, sd_ms=0.4}',
    'cpu.render_ms={dist="normal", mean_ms=4.0, sd_ms=0.5}',
    'gpu.draw_ms={dist="normal", mean_ms=5.0, sd_ms=0.8}',
    'warp.duration_ms={dist="lognormal", median_ms=0.6, sigma=0.2}',
    "report.lines=9",
]


def raw_timeout_rate(n: int = 500_000, clock=time.perf_counter) -> float:
    """Bare simpy timeouts per wall second (one process, ``n`` timeouts); per CPU second with
    ``clock=time.process_time``."""
    env = simpy.Environment()

    def ticker(env: simpy.Environment):
        for _ in range(n):
            yield env.timeout(1)

    env.process(ticker(env))
    t = clock()
    env.run()
    return n / (clock() - t)


def events_per_frame(seconds: float = 10.0) -> float:
    """simpy events the model schedules per refresh (counted by wrapping ``schedule``)."""
    frames = int(seconds * 90)
    cfg = load_pipeline("carmack/timewarp", headset="cv1", sets=SETS, frames=frames, seed=2)
    model = Model(cfg)
    count = 0
    schedule = model.env.schedule

    def counting(*args, **kw):
        nonlocal count
        count += 1
        return schedule(*args, **kw)

    model.env.schedule = counting  # type: ignore[method-assign]
    model.run()
    return count / (frames + cfg.warmup_frames)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--quick", action="store_true", help="one simulated minute instead of an hour")
    p.add_argument("--seconds", type=float, help="simulated seconds (overrides --quick)")
    p.add_argument("--seed", type=int, default=1)
    args = p.parse_args(argv)
    seconds = args.seconds or (60.0 if args.quick else 3600.0)
    frames = int(round(seconds * 90))

    rate_before = raw_timeout_rate()
    cfg = load_pipeline("carmack/timewarp", headset="cv1", sets=SETS, frames=frames, seed=args.seed)
    t0 = time.perf_counter()
    model = Model(cfg)
    tb = time.perf_counter()
    log = model.run()
    t1 = time.perf_counter()
    budget = measure(cfg, log)
    t2 = time.perf_counter()
    garbage = gc.collect()      # the model runs with the cyclic collector paused: did it leak cycles?
    rate_after = raw_timeout_rate()
    per_frame = events_per_frame()

    refreshes = frames + cfg.warmup_frames
    sim_fps = refreshes / (t1 - t0)
    all_fps = refreshes / (t2 - t0)
    timeout_rate = (rate_before + rate_after) / 2
    v = budget.summary(budget.view)
    print(f"simulated: {seconds:g} s at 90 Hz = {refreshes} refreshes, {len(log.frames)} frames rendered, "
          f"{len(log.warps)} warps, {budget.frames_repeated} repeated, {budget.warps_missed} warps missed")
    print(f"view latency first/last line mean: {v['first']['mean']:.2f} / {v['last']['mean']:.2f} ms, p99 {v['all']['p99']:.2f} ms")
    print(f"model:            {sim_fps:10.0f} simulated frames / wall s  ({t1 - t0:.2f} s, of which "
          f"{tb - t0:.2f} s drawing the sensor's jittered sample times)")
    print(f"model + metrics:  {all_fps:10.0f} simulated frames / wall s  ({t2 - t0:.2f} s)")
    print(f"raw simpy:        {timeout_rate:10.0f} timeouts / wall s  (before {rate_before:.0f}, after {rate_after:.0f})")
    print(f"cost:             {timeout_rate / sim_fps:10.1f} bare timeouts per simulated frame  (target <= 25)")
    print(f"events scheduled: {per_frame:10.1f} simpy events per simulated frame")
    print(f"cyclic garbage:   {garbage:10d} objects left for the collector after the run")
    print(f"target 50000 frames/s: {'met' if sim_fps >= 50_000 else 'NOT met'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
