"""End to end: recorded head motion through devices → latency → warp, per scanline.

The real x-io recording is fused into head orientations and kept in a pose history (devices/);
the late-scheduled time-warp pipeline on the CV1 headset (latency/) says, for each refresh,
which frame is shown, when its view was sampled, and the photon time of every scanline; the
compositor (warp/) re-projects the scene rendered at the frame's view pose to the head poses at
the first and last scanline's photon times (a perfect predictor: the recording itself), with
the poses' ages, so the warp-age limits apply (CV1's bottom lines are 46 ms old: past the 40 ms
limit, so they are held at the 40 ms point and faded).

The truth each displayed row is compared with is computed here, independently of the model and
of warp/limits: photon times from the headset's numbers (vsync n at floor(n * 1e9 / refresh),
vertical blank, the line's share of active scanout, the panel's delay), the limited pose by
scipy's Slerp, the fade by its formula, applied in linear light. A model whose scanline timing
were wrong would pick the wrong poses and ages and fail; so does the negative control, which
warps with one pose and one age per refresh (the scanout ignored).
"""

import sys
from fractions import Fraction
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation, Slerp

from devices.fusion import fuse_trace
from devices.history import PoseHistory
from devices.pose import Pose, angle_between_deg
from devices.readers import load_trace
from latency import load_pipeline, simulate
from latency.shown import Showing
from warp.color import linear_to_srgb, srgb_to_linear
from warp.compositor import Compositor
from warp.eye import DisplaySpec, Fov
from warp.gpu import EyeTextures
from warp.limits import DEFAULT_LIMITS
from warp.scene import render_scene

sys.path.insert(0, str(Path(__file__).resolve().parent))
from gl_context import ctx, gl_session  # noqa: E402,F401 - the GL fixtures, for this module only

XIO = Path(__file__).resolve().parents[1] / "data" / "imu" / "xio-fusion-sensor_data.csv"
DISPLAY = DisplaySpec(96, 80, Fov.from_degrees(-40, 40, 34, -34))
# The eye buffer is rendered wider than the display (overscan) and at 1.5x its pixel density, so
# that every displayed pixel has a source and resampling adds little error of its own.
SOURCE_FOV = Fov.from_degrees(-52, 52, 46, -46)
BANDS = 5                           # the display's rows are compared in 5 bands of 16, top to bottom
# /255, mean over a band of 16 rows. At this small display, resampling the scene's sharp checker
# edges alone costs up to 5.2/255 in the busiest band (a single-pose warp against the scene
# rendered at that pose, measured on these refreshes); tests/warp pin 2/255 on their geometry.
TOLERANCE = 6.0
MAX_AGE_NS, FADE_NS = DEFAULT_LIMITS.max_age_ns, DEFAULT_LIMITS.fade_ns


def _source_size() -> tuple[int, int]:
    d, s = DISPLAY.fov.tangents(), SOURCE_FOV.tangents()
    scale = 1.5
    return (round(scale * DISPLAY.width_px * (s[1] - s[0]) / (d[1] - d[0])),
            round(scale * DISPLAY.height_px * (s[2] - s[3]) / (d[2] - d[3])))


@pytest.fixture(scope="module")
def head():
    """Pose history of the fused recording, and the trace time of its fastest head turn (ns)."""
    if not XIO.is_file():
        pytest.fail(f"the x-io recording is missing: expected {XIO} (shipped in the repository's data/ folder)")
    imu = load_trace(XIO)
    poses = fuse_trace(imu)
    history = PoseHistory(capacity=len(poses))
    for row in poses.data:
        history.push(int(row["t_ns"]), (row["qx"], row["qy"], row["qz"], row["qw"]))
    rate = np.linalg.norm(np.stack([imu.data["gx"], imu.data["gy"], imu.data["gz"]], axis=1), axis=1)
    smooth = np.convolve(rate, np.ones(25) / 25, mode="same")   # 250 ms at 100 Hz
    return history, int(imu.data["t_ns"][int(np.argmax(smooth))])


@pytest.fixture(scope="module")
def run():
    cfg = load_pipeline("carmack/timewarp", headset="cv1", frames=12, seed=3)
    return cfg, simulate(cfg)


def _photon_ns(cfg, n: int, line: int) -> int:
    """Photon time of scan line ``line`` in refresh ``n``, from the headset's own numbers."""
    v = cfg.values
    hz = Fraction(v["display.refresh_hz"]).limit_denominator(1_000_000)
    vsync = n * 10**9 * hz.denominator // hz.numerator
    next_vsync = (n + 1) * 10**9 * hz.denominator // hz.numerator
    vblank = round(v["scanout.vblank_ms"] * 1e6)
    lines = v["display.height_px"]                       # CV1: top-to-bottom, both eyes together
    scan = vsync + vblank + line * (next_vsync - vsync - vblank) // lines
    period_ms = 1e3 / float(hz)
    delay_ms = (v["display.processing_ms"] + v["display.buffered_frames"] * period_ms + v["display.switching_ms"] / 2
                + (v["display.illumination_ms"] / 2 if v["display.persistence"] == "low" else 0.0))
    return scan + round(delay_ms * 1e6)


def test_model_photon_times_per_scanline_match_the_headsets_numbers(run):
    cfg, log = run
    assert cfg.scanout.direction == "top-to-bottom" and cfg.scanout.eyes == "simultaneous"
    lines = np.array([0, 1, 599, 600, 1198, 1199])
    sh = Showing(cfg, log).refreshes(cfg.warmup_frames, cfg.frames, lines)
    expected = [[_photon_ns(cfg, int(n), int(p)) for p in lines] for n in sh.refresh]
    np.testing.assert_array_equal(sh.photon, expected)


