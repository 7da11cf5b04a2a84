"""End to end: ``warpd serve --pattern rig`` with a synthetic head making sudden turns, a simulated
rig whose photodiode reads the daemon's actual output (its sink) at one spot of the panel and
whose gyro is the daemon's synthetic head; measure-rig must recover, within 1 ms, the latency
the daemon's own records imply for that spot: from each movement's onset to the first refresh
whose pose sample follows it, to that refresh's photon time at the photodiode's scanline (for a
movement whose crossing refresh lies within the photodiode's noise of the threshold: within a
refresh)."""

from __future__ import annotations

import numpy as np
import pytest

from latency import rig
from latency.onsets import stats_ms
from warp.color import srgb_to_linear
from warp.daemon import Daemon, ServeOptions, load_display
from warp.daemon.moves import MovesHead, parse_moves
from warp.daemon.pattern import RIG_SPAN_DEG, rig_image
from warp.daemon.trackers import SyntheticSource, open_tracker_source, start_tracker
from warp.eye import Fov
from warp.scan import scanline_of

SPOT = 5          # the photodiode sees (2 SPOT + 1)^2 pixels around the middle of the left eye
RIG_HZ = 4000.0   # the rig's sample rate: a quarter of a millisecond between its samples


class PhotodiodeSink:
    """A sink the daemon feeds each refresh's image: keeps the spot's mean linear light."""

    needs_pixels = True

    def __init__(self, x: int, y: int) -> None:
        self.x, self.y = x, y
        self.light: dict[int, float] = {}

    def write(self, refresh: int, vsync_ns: int, image: np.ndarray) -> None:
        patch = image[self.y - SPOT:self.y + SPOT + 1, self.x - SPOT:self.x + SPOT + 1, :3]
        self.light[refresh] = float(srgb_to_linear(patch / 255.0).mean())

    def close(self) -> None:
        pass


def test_rig_pattern_is_affine_in_yaw():
    fov = Fov.from_degrees(-60, 60, 45, -45)
    img = rig_image(121, 3, fov)
    x = np.tan(fov.left) + (np.arange(121) + 0.5) / 121 * (np.tan(fov.right) - np.tan(fov.left))
    yaw = -np.degrees(np.arctan(x))
    light = srgb_to_linear(img[1, :, 0] / 255.0)
    inside = np.abs(yaw) < RIG_SPAN_DEG / 2 - 1
    np.testing.assert_allclose(light[inside], 0.5 + yaw[inside] / RIG_SPAN_DEG, atol=4e-3)   # 8-bit sRGB steps
    assert (img[0] == img[2]).all()


def test_moves_head_closed_form():
    h = MovesHead(amp_deg=20, every_s=0.77, move_ms=150)
    t = np.arange(0, 2 * 770_000_000, 100_000)
    yaw = np.array([h.yaw_deg(int(x)) for x in t])
    rate = np.array([h.yaw_rate_dps(int(x)) for x in t])
    trapezoid = np.concatenate([[0.0], np.cumsum(0.5 * (rate[1:] + rate[:-1])) * 1e-4])
    np.testing.assert_allclose(trapezoid, yaw - yaw[0], atol=1e-4)
    on = h.onset_ns(800_000_000, 2.0)
    assert h.yaw_deg(on) == pytest.approx(18.0, abs=1e-6)    # the turn back has covered 2 degrees
    with pytest.raises(Exception, match="move_ms must be shorter"):
        parse_moves("moves:every_s=0.2,move_ms=300")
    source, head = open_tracker_source("moves:amp_deg=10")
    assert isinstance(head, MovesHead) and head.amp_deg == 10
    source.close()


