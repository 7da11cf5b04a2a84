"""``warpd serve --latency-tester``: the daemon drives a fake Oculus Latency Tester (its real
hidapi code path) whose photodiode reads what the daemon actually displays: the sink's image at
the patch, each pixel from the photon time of its own scan position in that refresh (the
display's timing, worked out here from the sink's vsync, not from the hook). The tester's figure
must recover the latency the daemon's own records imply; negative controls show it can fail."""

from __future__ import annotations

import json
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from devices.latency_tester import Timing, open_tester
from warp.color import srgb_to_linear
from warp.protocol import MAX_STATS_BYTES
from warp.daemon import load_display
from warp.daemon.latency_test import TesterHook as Hook
from warp.daemon.latency_test import model_prediction, patch_geometry
from warp.daemon.trackers import open_tracker_source, start_tracker
from warp.scan import scanline_of

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "devices"))
sys.path.insert(0, str(Path(__file__).resolve().parent))
from daemon_helpers import InProcessDaemon  # noqa: E402
from tester_fake import FakeTesterBus  # noqa: E402

SETS = ["display.width_px=64", "display.height_px=72"]
MS = 1_000_000
IN_NS = 600_000
LINE_NS = 120_000   # a DK2 scan line at 64 px per eye is 0.1 ms: the patch's half-switched point within one


def _light_at(frames, t_ns):
    """Mean light of the patch at the times ``t_ns`` (array): each pixel from the newest frame
    already lit there (frames oldest first, each (photon times, light) per pixel; sample and hold)."""
    t = np.atleast_1d(np.asarray(t_ns, dtype=np.int64))[:, None]
    if not frames:
        return np.zeros(t.shape[0])
    value = np.zeros((t.shape[0], frames[0][0].size))
    todo = np.ones(value.shape, bool)
    for times, light in reversed(frames):
        lit = todo & (times[None, :] <= t)
        value[lit] = np.broadcast_to(light[None, :], value.shape)[lit]
        todo &= ~lit
        if not todo.any():
            break
    return value.mean(axis=1)


class PhotodiodeSink:
    """A daemon sink that keeps, for the pixels of the patch, their linear light and photon time
    per refresh; ``photodiode(t)`` is the patch's mean light at host time t (sample and hold).
    ``at_vsync``: the negative control, every pixel switching at the vsync instead."""

    needs_pixels = True

    def __init__(self, display, rects, at_vsync: bool = False) -> None:
        self.display, self.at_vsync = display, at_vsync
        spec = display.spec
        w, h = spec.width_px, spec.height_px
        self.pixels = []                  # (eye, rows, cols, scan positions)
        for e, (x, y, rw, rh) in rects.items():
            pos = display.eye_offset(e) + scanline_of(w, h, spec.scan_direction)[y:y + rh, x:x + rw]
            self.pixels.append((e, slice(y, y + rh), slice(x, x + rw), pos.ravel()))
        self.frames: list[tuple[np.ndarray, np.ndarray]] = []
        self.written: dict[int, int] = {}   # refresh -> when its image reached the sink (host ns)
        self.lock = threading.Lock()

    def write(self, refresh, vsync_ns, image) -> None:
        w = self.display.spec.width_px
        times, light = [], []
        for e, rows, cols, pos in self.pixels:
            px = image[:, e * w:(e + 1) * w][rows, cols, 0].ravel()
            light.append(srgb_to_linear(px / 255.0))
            v_next = vsync_ns + int(round(self.display.period_ns))
            t = self.display.timing.photon_ns(vsync_ns, v_next, pos)
            times.append(np.full(pos.size, vsync_ns) if self.at_vsync else np.asarray(t, np.int64))
        with self.lock:                 # a late image cannot be seen before it exists (stamped under the lock
            now = time.monotonic_ns()   # the photodiode reads under: no tick before `now` misses it)
            self.frames.append((np.maximum(np.concatenate(times), now), np.concatenate(light)))
            del self.frames[:-64]
            self.written[refresh] = now

    def photodiode(self, t_ns):
        with self.lock:
            return _light_at(list(self.frames), t_ns)

    def close(self) -> None:
        pass


