"""Benchmark of the streaming daemon against issue 15's goal, run as a user runs it:
``warpd stream-server --listen 127.0.0.1:0 --key K`` in one process and, once per link,
``warpd serve --source tcp://127.0.0.1:PORT --key K --net-delay-ms D --realtime --frames N --stats-out ...``
in another (both at the same headset and size).

Goal: with ``--net-delay-ms 20`` content age grows by 40 +- 5 ms against ``--net-delay-ms 0``
while pose-to-photon (the client's warp) stays within 1.5 ms, and the model of that
configuration (``configs/pipelines/streaming/warpd-stream.toml``) predicts the measured content
age and pose-to-photon means within 2 ms. Printed per run: refreshes, missed (with causes), what
the panel showed, content age and pose-to-photon (mean, p50, p99), ALVR's stage times per frame
(game, encoder, network, decode, decoder queue), the stream's counters, the load average before
and after (this machine is shared: say so), and the model's figures beside the measured ones:
``vr-latency budget streaming/warpd-stream`` run as a user runs it, fed the run's own measured
stage times, replayed in their order (its ``RUN-stages.csv``: render, encode, the server's other
work, the decoder's own time, the frames' one-way time over the emulated link; its ``RUN.csv``:
the warp times), the same refreshes; what the model leaves to itself is the server's
queueing, the link's order, which frame each refresh takes and when the pacer wakes.

    .venv/bin/python bench/warpd_stream.py                      # 10,000 refreshes a run
    .venv/bin/python bench/warpd_stream.py --refreshes 600      # a quick look
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

STAGES = ("game_ms", "encoder_ms", "network_ms", "decode_ms", "decoder_queue_ms")


def _load() -> list[float]:
    return [round(v, 2) for v in os.getloadavg()]


def _server(key: Path, sets: list[str], bitrate: float, slices: int) -> tuple[subprocess.Popen, int, list[str]]:
    proc = subprocess.Popen([sys.executable, "-m", "warp", "stream-server", "--listen", "127.0.0.1:0", "--key", str(key),
                             "--bitrate", str(bitrate), "--slices", str(slices), *sets],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    lines: list[str] = []
    threading.Thread(target=lambda: lines.extend(iter(proc.stderr.readline, "")), daemon=True).start()
    end = time.monotonic() + 120
    while time.monotonic() < end:
        for line in list(lines):
            if m := re.search(r"listening on 127\.0\.0\.1:(\d+)", line):
                return proc, int(m.group(1)), lines
        if proc.poll() is not None:
            break
        time.sleep(0.05)
    raise SystemExit(f"stream-server did not start: {''.join(lines)}")


def _run(port: int, key: Path, sets: list[str], delay_ms: float, refreshes: int, out: Path, realtime: bool) -> dict:
    stats_path = out / f"delay{delay_ms:g}.json"
    cmd = [sys.executable, "-m", "warp", "serve", "--source", f"tcp://127.0.0.1:{port}", "--key", str(key),
           "--net-delay-ms", str(delay_ms), "--socket", str(out / f"run{delay_ms:g}" / "warpd.sock"),
           "--frames", str(refreshes), "--stats-out", str(stats_path), *sets, *(["--realtime"] if realtime else [])]
    before = _load()
    t0 = time.monotonic()
    done = subprocess.run(cmd, capture_output=True, text=True)
    if done.returncode != 0:
        raise SystemExit(f"warpd serve failed: {done.stderr}")
    s = json.loads(stats_path.read_text())
    from warp.daemon.records import read_csv

    r = read_csv(stats_path.with_suffix(".csv"))
    shown = r["frame"] >= 0
    _, first = np.unique(r["frame"][shown], return_index=True)
    first_age = r["content_age"][shown][first] / 1e6
    res = {
        "net_delay_ms": delay_ms, "refreshes": s["refreshes"], "missed": s["missed"], "miss_causes": {k: v for k, v in s["miss_causes"].items() if v},
        "shown": s["shown"], "content_age_ms": s["content_age_ms"],
        "content_age_first_showing_ms": {"p50": round(float(np.median(first_age)), 3), "mean": round(float(first_age.mean()), 3)} if len(first_age) else None,
        "pose_to_photon_ms": s["pose_to_photon_ms"], "pose_to_photon_new_ms": s["pose_to_photon_ms_by_shown"]["new"],
        "stream": {k: s["stream"][k] for k in ("connects", "drops", "frames_received", "frames_taken", "frames_superseded", "frames_lost", "poses_sent")},
        "scheduling": s["scheduling"], "wall_s": round(time.monotonic() - t0, 1), "load_before": before, "load_after": _load(),
    }
    for k in STAGES:
        res[k] = s[k]
    res["model"] = _model(stats_path, sets, refreshes)
    return res


MODEL = "streaming/warpd-stream"
"""The model of the pair (configs/pipelines/streaming/warpd-stream.toml)."""


def _model(stats_path: Path, sets: list[str], refreshes: int) -> dict:
    """``vr-latency budget streaming/warpd-stream`` fed this run's measured stage times, replayed
    in order, and the link's one-way time as the frames measured it (``downlink_ms``: sent by the
    server to read by the daemon, the emulated delay in it; one clock, as both run here), for
    the poses going up too: its content age (first line, mean) and view latency (every sampled
    line, mean: what the daemon calls pose-to-photon), and ALVR's network figure."""
    stages = stats_path.with_name(stats_path.stem + "-stages.csv")
    col = {"cpu.render_ms": "game_ms", "encoder.ms": "encoder_ms", "decoder.ms": "decode_work_ms",
           "server.compositor_ms": "server_other_ms"}
    args = [sys.executable, "-m", "latency", "budget", MODEL, "--json", "--frames", str(refreshes),
            "--set", f'network.one_way_ms={{dist = "replay", csv = "{stages}", column = "downlink_ms"}}',
            "--set", f'client.compositor_ms={{dist = "replay", csv = "{stats_path.with_suffix(".csv")}"}}']
    for key, column in col.items():     # replayed in order: the run's slow stretches stay together
        args += ["--set", f'{key}={{dist = "replay", csv = "{stages}", column = "{column}"}}']
    for i in range(0, len(sets), 2):
        args += ["--set", sets[i + 1]]
    done = subprocess.run(args, capture_output=True, text=True)
    if done.returncode != 0:          # the run's own figures are kept; the model's failure is said beside them
        return {"error": done.stderr.strip(), "command": " ".join(args[1:])}
    b = json.loads(done.stdout)
    return {"content_age_ms": b["content_age_ms"]["first"]["mean"], "pose_to_photon_ms": b["view_latency_ms"]["all"]["mean"],
            "network_ms": b["alvr"]["network_ms"], "decoder_queue_ms": b["alvr"]["decoder_queue_ms"],
            "max_warp_share": b["stream"]["stale_share"], "command": " ".join(args[1:])}


