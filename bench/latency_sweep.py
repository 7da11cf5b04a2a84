"""Benchmark of ``vr-latency sweep`` on Dask distributed: a 1,000-point sweep on a local cluster of
one and of two worker processes, against the same points run in this process without Dask.

Reports, all measured in this one run (the machine is shared, so ratios are what to read):

* the in-process time per point (the work itself);
* wall time of the sweep on 1 and on 2 workers (cluster started beforehand, Parquet written);
* the speed-up of 2 workers over 1 (the issue's goal: >= 1.7x on this machine);
* Dask's overhead per point: (1-worker wall - in-process total) / points;
* the 1-minute load average before and after each timed part: the machine is shared, and with
  other jobs on both cores a second worker only adds contention (the ratio then says more about
  the load than about the sweep).

Usage: ``.venv/bin/python bench/latency_sweep.py [--points N] [--frames F]``
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
import tempfile
import time
from pathlib import Path


def spec_text(points: int, frames: int) -> str:
    draws = max(1, points // 20)
    return (f'pipelines = ["carmack/vsync", "carmack/timewarp"]\nframes = {frames}\nseed = 1\n[grid]\n'
            f'"display.refresh_hz" = [60, 65, 70, 75, 80, 85, 90, 100, 110, 120]\n'
            f'"gpu.draw_ms" = {{ from = 1.0, to = {1.0 + 0.1 * (draws - 1):.1f}, step = 0.1 }}\n')


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--points", type=int, default=1000)
    p.add_argument("--frames", type=int, default=120, help="measured refreshes per point")
    args = p.parse_args(argv)

    import dask
    from distributed import LocalCluster

    from latency.sweep import load_spec, run_point, run_sweep

    logging.getLogger("distributed").setLevel(logging.ERROR)
    with tempfile.TemporaryDirectory() as d:
        spec_path = Path(d) / "bench.toml"
        spec_path.write_text(spec_text(args.points, args.frames))
        spec = load_spec(str(spec_path))
        n = len(spec.points)
        loads = {}
        load0 = os.getloadavg()[0]
        t0 = time.perf_counter()
        for pt in spec.points:
            run_point(pt)
        serial = time.perf_counter() - t0
        loads["in process"] = (load0, os.getloadavg()[0])
        walls = {}
        outs = {}
        for workers in (1, 2):
            t0 = time.perf_counter()
            with dask.config.set({"distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_": 64 * 2**20}):
                cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,   # as run_sweep's own
                                       dashboard_address="127.0.0.1:0", host="127.0.0.1", silence_logs=logging.ERROR)
            start = time.perf_counter() - t0
            try:
                out = Path(d) / f"w{workers}.parquet"
                load0 = os.getloadavg()[0]
                t0 = time.perf_counter()
                run_sweep(spec, str(out), scheduler=cluster.scheduler_address)
                walls[workers] = time.perf_counter() - t0
                loads[f"{workers} worker{'s' if workers > 1 else ''}"] = (load0, os.getloadavg()[0])
                outs[workers] = out.read_bytes()
            finally:
                cluster.close()
            print(f"{workers} worker{'s' if workers > 1 else ''}:   {walls[workers]:8.2f} s for {n} points "
                  f"({n / walls[workers]:6.1f} points/s; cluster start {start:.1f} s, not counted)")
        speedup = walls[1] / walls[2]
        print(f"in process: {serial:8.2f} s for {n} points ({1000 * serial / n:.1f} ms a point, {args.frames} refreshes each)")
        print(f"speed-up:   {speedup:8.2f}x with 2 workers over 1  (goal >= 1.7x: {'met' if speedup >= 1.7 else 'NOT met'}; "
              f"{os.cpu_count()} cores, shared; load average {loads['2 workers'][0]:.1f} when the 2-worker run began)")
        print(f"overhead:   {1000 * (walls[1] - serial) / n:8.2f} ms a point on 1 worker (Dask scheduling, transfer, "
              "Parquet) over the in-process run")
        print(f"same bytes from 1 and 2 workers: {outs[1] == outs[2]}")
        print("load average (1 min, before -> after): "
              + "; ".join(f"{k} {a:.1f} -> {b:.1f}" for k, (a, b) in loads.items())
              + f"  ({os.cpu_count()} cores; above ~{os.cpu_count() - 1} other jobs share the cores the workers need)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