def _serve(tmp, display, hook, sink, frames=3000, stop_when=None, timeout_s=60.0):
    """The daemon on a thread (tests/warp/daemon_helpers.py) with the synthetic tracker on a thread
    of this process; stopped once ``stop_when(daemon)`` holds or after ``timeout_s``. (stats, daemon)."""
    source, _ = open_tracker_source("synthetic")
    tracker = start_tracker(source)
    d = InProcessDaemon(tmp, frames=frames, display=display, tracker=tracker, sink=sink, latency_test=hook)
    try:
        d.start()
        stats = d.join(2 * timeout_s) if stop_when is None else d.stop_when(stop_when, timeout_s)
    finally:
        tracker.stop()
    return stats, d.daemon


def _run_test(tmp, at_vsync=False):
    display = load_display("dk2", SETS)
    geometry = patch_geometry(display, "middle")
    sink = PhotodiodeSink(display, geometry["rects"], at_vsync=at_vsync)
    bus = FakeTesterBus(sink.photodiode, out_ns=400_000, in_ns=IN_NS)
    tester = open_tester("hid", device_factory=bus.device)
    hook = Hook(tester, display, rng=np.random.default_rng(7), at="middle", log=None)
    stats, daemon = _serve(tmp, display, hook, sink, stop_when=lambda d: bool(hook.tests) or hook.procedure.state == "failed")
    return stats, daemon, hook, bus, display, sink


def _against_truth(t, bus, sink):
    """(flips the tester saw before the patch's photon time, measured - expected ms, how late each
    image reached the sink, the host's mean delay in reading "test started" ms).

    What the tester can see of a flip starts at the latest of: the patch line's photon time in the
    daemon's record, the image reaching the sink (a late refresh), and the start-test report
    reaching the device (a loaded host may send it after the flip is already lit)."""
    counted = [m for m in t["measurements"] if m["counted"]]
    received = {d["command_id"]: d["received_ns"] for d in bus.detections}
    seen = {d["command_id"]: d["tick_ns"] for d in bus.detections}
    late = [max(0, sink.written[m["refresh"]] - m["photon_ns"]) for m in counted]
    early, visible = 0, []
    for m in counted:
        shown = max(m["photon_ns"], sink.written[m["refresh"]])
        gap = seen[m["command_id"]] - shown
        early += gap < -LINE_NS
        visible.append(max(shown, received[m["command_id"]]))
        assert seen[m["command_id"]] - visible[-1] < MS + LINE_NS, (m, gap)
    host_delay = np.mean([m["round_trip_ms"] * MS + m["start_ns"] - bus.started_at[m["command_id"]] for m in counted]) / 1e6
    truth = np.mean([v - m["start_ns"] for v, m in zip(visible, counted)]) / 1e6
    return early, t["measured_ms"] - (truth + IN_NS / 1e6 + 1.0 + host_delay), late, host_delay


