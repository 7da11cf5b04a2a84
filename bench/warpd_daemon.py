"""Benchmark of the warpd daemon against the Goals of issue 8, counts and ratios from one run each:

1. a client rendering at full rate (the demo client): missed refreshes in N;
2. a client that stalls 50 ms every 100 frames: missed refreshes in N (re-warps instead);
3. wake-up jitter p99 (goal <= 0.5 ms);
4. pose sample -> first-scanline photon against warp time + margin + 1 ms (per refresh), reported
   with and without the panel's own fixed delay (vertical blank + photon delay), which no
   compositor can shorten;
5. the simulator's ``warpd`` model (configs/pipelines/warpd.toml, run through latency's public
   API) against the daemon's measured pose-to-photon mean (goal: within 1 ms);
6. the size: the daemon's calibrated warp time as a fraction of the period (goal: under 30 %);
7. how the loop reads the pose (``--pose-read``): the tracker's lock-free snapshot against the
   pose history under its lock, interleaved in one run.

    .venv/bin/python bench/warpd_daemon.py --size 120x135 --json   # 10,000 refreshes per run, 4 runs
    .venv/bin/python bench/warpd_daemon.py --refreshes 600         # a quick look
    .venv/bin/python bench/warpd_daemon.py --clients full_rate --pose-read snapshot,history,snapshot,history

The daemon and the client are separate processes on this machine's CPU renderer, so the figures
include whatever else the machine runs; the record of every refresh is in the CSV beside each
run's stats.
"""

from __future__ import annotations

import argparse
import json
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def _records(stats_path: Path) -> dict[str, np.ndarray]:
    from warp.daemon.records import read_csv     # int columns, and shown / miss_cause by name

    return read_csv(stats_path.with_suffix(".csv"))


def _serve_argv(pose_read: str) -> list[str]:
    """The daemon's command: ``python -m warp serve``, or (``pose_read="history"``) the same with
    the loop reading poses the way it did before the tracker's lock-free snapshot (under the pose
    history's lock; ``warp.daemon.server.POSE_READ``), for a before/after comparison in one run."""
    if pose_read == "snapshot":
        return [sys.executable, "-m", "warp", "serve"]
    code = ("import sys, warp.daemon.server as s; s.POSE_READ = 'history'; "
            "from warp.cli import main; sys.exit(main(['serve', *sys.argv[1:]]))")
    return [sys.executable, "-c", code]


