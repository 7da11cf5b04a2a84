"""Benchmark of ``warpd serve`` against the Goals of issue 13, run as a user runs it: each run is
``warpd serve --headset dk2 --set display.width_px=W --set display.height_px=H --realtime
--frames N --stats-out ...`` and ``warpd demo-client ... --json`` in another process.

Runs (``--runs``, default all, in this order):

* ``full_rate``: 120 x 135, the demo client rendering at full rate (goal: 0 missed in 10,000);
* ``stalling``: 120 x 135, the demo client stalling 50 ms every 100 frames (goal: 0 missed);
* ``render4``: 120 x 135, ``--scene none --render-ms 4``: frames whose only cost is time
  (goal: 0 missed);
* ``readme``: the README's 240 x 270 with the demo client (goal: at most 0.5 % missed, each
  with its cause, where the daemon reports ``miss_causes``);
* ``cv1``: 240 x 270 on a Rift CV1 (``--headset cv1``, 90 Hz) with the demo client: the model's
  second comparison.

For each: missed, wake-up jitter p99 (goal <= 0.5 ms), the pose's age at the warp p99 (goal <=
1.2 ms: one period of the 1 kHz synthetic tracker + 0.2 ms), pose-to-first-photon mean against
the compositor budget's mean + margin + the panel's fixed delay (goal: within 1 ms), the demo
client's own ``wake_to_display_ms`` and ``work_ms``, and the load average before and after (this
machine is shared: say so). ``--pose-source thread`` runs the tracker on a thread of the daemon
instead of its own process (warp.daemon.trackers.IN_PROCESS), for a before/after in one sitting.
The model against the daemon, as a user runs it: ``vr-latency budget configs/pipelines/warpd.toml
[--headset cv1] --set display.width_px=W --set display.height_px=H --set
warp.duration_ms.csv=RUN.csv --json`` on the full-rate run's (DK2, 120 x 135) and the cv1 run's
own CSV, its view latency mean beside the daemon's pose-to-photon mean (goal: within 1 ms).

    .venv/bin/python bench/warpd_daemon.py --json                         # 10,000 refreshes a run
    .venv/bin/python bench/warpd_daemon.py --refreshes 600 --runs full_rate   # a quick look
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
MARGIN_MS = 1.0            # warpd serve's default pacer margin (ServeOptions.margin_ns)
RUNS = {      # name: (headset, per-eye size, demo-client arguments)
    "full_rate": ("dk2", (120, 135), []),
    "stalling": ("dk2", (120, 135), ["--stall-every", "100", "--stall-ms", "50"]),
    "render4": ("dk2", (120, 135), ["--scene", "none", "--render-ms", "4"]),
    "readme": ("dk2", (240, 270), []),
    "cv1": ("cv1", (240, 270), []),
}
MODELLED = ("full_rate", "cv1")   # the runs whose own warp times feed the model


def _records(stats_path: Path) -> dict[str, np.ndarray]:
    from warp.daemon.records import read_csv     # int columns, and shown / miss_cause by name

    return read_csv(stats_path.with_suffix(".csv"))


def _serve_argv(pose_source: str) -> list[str]:
    if pose_source == "process":
        return [sys.executable, "-m", "warp", "serve"]
    code = ("import sys, warp.daemon.trackers as t; t.IN_PROCESS = True; "
            "from warp.cli import main; sys.exit(main(['serve', *sys.argv[1:]]))")
    return [sys.executable, "-c", code]


def _load() -> list[float]:
    return [round(v, 2) for v in os.getloadavg()]


def run_daemon(tmp: Path, name: str, size: tuple[int, int], refreshes: int, client_args: list[str],
               pose_source: str = "process", tracker: str | None = None, headset: str = "dk2") -> dict:
    sock = tmp / name / "warpd.sock"     # its folder made by warpd serve, private
    stats = tmp / f"{name}.json"
    serve = [*_serve_argv(pose_source), "--headset", headset, "--set", f"display.width_px={size[0]}",
             "--set", f"display.height_px={size[1]}", "--realtime", "--frames", str(refreshes),
             "--socket", str(sock), "--stats-out", str(stats), *(["--tracker", tracker] if tracker else [])]
    load_before = _load()
    d = subprocess.Popen(serve, stderr=subprocess.PIPE, text=True)
    lines: list[str] = []
    reader = threading.Thread(target=lambda: lines.extend(d.stderr), daemon=True)
    reader.start()
    while not sock.exists():               # the client connects while the daemon calibrates
        if d.poll() is not None:
            reader.join(5)
            raise RuntimeError(f"warpd serve ended early: {''.join(lines)}")
        time.sleep(0.02)
    client = subprocess.Popen([sys.executable, "-m", "warp", "demo-client", "--socket", str(sock), "--json", *client_args],
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    d.wait()
    reader.join(10)
    try:
        out, err = client.communicate(timeout=60)
    except subprocess.TimeoutExpired:
        client.kill()
        out, err = client.communicate()
    s = json.loads(stats.read_text())
    s["records"] = _records(stats)
    s["serve_lines"] = [x.strip() for x in lines]
    s["client"] = json.loads(out) if out.strip() else {"error": err.strip().splitlines()[-1:]}
    s["load_before"], s["load_after"] = load_before, _load()
    s["command"] = " ".join(["warpd", "serve", *serve[serve.index("--headset"):]])
    return s


def model(headset: str, size: tuple[int, int], run_csv: Path, refreshes: int) -> dict:
    """The simulator's ``warpd`` model fed a daemon run's own warp times, through the command a
    user runs (``vr-latency budget ... --set warp.duration_ms.csv=RUN.csv --json``): its view
    latency mean (ms), the load average beside it."""
    argv = ["configs/pipelines/warpd.toml", *(["--headset", headset] if headset != "dk2" else []),
            "--set", f"display.width_px={size[0]}", "--set", f"display.height_px={size[1]}",
            "--set", f"warp.duration_ms.csv={run_csv}", "--frames", str(min(refreshes, 20_000)), "--json"]
    done = subprocess.run([sys.executable, "-m", "latency", "budget", *argv], cwd=ROOT, capture_output=True, text=True, check=True)
    b = json.loads(done.stdout)
    return {"command": " ".join(["vr-latency", "budget", *argv]), "view_mean_ms": b["view_latency_ms"]["all"]["mean"],
            "view_first_mean_ms": b["view_latency_ms"]["first"]["mean"], "warps_missed": b["warps_missed"],
            "frames": b["frames"], "load": _load()}


def write_warp_times(s: dict, path: Path) -> Path:
    """The warp time of each refresh of a daemon run (``warp_work``, what its pacer was told), ms,
    as an empirical-distribution CSV (column ``warp_ms``) the model can draw from."""
    ms = s["records"]["warp_work"][s["records"]["warped"] >= 0] / 1e6     # client-frame warps: idle clears are not warp times
    path.write_text("warp_ms\n" + "".join(f"{v:.4f}\n" for v in ms))
    return path


def figures(s: dict, fixed_ms: float) -> dict:
    r = s["records"]
    budget_mean = float(r["comp_time"].mean() / 1e6)
    expected = budget_mean + MARGIN_MS + fixed_ms
    p2f = s["pose_to_first_photon_ms"]["mean"]
    n = s["refreshes"]
    return {
        "command": s["command"], "load_before": s["load_before"], "load_after": s["load_after"],
        "scheduling": s.get("scheduling"), "refreshes": n, "missed": s["missed"],
        "missed_fraction": round(s["missed"] / n, 5) if n else None,
        "miss_causes": s.get("miss_causes", "not in this daemon's stats"), "feasible": s.get("feasible"),
        "pose_to_photon_ms_by_shown": s.get("pose_to_photon_ms_by_shown"),
        "new_frames": s["new_frames"], "rewarped": s["rewarped"], "faded": s["faded"], "no_frame": s.get("no_frame"),
        "calibration": next((x for x in s["serve_lines"] if "calibrated" in x), None),
        "warp_ms": s["warp_ms"], "wake_jitter_ms": s["wake_jitter_ms"], "pose_age_ms": s.get("pose_age_ms"),
        "pose_to_first_photon_ms_mean": p2f,
        "expected_ms (budget mean + margin + panel fixed delay)": round(expected, 4),
        "pose_to_first_photon_minus_expected_ms": round(p2f - expected, 4),
        "pose_to_photon_ms": s["pose_to_photon_ms"], "tracker_samples": s.get("tracker_samples"),
        "client": s["client"],
    }


class _Formatter(argparse.HelpFormatter):
    """Wraps the description, keeps the epilog's example lines as written."""

    def _fill_text(self, text, width, indent):
        if text.startswith("examples:"):
            return text
        return super()._fill_text(text, width, indent)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        description=" ".join(__doc__.split("\n\n")[0].split()) + " Runs: " + ", ".join(RUNS) + " (see the module docstring).",
        epilog="examples:\n  python bench/warpd_daemon.py --json\n  python bench/warpd_daemon.py --refreshes 600 --runs full_rate\n",
        formatter_class=_Formatter)
    ap.add_argument("--refreshes", type=int, default=10_000, help="refreshes per run (default 10,000), e.g. --refreshes 600")
    ap.add_argument("--runs", default=",".join(RUNS), metavar="LIST", help=f"which runs, e.g. --runs full_rate,readme (default {','.join(RUNS)})")
    ap.add_argument("--pose-source", default="process", choices=("process", "thread"),
                    help="the tracker in its own process (default) or on a daemon thread, e.g. --pose-source thread")
    ap.add_argument("--tracker", default=None, metavar="SPEC", help="warpd serve's --tracker, e.g. --tracker synthetic:rate_hz=1000")
    ap.add_argument("--keep", type=Path, default=None, metavar="DIR", help="copy each run's stats JSON and CSV here, e.g. --keep runs/")
    ap.add_argument("--warp-times-out", type=Path, default=None, metavar="FILE.csv",
                    help="write the full-rate run's per-refresh warp times here (the empirical input of "
                         "configs/pipelines/warpd.toml), e.g. --warp-times-out data/warpd/warp-times.csv")
    ap.add_argument("--json", action="store_true", help="print the results as one JSON object")
    a = ap.parse_args(argv)
    names = a.runs.split(",")
    if not names or not set(names) <= set(RUNS) or a.refreshes < 1:
        ap.error(f"--runs takes a comma list of {', '.join(RUNS)}; --refreshes a positive count")
    from warp.daemon.headset import load_display

    out: dict = {"refreshes": a.refreshes, "pose_source": a.pose_source, "machine": f"{os.cpu_count()} cores, shared"}
    runs = {}
    with tempfile.TemporaryDirectory(prefix="m2p-bench-warpd-") as tmp:
        tmp = Path(tmp)
        for name in names:
            headset, size, client_args = RUNS[name]
            display = load_display(headset, [f"display.width_px={size[0]}", f"display.height_px={size[1]}"])
            fixed_ms = (display.timing.vblank_ns + display.timing.delay_ns) / 1e6
            print(f"bench: {name} {headset} {size[0]}x{size[1]}, {a.refreshes} refreshes, load {_load()}", file=sys.stderr, flush=True)
            t0 = time.monotonic()
            runs[name] = s = run_daemon(tmp, name, size, a.refreshes, client_args, a.pose_source, a.tracker, headset)
            out[name] = figures(s, fixed_ms)
            out[name]["period_ms"] = round(display.period_ns / 1e6, 4)
            out[name]["panel_fixed_delay_ms"] = fixed_ms
            out[name]["wall_s"] = round(time.monotonic() - t0, 1)
            if a.keep is not None:
                a.keep.mkdir(parents=True, exist_ok=True)
                for suffix in (".json", ".csv"):
                    shutil.copy(tmp / f"{name}{suffix}", a.keep / f"{name}{suffix}")
        if "full_rate" in runs:
            times = write_warp_times(runs["full_rate"], tmp / "warp-times.csv")
            if a.warp_times_out is not None:
                shutil.copy(times, a.warp_times_out)
        out["model"] = {}
        for name in (n for n in MODELLED if n in runs):
            headset, size, _ = RUNS[name]
            fed = model(headset, size, tmp / f"{name}.csv", a.refreshes)
            measured = runs[name]["pose_to_photon_ms"]["mean"]
            out["model"][name] = {"daemon_pose_to_photon_mean_ms": measured, "daemon_load_after": runs[name]["load_after"],
                                  "fed_its_own_warp_times": fed, "difference_ms": round(measured - fed["view_mean_ms"], 4)}
    goals = {}
    for name in ("full_rate", "stalling", "render4"):
        if name in out:
            goals[f"0 missed, {name} (120x135)"] = out[name]["missed"] == 0
    if "readme" in out:
        goals["<= 0.5 % missed, readme (240x270)"] = out["readme"]["missed_fraction"] <= 0.005
    ran = [out[n] for n in names]
    goals["wake jitter p99 <= 0.5 ms (every run)"] = all(r["wake_jitter_ms"]["p99"] <= 0.5 for r in ran)
    goals["pose age at warp p99 <= 1.2 ms (every run)"] = all((r["pose_age_ms"] or {}).get("p99") is not None
                                                              and r["pose_age_ms"]["p99"] <= 1.2 for r in ran)
    goals["pose-to-first-photon mean within 1 ms of budget + margin + panel delay (every run)"] = all(
        abs(r["pose_to_first_photon_minus_expected_ms"]) <= 1.0 for r in ran)
    for name, m in out.get("model", {}).items():
        headset, size, _ = RUNS[name]
        goals[f"model within 1 ms of the daemon ({headset} {size[0]}x{size[1]}, its own warp times)"] = abs(m["difference_ms"]) <= 1.0
    out["goals"] = {k: "met" if v else "MISSED" for k, v in goals.items()}
    if a.json:
        print(json.dumps(out, indent=2))
    else:
        for k, v in out.items():
            print(f"{k}: {json.dumps(v, indent=2) if isinstance(v, dict) else v}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