def test_the_tester_recovers_the_daemons_latency(tmp_path):
    stats, daemon, hook, bus, display, sink = _run_test(tmp_path)
    lt = stats["latency_test"]
    assert lt["error"] is None and len(lt["tests"]) == 1, lt
    t = lt["tests"][0]
    counted = [m for m in t["measurements"] if m["counted"]]
    assert len(counted) == 20 and t["black_to_white_ms"]["count"] == 10 == t["white_to_black_ms"]["count"]
    assert bus.black[0] == 12.0 and bus.white[0] == 492.0       # calibrated on the panel's black and white
    # each flip's photon time is the daemon's own record: that refresh's vsync through the display timing
    rows = {int(r["refresh"]): r for r in daemon.ring.rows()}
    for m in counted:
        r = rows[m["refresh"]]
        v = int(r["vsync"])
        assert abs(m["photon_ns"] - int(display.timing.photon_ns(v, v + int(round(display.period_ns)), hook.line))) <= 2
        if not m["late"]:   # shown at the vsync its own refresh aimed at: decided within that row's warp
            assert int(r["warp_start"]) <= m["start_ns"] <= int(r["warp_end"]), (m, r)
        else:               # its refresh's image was late, shown at a later vsync: that vsync's own refresh
            # (if one aimed at it) woke after the flip, and the image it showed is not its own
            assert int(r["warp_start"]) < 0 or m["start_ns"] < int(r["wake"]), (m, r)
    implied = np.mean([m["photon_ns"] - m["start_ns"] for m in counted]) / 1e6
    assert t["daemon"]["decision_to_photon_ms"] == pytest.approx(implied, abs=1e-3)
    early, off, late, host_delay = _against_truth(t, bus, sink)
    # each flip: the tester's detecting tick is the first after the patch's photon time in the daemon's
    # record (or after the image reached the sink, when the record claims a time already past)
    assert early == 0
    # LibOVR's figure = flip-to-photon + the inbound USB trip + the 1 ms tick's quantisation (half a tick
    # at each end on average) + this host's delay in reading "test started" (the fake knows when it
    # was readable): recovered within one tick, the instrument's resolution
    assert abs(off) <= 1.0, (t["measured_ms"], off, host_delay, late)
    assert t["difference"]["measured_minus_daemon_ms"] == pytest.approx(t["measured_ms"] - t["daemon"]["decision_to_photon_ms"], abs=1e-3)
    # the device was driven with LibOVR's reports only (no DFU), and the display kept refreshing
    assert {d[0] for _, d in bus.features} == {5, 7, 8, 9}
    # warpd stats over the wire: the compact form fits the STATS payload's bound
    wire = daemon.stats(last=75)
    assert len(json.dumps(wire).encode()) < MAX_STATS_BYTES and "measurements" not in wire["latency_test"]["tests"][0]
    assert wire["latency_test"]["tests"][0]["measured_ms"] == t["measured_ms"]
    from warp.daemon_cli import _table

    row = [x for x in _table(wire).splitlines() if "latency tester" in x][0]
    assert f"{t['measured_ms']:.1f} ms / daemon {t['daemon']['decision_to_photon_ms']:.1f} / model" in row and len(row) <= 80
    assert stats["refreshes"] > 100


@pytest.mark.parametrize("feedback", [True, False])
def test_calibration_waits_for_the_panel_to_show_the_colour(tmp_path, feedback):
    """One refresh that takes longer than the settle (a loaded host): the white it draws reaches
    the panel only at the next vsync the daemon records. The settle counts from that photon time,
    so the tester calibrates on white. Negative control: LibOVR's settle from the decision
    (no display feedback) calibrates "white" on the black panel, and then no white flip could
    ever be detected (the stall this rule removes)."""
    display = load_display("dk2", SETS)
    geometry = patch_geometry(display, "middle")
    sink = PhotodiodeSink(display, geometry["rects"])
    bus = FakeTesterBus(sink.photodiode)
    hook = Hook(open_tester("hid", device_factory=bus.device), display, rng=np.random.default_rng(7))
    hook.procedure.display_feedback = feedback
    draw, slowed = hook.draw, []

    def slow_draw(targets, color):
        draw(targets, color)
        if color == (255, 255, 255) and not slowed:
            slowed.append(time.monotonic_ns())
            time.sleep(0.25)                     # this refresh's warp: 250 ms, past the 160 ms settle

    hook.draw = slow_draw
    calibrations = lambda: [t for t, d in bus.features if d[0] == 7]  # noqa: E731
    _serve(tmp_path, display, hook, sink, stop_when=lambda d: len(calibrations()) >= 2, timeout_s=30)
    assert slowed and len(calibrations()) == 2
    rows = hook.procedure
    if feedback:
        assert bus.black[0] == 12.0 and bus.white[0] == 492.0
        # the white was first on the panel after the slow refresh; calibrated 160 ms after that photon time
        assert calibrations()[1] >= rows.shown_ns + 160 * MS and rows.shown_ns > slowed[0] + 200 * MS
    else:
        assert bus.black[0] == 12.0 and bus.white[0] == 12.0


def test_negative_control_a_photodiode_that_ignores_the_scan_is_caught(tmp_path):
    stats, daemon, hook, bus, display, sink = _run_test(tmp_path, at_vsync=True)
    t = stats["latency_test"]["tests"][0]
    early, off, late, host_delay = _against_truth(t, bus, sink)
    # the per-flip check of the test above fails for every flip whose image reached the sink, and
    # whose start-test reached the tester, 2 ms before the patch's photon time (on this loaded
    # machine a later one is seen when it can be, whatever the photodiode assumes)
    counted = [m for m in t["measurements"] if m["counted"]]
    seen = {d["command_id"]: d["tick_ns"] for d in bus.detections}
    received = {d["command_id"]: d["received_ns"] for d in bus.detections}
    ready = [m for m in counted if max(sink.written[m["refresh"]], received[m["command_id"]]) + 2 * MS <= m["photon_ns"]]
    assert ready and all(seen[m["command_id"]] - m["photon_ns"] < -LINE_NS for m in ready), (early, len(ready), late)
    if len(ready) == len(counted):
        assert off < -1.0, (off, late)                        # and so does the figure