def test_measure_rig_recovers_the_latency_the_daemon_records_imply(tmp_path, gl_session):
    gl_session.__enter__()
    display = load_display("dk2", ["display.width_px=96", "display.height_px=108"])
    spec = display.spec
    x, y = spec.width_px // 2, spec.height_px // 2           # middle of the left eye (left half of the image)
    line = int(scanline_of(spec.width_px, spec.height_px, spec.scan_direction)[y, x]) + display.eye_offset(0)
    head = MovesHead(amp_deg=20.0, every_s=0.77, move_ms=150.0, rate_hz=1000.0)
    tracker = start_tracker(SyntheticSource(head))
    sink = PhotodiodeSink(x, y)
    frames = int(round(6.5 * float(display.refresh_hz)))
    d = Daemon(gl_session, display, tracker, ServeOptions(tmp_path / "warpd.sock", frames=frames, predict="none",
                                                          pattern="rig"), sink=sink)
    try:
        d.run()
    finally:
        tracker.stop()
    rows = d.ring.rows()
    period = int(round(display.period_ns))
    photon = np.asarray(display.timing.photon_ns(rows["vsync"], rows["vsync"] + period, line), dtype=np.int64)
    light = np.array([sink.light[int(r)] for r in rows["refresh"]])
    assert np.ptp(light) > 0.1                                # the spot follows the head

    # the rig: samples on its own clock (here the monotonic clock, in microseconds) from the first
    # photon on; the photodiode reads the newest refresh lit at its line, the gyro the head
    rng = np.random.default_rng(5)
    t = np.arange(photon[0] + 10_000_000, photon[-1], int(1e9 / RIG_HZ), dtype=np.int64)
    shown = np.searchsorted(photon, t, side="right") - 1
    counts = np.clip(np.rint(light[shown] * 1000 + rng.normal(0, 0.3, t.size)), 0, 1023)
    gyro = np.array([head.yaw_rate_dps(int(s)) for s in t]) + rng.normal(0, 0.05, t.size)
    lines = [f"{(s // 1000) % (1 << 32)},0.000,{g:.4f},0.000,{int(c)}" for s, g, c in zip(t, gyro, counts)]
    rec = rig.parse_lines(lines, "simulated rig")
    a, axis = rig.measure(rec)
    assert axis == "y" and a.events >= 6

    # what the records imply, per movement: its onset (the head's angle crossing the same
    # threshold, closed form), the first refresh whose pose sample follows it, that refresh's
    # photon time at the photodiode's line
    t0 = (t[0] // 1000) * 1000                                   # the rig's clock, 0 at its first sample
    implied, margin_deg, span = [], [], []
    sample = rows["pose_sample"]                                 # one value per image shown
    for m in a.motion_onsets_ns:
        onset = head.onset_ns(int(m + t0), a.threshold)
        k = int(np.flatnonzero(sample >= onset)[0])
        implied.append(photon[k] - onset)
        # the photons from the first showing of the image before refresh k's to the first showing
        # of the image after it: where an onset on either side of the threshold can read
        first = k - 1
        while first > 0 and sample[first - 1] == sample[k - 1]:
            first -= 1
        after = k + int(np.argmax(sample[k:] != sample[k]))
        span.append((photon[first] - onset, photon[after] - onset))
        # how far that refresh's pose is past the threshold, and the refresh before it short of
        # it: the head's angle there against its angle at the onset (closed form)
        at = head.yaw_deg(onset)
        margin_deg.append(min(abs(head.yaw_deg(int(rows["pose_sample"][j])) - at) for j in (k - 1, k)))
        assert abs((m + t0) - onset) < 0.5e6                     # the gyro's onset is the head's
    implied = np.asarray(implied, dtype=np.float64)
    diff = (a.latencies_ns - implied) / 1e6
    # a refresh whose angle is within the photodiode's noise and rounding (three ADC counts) of the
    # threshold may or may not read as crossing it: there the onset is that refresh's photon time,
    # the image's before or after it, or (the crossing rule's midpoint of a signal flickering
    # across the level) between them. Which events those are follows from the records.
    count_deg = RIG_SPAN_DEG / 1000.0                            # one ADC count: 1/1000 of the span
    clear = np.asarray(margin_deg) > 3 * count_deg
    print("measured - implied per event (ms):", np.round(diff, 2), "clear:", clear.astype(int))
    print("implied (ms):", np.round(implied / 1e6, 2), "missed refreshes:", int(rows["missed"].sum()), "of", rows.size)
    assert clear.sum() >= 4, margin_deg                         # enough events to hold to 1 ms
    assert np.all(np.abs(diff[clear]) < 1.0), diff
    assert abs(diff[clear].mean()) < 1.0
    for lat, (lo, hi), ok in zip(a.latencies_ns, span, clear):
        assert ok or lo - 1e6 < lat < hi + 1e6, (lat, lo, hi)
    measured = stats_ms(a.latencies_ns)
    # negative control: the same records read to the vsync instead of the photon time at the
    # photodiode's line are told apart (the check can fail)
    to_vsync = [rows["vsync"][int(np.flatnonzero(rows["pose_sample"] >= head.onset_ns(int(m + t0), a.threshold))[0])]
                - head.onset_ns(int(m + t0), a.threshold) for m in a.motion_onsets_ns]
    assert abs(measured["mean"] - np.mean(to_vsync) / 1e6) > 2.0


def test_warpd_serve_pattern_rig_from_the_command_line(tmp_path, capsys, serve_keeps_mesa_environment):
    """``warpd serve --pattern rig --tracker moves`` through the command line: the PNG sink shows
    the gradient (brighter towards the left, every row alike), and the pattern is checked."""
    from PIL import Image

    from warp.cli import main

    small = ["--set", "display.width_px=48", "--set", "display.height_px=54"]
    rc = main(["serve", "--socket", str(tmp_path / "run" / "w.sock"), *small, "--pattern", "rig", "--tracker",
               "moves:amp_deg=5", "--frames", "3", "--sink", f"png:{tmp_path / 'png'}"])
    assert rc == 0, capsys.readouterr().err
    img = np.asarray(Image.open(sorted((tmp_path / "png").glob("refresh-*.png"))[-1]))[..., 0].astype(int)
    left_eye = img[:, :48]
    assert left_eye[:, 4].mean() > left_eye[:, 43].mean() + 40          # yaw left is brighter
    assert np.abs(np.diff(left_eye[5:-5], axis=0)).max() <= 2            # the same on every row
    assert main(["serve", "--socket", str(tmp_path / "w2.sock"), *small, "--pattern", "bogus"]) == 2
    assert "--pattern" in capsys.readouterr().err
