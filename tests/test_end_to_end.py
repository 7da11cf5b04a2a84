"""End to end: recorded head motion through devices → latency → warp.

The real x-io recording is fused into head orientations and kept in a pose history (devices/);
the late-scheduled time-warp pipeline on the CV1 headset (latency/) says, for each refresh, when
the shown frame's view was sampled and when the warp sampled the sensor; the compositor (warp/)
re-projects the test scene rendered at the first instant to the pose of the second. The warped
image must match the scene rendered directly at the warp's pose, and be far closer to it than
the frame shown unwarped: the article's claim, checked on real head motion.
"""

from pathlib import Path

import numpy as np
import pytest

from devices.fusion import fuse_trace
from devices.history import PoseHistory
from devices.pose import angle_between_deg
from devices.readers import load_trace
from latency import load_pipeline, simulate
from warp.compositor import Compositor
from warp.eye import DisplaySpec, Fov
from warp.gpu import EyeTextures
from warp.scene import render_scene

XIO = Path(__file__).resolve().parents[1] / "data" / "imu" / "xio-fusion-sensor_data.csv"
DISPLAY = DisplaySpec(96, 80, Fov.from_degrees(-40, 40, 34, -34))
# The eye buffer is rendered wider than the display (overscan) and at 1.5x its pixel density, so
# that every displayed pixel has a source and resampling adds little error of its own.
SOURCE_FOV = Fov.from_degrees(-52, 52, 46, -46)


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


def test_time_warp_on_real_head_motion_matches_ground_truth(ctx, head):
    history, turn_ns = head
    cfg = load_pipeline("carmack/timewarp", headset="cv1", frames=12, seed=3)
    log = simulate(cfg)
    warps = [w for w in log.warps if w.frame >= 0 and w.on_time][2:10]
    assert warps, "the model logged no on-time warps"
    origin = turn_ns - warps[0].measured       # model time 0 lands just before the fastest turn
    comp = Compositor(ctx, DISPLAY)
    width, height = _source_size()
    results = []  # (degrees turned between render and warp sample, warped error, unwarped error), /255
    for w in warps:
        render_pose = history.get(origin + log.frames[w.frame].view_measured).pose
        warp_pose = history.get(origin + w.measured).pose
        eye = render_scene(ctx, render_pose, SOURCE_FOV, width, height)
        source = EyeTextures(ctx, eye)
        warped = comp.composite(source, warp_pose).read()[..., :3].astype(float)
        source.release()
        truth = render_scene(ctx, warp_pose, DISPLAY.fov, DISPLAY.width_px, DISPLAY.height_px).color[..., :3]
        stale = render_scene(ctx, render_pose, DISPLAY.fov, DISPLAY.width_px, DISPLAY.height_px).color[..., :3]
        assert (warped.max(axis=2) > 0).all(), "a displayed pixel had no source despite the overscan"
        results.append((angle_between_deg(render_pose.orientation, warp_pose.orientation),
                        np.abs(warped - truth).mean(), np.abs(stale.astype(float) - truth).mean()))
    comp.release()
    moving = [r for r in results if r[0] > 1.0]
    assert len(moving) >= 2, f"too little head motion in the chosen stretch of the recording: {results}"
    # 4/255: at this small display the comparison is bounded by resampling the scene's sharp
    # checker edges (about 3/255 for any 6-degree turn, a pure yaw included); the unit tests in
    # tests/warp pin the 2/255 figure on their own geometry.
    for turned, warp_error, stale_error in results:
        assert warp_error < 4.0, f"warped frame differs from ground truth by {warp_error:.2f}/255 ({turned:.2f} deg turn)"
    for turned, warp_error, stale_error in moving:
        assert stale_error > 10 * warp_error, f"{turned:.2f} deg: unwarped {stale_error:.2f}/255 vs warped {warp_error:.2f}/255"
