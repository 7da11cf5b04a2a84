"""Benchmark: what a streamed pipeline costs the model against the same game played locally.

``run_budget`` of ``streaming/cloud-15ms`` (server, encoder, link with loss, decoder, the
client's compositor and the ALVR statistics) against the same file with
``--set stream.enabled=false`` (the game alone, no warp), alternating in one process, so the
ratio is measured against the same machine state. Prints wall seconds, refreshes per second,
the ratio and the load average beside them.

Usage: ``.venv/bin/python bench/streaming_budget.py [--frames N] [--rounds R]``
"""

from __future__ import annotations

import argparse
import os
import time

from latency.config import load_pipeline
from latency.metrics import run_budget


def timed(name: str, sets: list[str], frames: int) -> float:
    cfg = load_pipeline(name, sets=sets, frames=frames)
    t0 = time.perf_counter()
    run_budget(cfg)
    return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=20_000)
    ap.add_argument("--rounds", type=int, default=3)
    a = ap.parse_args()
    name = "streaming/cloud-15ms"
    local, streamed = [], []
    for _ in range(a.rounds):
        local.append(timed(name, ["stream.enabled=false"], a.frames))
        streamed.append(timed(name, [], a.frames))
    lo, st = min(local), min(streamed)
    print(f"{name}, {a.frames} refreshes, best of {a.rounds} (load average {os.getloadavg()[0]:.2f}):")
    print(f"  local (stream.enabled=false): {lo:.2f} s, {a.frames / lo:,.0f} refreshes/s")
    print(f"  streamed:                     {st:.2f} s, {a.frames / st:,.0f} refreshes/s")
    print(f"  streamed / local:             {st / lo:.2f}")


if __name__ == "__main__":
    main()
