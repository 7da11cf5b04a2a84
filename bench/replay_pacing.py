"""Replay pacing error: release time minus target time on the monotonic clock, for a 1 kHz
and a 100 Hz trace, with plain sleeping and with the default sleep-then-spin (200 µs).
Target: p99 under 1 ms on an idle machine. Also reports drift (error of the last quarter
of releases vs the first) and the CPU time the replay thread used.

    .venv/bin/python bench/replay_pacing.py [--quick] [--seconds S]
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from devices.replay import ReplaySource  # noqa: E402
from devices.trace_format import Trace, empty_rows  # noqa: E402


def trace(hz: int, seconds: float) -> Trace:
    n = int(hz * seconds)
    rows = empty_rows("imu", n)
    rows["t_ns"] = np.arange(n) * (1_000_000_000 // hz)
    rows["ay"] = 9.80665
    return Trace("imu", rows, {}, f"synthetic {hz} Hz")


def run(hz: int, seconds: float, spin_ns: int) -> dict:
    errs: list[int] = []
    src = ReplaySource(trace(hz, seconds), spin_ns=spin_ns, on_release=lambda tgt, act: errs.append(act - tgt))
    cpu0 = time.process_time()
    wall0 = time.perf_counter()
    n = sum(1 for _ in src)
    wall = time.perf_counter() - wall0
    cpu = time.process_time() - cpu0
    e = np.array(errs) / 1e6  # ms
    q = max(1, len(e) // 4)
    return {"n": n, "p50": np.percentile(e, 50), "p99": np.percentile(e, 99), "max": e.max(),
            "drift": float(np.median(e[-q:]) - np.median(e[:q])), "cpu": 100.0 * cpu / wall}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="2 s per case instead of 10 s")
    ap.add_argument("--seconds", type=float, help="trace length per case")
    ns = ap.parse_args()
    seconds = ns.seconds or (2.0 if ns.quick else 10.0)
    load = os.getloadavg()[0]
    print(f"{seconds:g} s per case; load average {load:.2f} on {os.cpu_count()} cores")
    print("| trace | wait | samples | p50 ms | p99 ms | max ms | drift ms | CPU % |")
    print("| --- | --- | ---: | ---: | ---: | ---: | ---: | ---: |")
    for hz in (1000, 100):
        for spin_ns, label in ((0, "sleep only"), (200_000, "sleep + 200 µs spin")):
            r = run(hz, seconds, spin_ns)
            print(f"| {hz} Hz | {label} | {r['n']} | {r['p50']:.3f} | {r['p99']:.3f} | {r['max']:.3f} "
                  f"| {r['drift']:+.3f} | {r['cpu']:.0f} |")


if __name__ == "__main__":
    main()