def _line(r: dict) -> str:
    def ms(d: dict | None, k: str = "mean") -> str:
        return "-" if not d or d.get(k) is None else f"{d[k]:.2f}"

    stages = ", ".join(f"{k.removesuffix('_ms')} {ms(r[k], 'p50')}/{ms(r[k], 'p99')}" for k in STAGES)
    m = r["model"]
    if "error" in m:
        model = f"  model: failed: {m['error']}\n"
    else:
        model = (f"  model: content age mean {m['content_age_ms']:.2f} ms ({m['content_age_ms'] - r['content_age_ms']['mean']:+.2f}), "
                 f"pose-to-photon mean {m['pose_to_photon_ms']:.2f} ms ({m['pose_to_photon_ms'] - r['pose_to_photon_ms']['mean']:+.2f}); "
                 f"network (ALVR's) mean {m['network_ms']:.2f} ms, measured {ms(r['network_ms'])}\n")
    return (f"--net-delay-ms {r['net_delay_ms']:g}: {r['refreshes']} refreshes, {r['missed']} missed {r['miss_causes']}, shown {r['shown']}\n"
            f"  content age mean {ms(r['content_age_ms'])} p50 {ms(r['content_age_ms'], 'p50')} ms; at each frame's first showing "
            f"p50 {ms(r['content_age_first_showing_ms'], 'p50')} ms\n"
            f"  pose-to-photon mean {ms(r['pose_to_photon_ms'])} p50 {ms(r['pose_to_photon_ms'], 'p50')} ms (new frames: mean "
            f"{ms(r['pose_to_photon_new_ms'])})\n  stages p50/p99 ms: {stages}\n{model}  stream {r['stream']}; "
            f"{r['scheduling']}; {r['wall_s']} s; load average {r['load_before']} -> {r['load_after']}")