@pytest.mark.parametrize("case", ["never answers", "junk", "unplugged"])
def test_broken_testers_are_one_line_and_the_display_goes_on(tmp_path, case):
    display = load_display("dk2", SETS)
    bus = FakeTesterBus(lambda t: 0.0, answer=case != "never answers", junk=[b"\x02\x01\x00"] if case == "junk" else None)
    tester = open_tester("hid", device_factory=bus.device)
    logs = []
    timing = Timing(settle_pre_calibration_ns=20 * MS, settle_post_calibration_ns=20 * MS, timeout_test_started_ns=100 * MS)
    hook = Hook(tester, display, rng=np.random.default_rng(1), log=logs.append, timing=timing)
    if case == "unplugged":
        threading.Timer(0.5, bus.unplug).start()
    stats, daemon = _serve(tmp_path, display, hook, None, frames=120)
    lt = stats["latency_test"]
    assert stats["refreshes"] == 120 and lt["state"] == "failed" and lt["tests"] == []
    assert len(lt["errors"]) == 1 and "\n" not in lt["error"]
    want = {"never answers": "latency tester: no 'test started' answer within 100 ms, 3 times in a row",
            "junk": "latency tester: no 'test started' answer within 100 ms, 3 times in a row",
            "unplugged": "latency tester: unplugged or unreadable"}[case]
    assert lt["error"].startswith(want), lt["error"]
    assert logs == [f"warpd: {lt['error']}; the display keeps refreshing"]
    if case == "junk":
        assert lt["tester"]["bad_reports"] >= 3


def test_model_prediction_is_the_budgets_figure_at_the_position():
    m = model_prediction("warpd", "dk2", SETS, "middle")
    assert m["pipeline"] == "warpd" and 5.0 < m["view_latency_ms"] < 40.0
    first = model_prediction("warpd", "dk2", SETS, "first")
    assert first["view_latency_ms"] < m["view_latency_ms"]       # scanned first, seen first


@pytest.mark.parametrize("direction", ["top-to-bottom", "bottom-to-top", "left-to-right", "right-to-left"])
@pytest.mark.parametrize("eyes", ["simultaneous", "sequential"])
@pytest.mark.parametrize("at", ["first", "middle", "last"])
def test_patch_covers_the_scan_positions_it_claims(direction, eyes, at):
    display = load_display("dk2", [*SETS, f"scanout.direction={direction}", f"scanout.eyes={eyes}"])
    g = patch_geometry(display, at)
    spec = display.spec
    scan = scanline_of(spec.width_px, spec.height_px, direction)
    covered = set()
    for e, (x, y, w, h) in g["rects"].items():
        assert 0 <= x and x + w <= spec.width_px and 0 <= y and y + h <= spec.height_px
        covered |= set((display.eye_offset(e) + scan[y:y + h, x:x + w]).ravel().tolist())
    a, b = g["lines"]
    assert covered == set(range(a, b)) and b - a == g["size_px"] and g["line"] == a + g["size_px"] // 2
    want = {"first": 0, "middle": display.timing.lines // 2, "last": display.timing.lines - 1}[at]
    assert a <= want < b


def test_the_testers_button_starts_a_test(tmp_path):
    display = load_display("dk2", SETS)
    bus = FakeTesterBus(lambda t: 0.0)
    hook = Hook(open_tester("hid", device_factory=bus.device), display, rng=np.random.default_rng(1), auto_start=False)
    pressed = []

    def stop_when(d):
        if d.ring.count >= 20 and not pressed:
            assert hook.procedure.state == "idle" and [r[0] for _, r in bus.features] == [5, 9]
            bus.press_button()
            pressed.append(d.ring.count)
        return any(r[0] == 7 for _, r in bus.features)      # calibrating: the test runs

    stats, daemon = _serve(tmp_path, display, hook, None, stop_when=stop_when, timeout_s=30)
    assert pressed and stats["latency_test"]["state"] in ("calibrated_black", "settle_white")