def run_daemon(tmp: Path, name: str, size: tuple[int, int], refreshes: int, client_args: list[str], pose_read: str = "snapshot",
               serve_args: list[str] = ()) -> dict:
    sock = tmp / name / "warpd.sock"
    stats = tmp / f"{name}.json"
    serve = [*_serve_argv(pose_read), "--socket", str(sock), "--stats-out", str(stats),
             "--set", f"display.width_px={size[0]}", "--set", f"display.height_px={size[1]}", "--frames", str(refreshes), "--realtime", *serve_args]
    d = subprocess.Popen(serve, stderr=subprocess.PIPE, text=True)
    calib = ""
    while True:
        line = d.stderr.readline()
        if not line:
            raise RuntimeError(f"warpd serve ended early: {d.stderr.read()}")
        if "calibrated" in line:
            calib = line
        if "serving" in line:
            break
    client = subprocess.Popen([sys.executable, "-m", "warp", "demo-client", "--socket", str(sock), *client_args],
                              stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    d.wait()
    err = d.stderr.read()
    try:
        client.wait(timeout=30)
    except subprocess.TimeoutExpired:
        client.kill()
    s = json.loads(stats.read_text())
    r = _records(stats)
    m = re.search(r"takes ([\d.]+) ms \((\d+)% of the period\)", calib)
    s["calibrated_warp_ms"] = float(m.group(1)) if m else None
    s["records"] = r
    s["stderr"] = err.strip().splitlines()[-1:] if err.strip() else []
    return s


def first_photon_check(s: dict, margin_ms: float, fixed_ms: float) -> dict:
    r = s["records"]
    shown = np.isin(r["shown"], ("new", "rewarp"))     # warped for their own vsync, in time
    p2f = (r["photon_first"] - r["pose_sample"])[shown] / 1e6
    warp = (r["warp_end"] - r["warp_start"])[shown] / 1e6
    bound = warp + margin_ms + 1.0
    return {
        "pose_to_first_photon_ms_mean": round(float(p2f.mean()), 4),
        "pose_to_first_scanout_ms_mean": round(float((p2f - fixed_ms).mean()), 4),
        "bound_ms_mean (warp + margin + 1 ms)": round(float(bound.mean()), 4),
        "fraction_within_bound_photon": round(float((p2f <= bound).mean()), 4),
        "fraction_within_bound_without_panel_delay": round(float((p2f - fixed_ms <= bound).mean()), 4),
        "lead_ms_mean (vsync - wake target)": round(float(((r["vsync"] - r["wake_target"])[shown]).mean() / 1e6), 4),
        # sample -> first photon = (lead - warp - margin) + warp + margin + (wake - sample) + (vblank + photon delay):
        # the parts over the bound's warp + margin + 1 ms, means over the refreshes showing a client frame
        "parts_ms_mean": {
            "pacer_headroom (lead - this warp - margin)": round(float(((r["vsync"] - r["wake_target"])[shown] / 1e6 - warp - margin_ms).mean()), 4),
            "sample_age (wake - pose sample)": round(float(((r["wake"] - r["pose_sample"]) / 1e6)[shown].mean()), 4),
            "wake_late (wake - wake target)": round(float(((r["wake"] - r["wake_target"]) / 1e6)[shown].mean()), 4),
            "panel (vblank + photon delay)": fixed_ms,
        },
    }


def model(sets: list[str], refreshes: int) -> dict:
    """The simulator's ``warpd`` model (configs/pipelines/warpd.toml plus ``sets``) through
    latency's public API: its view latency mean and the mean lead its warps woke with (ms)."""
    from latency.config import load_pipeline
    from latency.metrics import measure
    from latency.pipeline import simulate

    cfg = load_pipeline("warpd", sets=sets, frames=min(refreshes, 20_000))
    log = simulate(cfg)
    b = measure(cfg, log)
    first = cfg.warmup_frames
    lead = [w.deadline - w.start for w in log.warps if w.refresh >= first and w.band == 0]
    missed = sum(not w.on_time for w in log.warps if w.refresh >= first)
    return {"view_mean_ms": round(float(b.view.mean() / 1e6), 4), "lead_ms_mean": round(float(np.mean(lead)) / 1e6, 4),
            "missed": int(missed), "sets": sets}


def write_warp_times(s: dict, path: Path) -> Path:
    """The warp time of each refresh of a daemon run (``warp_work``, what its pacer was told), ms,
    as an empirical-distribution CSV (column ``warp_ms``) the model can draw from."""
    ms = s["records"]["warp_work"][s["records"]["warped"] >= 0] / 1e6     # client-frame warps: idle clears are not warp times
    path.write_text("warp_ms\n" + "".join(f"{v:.4f}\n" for v in ms))
    return path


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--refreshes", type=int, default=10_000, help="refreshes per run (default 10,000)")
    ap.add_argument("--size", default="240x270", help="per-eye size WxH (default 240x270: a DK2 eye at 1/4 scale)")
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--pose-read", default="history,snapshot", metavar="LIST",
                    help="how the loop reads the newest pose, a comma list run in this order for each client, interleaved: "
                         "snapshot (the tracker's lock-free snapshot), history (under the pose history's lock); "
                         "default history,snapshot")
    ap.add_argument("--clients", default="full_rate,stalling", metavar="LIST", help="which clients: full_rate, stalling (default both)")
    ap.add_argument("--tracker", default=None, metavar="SPEC", help="warpd serve's --tracker (default: its synthetic 1 kHz head)")
    ap.add_argument("--keep", type=Path, default=None, metavar="DIR", help="copy each run's stats JSON and CSV here")
    ap.add_argument("--warp-times-out", type=Path, default=None, metavar="FILE.csv",
                    help="write the full-rate run's per-refresh warp times here (the empirical input of configs/pipelines/warpd.toml)")
    a = ap.parse_args(argv)
    w, h = (int(v) for v in a.size.lower().split("x"))
    from warp.daemon.headset import load_display

    display = load_display("dk2", [f"display.width_px={w}", f"display.height_px={h}"])
    period_ms = display.period_ns / 1e6
    fixed_ms = (display.timing.vblank_ns + display.timing.delay_ns) / 1e6
    out: dict = {"size": [w, h], "refreshes": a.refreshes, "period_ms": round(period_ms, 4), "panel_fixed_delay_ms": fixed_ms}
    reads = a.pose_read.split(",")
    every = {"full_rate": [], "stalling": ["--stall-every", "100", "--stall-ms", "50"]}
    if not reads or not set(reads) <= {"history", "snapshot"} or not set(a.clients.split(",")) <= set(every):
        ap.error("--pose-read takes history and/or snapshot, --clients full_rate and/or stalling")
    clients = {c: every[c] for c in a.clients.split(",")}
    if "full_rate" not in clients:
        ap.error("--clients must include full_rate (the model is compared with that run)")
    with tempfile.TemporaryDirectory(prefix="m2p-bench-warpd-") as tmp:
        tmp = Path(tmp)
        runs = {}
        for client, client_args in clients.items():
            for i, read in enumerate(reads):
                name = client if len(reads) == 1 else f"{client}_{read}"
                if reads.count(read) > 1:
                    name += f"_{reads[:i + 1].count(read)}"          # a repeated variant: full_rate_snapshot_2
                runs[name] = run_daemon(tmp, name, (w, h), a.refreshes, client_args, read,
                                        ["--tracker", a.tracker] if a.tracker else [])
                if a.keep is not None:
                    a.keep.mkdir(parents=True, exist_ok=True)
                    for suffix in (".json", ".csv"):
                        shutil.copy(tmp / f"{name}{suffix}", a.keep / f"{name}{suffix}")
        full_name = next(n for n in runs if n.startswith("full_rate") and "history" not in n) if any(
            n.startswith("full_rate") and "history" not in n for n in runs) else next(n for n in runs if n.startswith("full_rate"))
        if a.warp_times_out is not None:
            write_warp_times(runs[full_name], a.warp_times_out)
        this_run = write_warp_times(runs[full_name], tmp / "warp-times.csv")
        size_sets = [f"display.width_px={w}", f"display.height_px={h}"]
        shipped = model(size_sets, a.refreshes)
        fed = model([*size_sets, f'warp.duration_ms={{dist = "empirical", csv = "{this_run}", column = "warp_ms"}}'], a.refreshes)
    for name, s in runs.items():
        calibrated = s["calibrated_warp_ms"]
        out[name] = {
            "missed": s["missed"], "refreshes": s["refreshes"], "new_frames": s["new_frames"], "rewarped": s["rewarped"],
            "faded": s["faded"], "no_frame": s["no_frame"], "clients_dropped": s["clients_dropped"],
            "warp_fraction_of_period (calibrated)": None if calibrated is None else round(calibrated / period_ms, 4),
            "warp_fraction_of_period (p99)": round(s["warp_ms"]["p99"] / period_ms, 4),
            "wake_jitter_ms": s["wake_jitter_ms"], "warp_ms": s["warp_ms"], "pose_to_photon_ms": s["pose_to_photon_ms"],
            "comp_time_ms_final": s["comp_time_ms"], "scheduling": s.get("scheduling"),
            "miss_causes": s.get("miss_causes"), "pose_to_photon_ms_by_shown": s.get("pose_to_photon_ms_by_shown"),
            "feasible": s.get("feasible"),
            "slow_warps_over_3ms": int((s["records"]["warp_work"] > 3_000_000).sum()),
            **first_photon_check(s, 1.0, fixed_ms),
        }
    full = out[full_name]
    measured = full["pose_to_photon_ms"]["mean"]
    out["model"] = {
        "daemon_run": full_name, "daemon_pose_to_photon_mean_ms": measured,
        "daemon_lead_ms_mean": full["lead_ms_mean (vsync - wake target)"],
        "shipped_warpd_toml": shipped, "difference_ms": round(measured - shipped["view_mean_ms"], 4),
        "fed_this_runs_warp_times": fed, "difference_fed_ms": round(measured - fed["view_mean_ms"], 4),
    }
    stall_name = full_name.replace("full_rate", "stalling")
    goals = {
        "0 missed, full-rate client": full["missed"] == 0,
        "0 missed, stalling client": out[stall_name]["missed"] == 0 if stall_name in out else None,
        "wake jitter p99 <= 0.5 ms": full["wake_jitter_ms"]["p99"] <= 0.5,
        "model within 1 ms of the daemon (shipped warpd.toml)": abs(out["model"]["difference_ms"]) <= 1.0,
        "warp under 30 % of the period (p99)": full["warp_fraction_of_period (p99)"] < 0.30,
    }
    out["goals"] = {k: ("not run" if v is None else "met" if v else "MISSED") for k, v in goals.items()}
    if a.json:
        print(json.dumps(out, indent=2))
    else:
        for k, v in out.items():
            print(f"{k}: {json.dumps(v, indent=2) if isinstance(v, dict) else v}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