def _limited(render: Rotation, target: Rotation, age_ns: int) -> Rotation:
    """The limit, independently: past MAX_AGE_NS the aim is held at that point of the arc."""
    if age_ns <= MAX_AGE_NS:
        return target
    return Slerp([0.0, 1.0], Rotation.concatenate([render, target]))([MAX_AGE_NS / age_ns])[0]


def _gain(age_ns: float) -> float:
    return float(np.clip(1.0 - (age_ns - MAX_AGE_NS) / FADE_NS, 0.0, 1.0))


def _expected(ctx, render_pose: Pose, first: tuple[Pose, int], last: tuple[Pose, int]) -> np.ndarray:
    """What the display should show, row by row: row r the scene at the limited pose of that row
    (slerp across the scan, t = r / (H - 1), between the limited first and last poses), faded by
    the row's gain (linear across the scan between the first and last scanline's), in linear light."""
    r = render_pose.rotation
    a = _limited(r, first[0].rotation, first[1])
    b = _limited(r, last[0].rotation, last[1])
    n = DISPLAY.height_px - 1
    t = np.arange(DISPLAY.height_px) / n
    poses = Slerp([0.0, 1.0], Rotation.concatenate([a, b]))(t).as_quat()
    out = np.empty((DISPLAY.height_px, DISPLAY.width_px, 3))
    for row, q in enumerate(poses):
        image = render_scene(ctx, Pose(tuple(q)), DISPLAY.fov, DISPLAY.width_px, DISPLAY.height_px).color[row, :, :3]
        gain = (1 - t[row]) * _gain(first[1]) + t[row] * _gain(last[1])
        out[row] = np.round(linear_to_srgb(srgb_to_linear(image / 255.0) * gain) * 255.0)
    return out


def _warp_errors(ctx, head, run, per_scanline: bool) -> list[dict]:
    history, turn_ns = head
    cfg, log = run
    showing = Showing(cfg, log)
    lines = cfg.scan_lines
    sh = showing.refreshes(cfg.warmup_frames, cfg.frames, np.array([0, lines - 1]))
    origin = turn_ns - int(sh.measured[0, 0])        # model time 0 lands just before the fastest turn
    comp = Compositor(ctx, DISPLAY)
    width, height = _source_size()
    results = []
    for i, n in enumerate(sh.refresh[:8]):
        frame = log.frames[int(sh.frame[i, 0])]
        render_t = frame.view_measured
        render_pose = history.get(origin + render_t).pose
        # the poses and ages at the first and last scanline's photon time (truth: independent)
        t_first, t_last = _photon_ns(cfg, int(n), 0), _photon_ns(cfg, int(n), lines - 1)
        first = (history.get(origin + t_first).pose, t_first - render_t)
        last = (history.get(origin + t_last).pose, t_last - render_t)
        # what the compositor is given: the model's own photon times
        m_first, m_last = int(sh.photon[i, 0]), int(sh.photon[i, 1])
        if not per_scanline:                        # negative control: the scanout ignored
            m_last = m_first
        p_first, p_last = history.get(origin + m_first).pose, history.get(origin + m_last).pose
        eye = render_scene(ctx, render_pose, SOURCE_FOV, width, height)
        source = EyeTextures(ctx, eye)
        warped = comp.composite(source, p_first, p_last, age_ns=m_first - render_t, age_end_ns=m_last - render_t)
        image = warped.read()[..., :3].astype(float)
        source.release()
        expected = _expected(ctx, render_pose, first, last)
        stale = render_scene(ctx, render_pose, DISPLAY.fov, DISPLAY.width_px, DISPLAY.height_px).color[..., :3]
        bands = np.array_split(np.arange(DISPLAY.height_px), BANDS)
        results.append({
            "turned_deg": angle_between_deg(render_pose.orientation, first[0].orientation),
            "ages_ms": (first[1] / 1e6, last[1] / 1e6),
            "errors": [float(np.abs(image[b] - expected[b]).mean()) for b in bands],
            "stale_top": float(np.abs(stale[bands[0]].astype(float) - expected[bands[0]]).mean()),
        })
    comp.release()
    return results


def test_per_scanline_warp_with_limits_on_real_head_motion_matches_ground_truth(ctx, head, run):
    results = _warp_errors(ctx, head, run, per_scanline=True)
    # CV1's bottom lines are past the 40 ms limit: held back and faded; the top lines are not
    assert all(r["ages_ms"][0] < MAX_AGE_NS / 1e6 < r["ages_ms"][1] for r in results), [r["ages_ms"] for r in results]
    moving = [r for r in results if r["turned_deg"] > 1.0]
    assert len(moving) >= 2, f"too little head motion in the chosen stretch of the recording: {results}"
    for r in results:
        assert max(r["errors"]) < TOLERANCE, r
    for r in moving:
        assert r["stale_top"] > 10 * r["errors"][0], r      # the warp did the work


def test_negative_control_one_pose_per_refresh_fails_the_same_check(ctx, head, run):
    """Warping every line with the first line's pose and age (no scanout in the timing: the old
    one-pose-per-refresh test) misses the bottom rows by far more than the tolerance (about
    30/255: wrong pose and no fade), so the check above can fail."""
    results = _warp_errors(ctx, head, run, per_scanline=False)
    assert all(r["errors"][-1] > 3 * TOLERANCE for r in results), [r["errors"] for r in results]