def main() -> int:
    ap = argparse.ArgumentParser(description="warpd serve --source: content age and pose-to-photon against the emulated link's delay",
                                 epilog="example: bench/warpd_stream.py --refreshes 600")
    ap.add_argument("--refreshes", type=int, default=10_000, help="refreshes per run (default 10,000), e.g. --refreshes 600")
    ap.add_argument("--size", default="120x136", help="per-eye size WxH (default 120x136), e.g. --size 64x72")
    ap.add_argument("--delays", default="0,20", help="--net-delay-ms of each run (default 0,20), e.g. --delays 0,10,20")
    ap.add_argument("--bitrate", type=float, default=30.0, help="stream-server --bitrate (default 30), e.g. --bitrate 10")
    ap.add_argument("--slices", type=int, default=1, help="stream-server --slices (default 1), e.g. --slices 4")
    ap.add_argument("--no-realtime", action="store_true", help="serve without --realtime (default: with it, as bench/warpd_daemon.py)")
    ap.add_argument("--json", action="store_true", help="print the results as one JSON object")
    ap.add_argument("--keep", type=Path, help="keep each run's stats files in this folder, e.g. --keep /tmp/runs")
    a = ap.parse_args()
    w, h = (int(x) for x in a.size.split("x"))
    sets = ["--set", f"display.width_px={w}", "--set", f"display.height_px={h}"]
    with tempfile.TemporaryDirectory(prefix="m2p-stream-bench-") as tmp:
        out = Path(tmp)
        key = out / "stream.key"
        subprocess.run([sys.executable, "-m", "warp", "stream-key", str(key)], check=True, capture_output=True)
        proc, port, lines = _server(key, sets, a.bitrate, a.slices)
        try:
            runs = [_run(port, key, sets, float(d), a.refreshes, out, not a.no_realtime) for d in a.delays.split(",")]
        finally:
            proc.terminate()
            proc.wait(30)
        if a.keep is not None:
            a.keep.mkdir(parents=True, exist_ok=True)
            for f in out.glob("delay*"):
                shutil.copy(f, a.keep / f.name)
    base = runs[0]
    goal = []
    for r in runs[1:]:
        d_age = r["content_age_ms"]["mean"] - base["content_age_ms"]["mean"]
        d_p2p = r["pose_to_photon_ms"]["mean"] - base["pose_to_photon_ms"]["mean"]
        want = 2 * (r["net_delay_ms"] - base["net_delay_ms"])
        goal.append({"net_delay_ms": r["net_delay_ms"], "content_age_growth_ms": round(d_age, 3), "expected_ms": want,
                     "content_age_ok": abs(d_age - want) <= 5, "pose_to_photon_change_ms": round(d_p2p, 3), "pose_to_photon_ok": abs(d_p2p) <= 1.5})
    model = [{"net_delay_ms": r["net_delay_ms"],
              "content_age_error_ms": round(r["model"]["content_age_ms"] - r["content_age_ms"]["mean"], 3),
              "pose_to_photon_error_ms": round(r["model"]["pose_to_photon_ms"] - r["pose_to_photon_ms"]["mean"], 3)}
             for r in runs if "error" not in r["model"]]
    for m in model:
        m["ok"] = abs(m["content_age_error_ms"]) <= 2 and abs(m["pose_to_photon_error_ms"]) <= 2
    result = {"size": [w, h], "bitrate_mbps": a.bitrate, "slices": a.slices, "runs": runs, "goal": goal, "model": model}
    if a.json:
        print(json.dumps(result, indent=2))
    else:
        print(f"warpd serve --source at {w}x{h} per eye (dk2, 75 Hz), {a.bitrate:g} Mbit/s, {a.slices} slice(s)")
        for r in runs:
            print(_line(r))
        for g in goal:
            print(f"goal at --net-delay-ms {g['net_delay_ms']:g}: content age grew {g['content_age_growth_ms']:+.2f} ms "
                  f"(want {g['expected_ms']:g} +- 5: {'met' if g['content_age_ok'] else 'MISSED'}); pose-to-photon changed "
                  f"{g['pose_to_photon_change_ms']:+.2f} ms (want within 1.5: {'met' if g['pose_to_photon_ok'] else 'MISSED'})")
        for m in model:
            print(f"model at --net-delay-ms {m['net_delay_ms']:g}: content age {m['content_age_error_ms']:+.2f} ms, pose-to-photon "
                  f"{m['pose_to_photon_error_ms']:+.2f} ms off the measured means (want within 2: {'met' if m['ok'] else 'MISSED'})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
