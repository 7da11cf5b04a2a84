"""End-to-end benchmark of ``vr-latency budget``: the command line as a user runs it, metrics and
JSON included, against bare simpy timeouts measured in the same run; and its peak memory.

Workloads (each a separate ``vr-latency`` process, timed from exec to exit, peak RSS from
``wait4``):

* one simulated hour of ``vr-latency budget timewarp --headset cv1 --set display.refresh_hz=90
  --json`` (324,000 refreshes, 129 measured lines): cost in bare simpy timeouts per simulated frame
  (the issue's goal: <= 25), i.e. (wall seconds x raw timeouts per second) / refreshes;
* the same at 1,000,000 refreshes: peak memory (goal: < 400 MB);
* ``--quick``: 32,400 and 100,000 refreshes instead;
* ``--against TREE``: the hour also run with the code of another checkout (say the commit before
  a change, ``git archive COMMIT | tar -x -C TREE``), alternating with this one, so before and
  after are measured in the same run against the same raw rate.

On a loaded machine the wall-clock raw rate swings several-fold within one run, so the cost is
also given in CPU seconds: the process's user + system time (``wait4``) times the raw rate per
CPU second measured between the runs; the load average is printed beside the figures.

Usage: ``.venv/bin/python bench/latency_budget.py [--quick] [--against TREE]``
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from latency_sim import raw_timeout_rate  # noqa: E402  (the one raw-rate measurement of bench/)

COMMAND = ["budget", "timewarp", "--headset", "cv1", "--set", "display.refresh_hz=90", "--json"]


def run(frames: int, tree: str | None = None) -> tuple[float, int, bytes, float]:
    """Wall seconds, peak RSS (bytes), stdout and CPU seconds (user + system) of one
    ``vr-latency`` process (``tree``: with the packages of that checkout first on the path, the
    same interpreter and dependencies)."""
    exe = str(Path(sys.executable).with_name("vr-latency"))
    argv = [exe, *COMMAND, "--frames", str(frames)]
    if tree is not None:
        exe = sys.executable
        argv = [exe, "-c", f"import sys; sys.path.insert(0, {str(Path(tree).resolve())!r}); "
                           "from latency.cli import main; sys.exit(main())", *argv[1:]]
    r, w = os.pipe()
    t0 = time.perf_counter()
    pid = os.fork()
    if pid == 0:                                   # the child: exec vr-latency, stdout to the pipe
        os.close(r)
        os.dup2(w, 1)
        os.execv(exe, argv)
    os.close(w)
    chunks = []
    while (data := os.read(r, 1 << 16)):
        chunks.append(data)
    os.close(r)
    _pid, status, usage = os.wait4(pid, 0)
    wall = time.perf_counter() - t0
    if os.waitstatus_to_exitcode(status) != 0:
        raise SystemExit(f"vr-latency exited with {os.waitstatus_to_exitcode(status)}")
    return wall, usage.ru_maxrss * 1024, b"".join(chunks), usage.ru_utime + usage.ru_stime


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--quick", action="store_true", help="a tenth of an hour, and 100,000 refreshes for memory")
    p.add_argument("--against", metavar="TREE", help="also run the hour with the code of this checkout, alternating")
    p.add_argument("--repeat", type=int, default=1, help="runs of the hour per tree (best reported)")
    p.add_argument("--no-memory", action="store_true", help="skip the 1,000,000-refresh memory run")
    args = p.parse_args(argv)
    hour = 32_400 if args.quick else 324_000
    big = 100_000 if args.quick else 1_000_000

    p_tree = args.against
    refreshes = hour + 12
    rates = [raw_timeout_rate()]
    cpu_rates = [raw_timeout_rate(clock=time.process_time)]
    walls: dict[str | None, list[float]] = {None: []}
    cpus: dict[str | None, list[float]] = {None: []}
    loads: list[float] = [os.getloadavg()[0]]
    if p_tree:
        walls[p_tree], cpus[p_tree] = [], []
    for _ in range(args.repeat):
        for tree in walls:
            wall, rss, out, cpu = run(hour, tree)
            walls[tree].append(wall)
            cpus[tree].append(cpu)
            rates.append(raw_timeout_rate())
            cpu_rates.append(raw_timeout_rate(clock=time.process_time))
            loads.append(os.getloadavg()[0])
    rate = sum(rates) / len(rates)
    cpu_rate = sum(cpu_rates) / len(cpu_rates)
    print(f"command: vr-latency {' '.join(COMMAND)} --frames {hour}")
    print(f"raw simpy:         {rate:10.0f} timeouts / wall s  (mean of {len(rates)}: {min(rates):.0f} – {max(rates):.0f}); "
          f"{cpu_rate:.0f} / CPU s ({min(cpu_rates):.0f} – {max(cpu_rates):.0f}); load average "
          f"{min(loads):.1f} – {max(loads):.1f} (1 min, at each run)")
    for tree, ws in walls.items():
        wall, cpu = min(ws), min(cpus[tree])
        cost, cpu_cost = wall * rate / refreshes, cpu * cpu_rate / refreshes
        name = "this tree" if tree is None else f"against {tree}"
        print(f"{name + ':':18} {refreshes / wall:10.0f} simulated frames / wall s  (best of {len(ws)}: {wall:.2f} s; "
              f"all {', '.join(f'{w:.2f}' for w in ws)}; CPU s {', '.join(f'{c:.2f}' for c in cpus[tree])})")
        print(f"{'':18} {cost:10.1f} bare timeouts per simulated frame, metrics and JSON included  "
              f"(goal <= 25: {'met' if cost <= 25 else 'NOT met'})")
        print(f"{'':18} {cpu_cost:10.1f} the same in CPU seconds (best CPU s x raw timeouts per CPU s)  "
              f"(goal <= 25: {'met' if cpu_cost <= 25 else 'NOT met'})")
    if p_tree:
        print(f"speed-up:          {min(walls[p_tree]) / min(walls[None]):10.2f}x wall, "
              f"{min(cpus[p_tree]) / min(cpus[None]):.2f}x CPU, this tree over {p_tree}")
    assert out.lstrip().startswith(b"{")
    if args.no_memory:
        return 0
    wall2, rss2, _, _ = run(big)
    print(f"memory:            {rss2 / 2**20:10.0f} MiB peak at {big:,} refreshes ({wall2:.1f} s)  "
          f"(goal < 400 MB: {'met' if rss2 < 400e6 else 'NOT met'})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
