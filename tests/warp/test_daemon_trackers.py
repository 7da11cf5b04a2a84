"""The daemon with a Rift DK2 on a fake USB bus (the driver's real code path): unplugged and
re-plugged while the display runs. The daemon runs in a thread of this process so the fake bus
can be handed to it; the display keeps its refreshes and the stats count the events."""

import os
import sys
import time
from pathlib import Path

from devices.rift import open_tracker
from devices.tracker import Tracker

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "devices"))
sys.path.insert(0, str(Path(__file__).resolve().parent))
from daemon_helpers import InProcessDaemon, ServeProcess  # noqa: E402
from hid_fake import FakeRiftBus, RawSample, encode_dk2  # noqa: E402

FAST = dict(keepalive_period_s=0.05, read_timeout_s=0.01, reopen_interval_s=0.01, anchor_reports=4)


def _reports(n: int, start: int = 0) -> list[bytes]:
    return [encode_dk2([RawSample((k, -2 * k, 98_100 - k), (-k, 3 * k, 1_048_575 - k))], timestamp=k * 1000,
                       running=k % 65536, temperature=2500, mag=(100, 200, 300)) for k in range(start, start + n)]


def test_unplug_and_replug_while_displaying(tmp_path):
    bus = FakeRiftBus("dk2")
    bus.push(*_reports(300), period_s=0.001)
    source = open_tracker("dk2", device_factory=bus.device, **FAST)
    tracker = Tracker(source, stale_after_ns=50_000_000).start()
    d = InProcessDaemon(tmp_path, frames=300, sets=["display.width_px=48", "display.height_px=54"], tracker=tracker)
    try:
        d.start()
        d.wait_for(lambda daemon: daemon.ring.count >= 30)     # until the display runs
        bus.unplug()
        time.sleep(0.5)
        bus.replug()
        bus.push(*_reports(300, start=5000), period_s=0.001)
        s = d.join(60)
    finally:
        tracker.stop()
    assert s["refreshes"] == 300
    # without --realtime the loop leaves its (here: pytest's) threads' scheduling alone
    assert d.policy == os.SCHED_OTHER and os.sched_getscheduler(0) == os.SCHED_OTHER
    assert s["tracker_events"].get("unplugged") == 1 and s["tracker_events"].get("reconnected") == 1
    assert s["tracker_stale_refreshes"] > 0      # while it was away the pose was held, flagged stale
    assert s["tracker_error"] is None and s["tracker_samples"] > 300


def test_serve_reads_its_poses_from_the_tracker_process(tmp_path):
    """`warpd serve` (its own process) with the default synthetic 1 kHz tracker, which runs in a
    child process: every pose the loop used is a sample of that source (on its 1 ms grid), the
    stats say how old it was when read, and no process or shared memory is left behind."""
    d = ServeProcess(tmp_path, frames=150)
    assert d.wait(180) == 0, d.stderr
    s, r = d.stats(), d.records()
    age = s["pose_age_ms"]
    assert 0 <= age["p50"] <= age["p99"] <= age["max"] and age["mean"] > 0, age
    used = r["pose_sample"]
    assert ((used - used[0]) % 1_000_000 == 0).all() and used[-1] > used[0]
    # read after warp start: the age at the read is at least the age at warp start (of the
    # refreshes that showed their own warp; a repeat's pose sample is the repeated image's)
    own = r["shown"] != "repeat"
    assert own.sum() > 100
    assert age["max"] >= float((r["warp_start"] - used)[own].max()) / 1e6 - 1e-3
    assert s["tracker_samples"] > 5 * s["refreshes"] and s["tracker_error"] is None
    assert not list(Path("/dev/shm").glob(f"m2p-poses-{d.proc.pid}-*"))


def test_pose_age_log_keeps_the_last_entries():
    from warp.daemon.trackers import PoseAgeLog

    log = PoseAgeLog(capacity=4)
    for age_ns in (9_000_000, 1_000_000, 2_000_000, 3_000_000, 4_000_000):   # the 9 ms one is dropped
        log.add(age_ns)
    assert log.summary()["max"] == 4.0 and log.summary()["mean"] == 2.5
    assert log.summary(last=2) == {"p50": 3.5, "p99": 3.99, "max": 4.0, "mean": 3.5}
    assert log.summary(last=0)["mean"] is None and PoseAgeLog().summary()["p99"] is None
