"""`warpd demo-client`: its bounded rasteriser (--threads), cleared frames that cost only time
(--scene none --render-ms), and the summary of its own frames (--json): wake_to_display_ms and
work_ms measured from when its wait returned."""

import json
import os
import subprocess
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from daemon_helpers import ServeProcess  # noqa: E402


def _client(sock: Path, *args: str) -> dict:
    # without LP_NUM_THREADS in its environment (an in-process `warpd serve` of another test sets it)
    env = {k: v for k, v in os.environ.items() if k != "LP_NUM_THREADS"}
    out = subprocess.run([sys.executable, "-m", "warp", "demo-client", "--socket", str(sock), *args],
                         capture_output=True, text=True, timeout=240, env=env)
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout)


def test_demo_client_json_summary_of_cleared_frames(tmp_path):
    d = ServeProcess(tmp_path).wait_ready()
    try:
        slow = _client(d.sock, "--scene", "none", "--render-ms", "200", "--frames", "10", "--json")
        quick = _client(d.sock, "--scene", "none", "--frames", "10", "--json", "--threads", "3")
    finally:
        d.stop()
    for s in (slow, quick):
        assert s["frames"] == 10 and s["scene"] == "none"
        for key in ("wake_to_display_ms", "work_ms"):
            assert {"p50", "p99", "mean"} <= set(s[key]) and s[key]["p50"] <= s[key]["p99"], s
        assert s["wake_to_display_ms"]["p50"] > 0       # woke before the display time it was given
    # every frame of the slow client sleeps 200 ms between its wait and its end: its work is longer
    # (the quick one's includes the round trips and any wait for a free image: tens of ms here)
    assert slow["work_ms"]["p50"] >= 200.0, slow
    assert quick["work_ms"]["p50"] < 200.0, quick      # the control: without the sleep it is not
    assert slow["lp_num_threads"] == "1" and quick["lp_num_threads"] == "3"


def test_demo_client_bad_threads_is_one_line(tmp_path):
    out = subprocess.run([sys.executable, "-m", "warp", "demo-client", "--socket", str(tmp_path / "s"), "--threads", "-1"],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 2 and out.stderr == "error: --threads: must be within 0..256, got -1\n"
