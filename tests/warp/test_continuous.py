"""Continuous warp: band geometry, bands warped with their own poses into one image, callback
order, and the scene ground truth per band."""

import numpy as np
import pytest

from devices.pose import Pose, slerp
from warp.compositor import Compositor
from warp.continuous import ContinuousWarp
from warp.errors import WarpError
from warp.eye import SCAN_DIRECTIONS, DisplaySpec, EyeBuffer, Fov
from warp.gpu import DisplayTarget, EyeTextures
from warp.rotation import RotationWarp
from warp.scan import bands, scanline_count, scanline_of
from warp.scene import render_scene

W, H = 96, 80
FOV = Fov.from_degrees(-45, 45, 40, -40)


@pytest.mark.parametrize("scan", SCAN_DIRECTIONS)
@pytest.mark.parametrize("count", [1, 3, 16])
def test_bands_tile_the_display_once_in_scan_order(scan, count):
    cover = np.zeros((H, W), int)
    line = scanline_of(W, H, scan)
    last = -1
    for b in bands(W, H, scan, count):
        x, y, w, h = b.rect
        cover[y : y + h, x : x + w] += 1
        inside = line[y : y + h, x : x + w]
        assert inside.min() == b.first_line == last + 1 and inside.max() == b.last_line
        last = b.last_line
    assert last == scanline_count(W, H, scan) - 1
    np.testing.assert_array_equal(cover, 1)


def test_too_many_bands_is_an_error():
    with pytest.raises(WarpError, match="bands"):
        bands(W, H, "top-to-bottom", H + 1)


@pytest.mark.parametrize("scan", SCAN_DIRECTIONS)
def test_bands_fed_the_frame_interpolation_reproduce_the_single_pass(ctx, pattern, euler_pose, scan):
    """When each band gets the poses the single-pass warp would give its first and last
    scanline, B bands produce the same image as one pass."""
    display = DisplaySpec(W, H, FOV, scan)
    src = EyeTextures(ctx, EyeBuffer(pattern(W, H), Pose(), FOV))
    start, end = euler_pose(-6, 3, 1), euler_pose(7, -4)
    warp = RotationWarp(ctx)
    one, many = DisplayTarget(ctx, W, H), DisplayTarget(ctx, W, H)
    one.clear()
    warp.render(src, display, start, end, one)
    many.clear()
    calls = []

    def poses(band):
        calls.append(band.index)
        return slerp(start, end, band.t_first), slerp(start, end, band.t_last)

    used = ContinuousWarp(warp, bands=7).render(src, display, poses, many)
    assert calls == list(range(7)) and [u.band.index for u in used] == calls
    np.testing.assert_allclose(many.read().astype(int), one.read().astype(int), atol=1)
    for obj in (one, many, warp, src):
        obj.release()


def test_each_band_uses_its_own_poses_and_touches_only_its_rows(ctx, pattern, euler_pose):
    """Band k is warped with a yaw of 3k degrees: its rows equal a whole-frame warp at 3k."""
    display = DisplaySpec(W, H, FOV, "top-to-bottom")
    src = EyeTextures(ctx, EyeBuffer(pattern(W, H), Pose(), FOV))
    warp = RotationWarp(ctx)
    target = DisplayTarget(ctx, W, H)
    target.clear()
    ContinuousWarp(warp, bands=4).render(src, display, lambda b: (euler_pose(3 * b.index), None), target)
    out = target.read()
    whole = DisplayTarget(ctx, W, H)
    for b in bands(W, H, "top-to-bottom", 4):
        whole.clear()
        warp.render(src, display, euler_pose(3 * b.index), None, whole)
        x, y, w, h = b.rect
        np.testing.assert_allclose(out[y : y + h].astype(int), whole.read()[y : y + h].astype(int), atol=1)
    for obj in (whole, target, warp, src):
        obj.release()


def test_bad_callback_result_is_named(ctx, pattern):
    display = DisplaySpec(W, H, FOV)
    comp = Compositor(ctx, display)
    src = EyeTextures(ctx, EyeBuffer(pattern(W, H), Pose(), FOV))
    with pytest.raises(WarpError, match="band 0"):
        comp.composite_continuous(src, lambda b: "not poses", bands=2)
    comp.release()
    src.release()


@pytest.mark.parametrize("scan", ["top-to-bottom", "right-to-left"])
def test_continuous_warp_matches_the_scene_per_band(ctx, euler_pose, scan):
    """16 bands racing a head that turns 300 deg/s: each band's middle scanline matches the
    scene rendered at that scanline's own pose, as the callback supplied it."""
    gw, gh = 256, 208
    src_fov, disp_fov = Fov.from_degrees(-55, 55, 50, -50), Fov.from_degrees(-40, 40, 35, -35)
    src = render_scene(ctx, Pose(), src_fov, round(gw * 1.5 * 1.7), round(gh * 1.5 * 1.7))
    display = DisplaySpec(gw, gh, disp_fov, scan)
    n = scanline_count(gw, gh, scan)
    frame_s = 1 / 60

    def truth_pose(line: int) -> Pose:  # 300 deg/s yaw plus a little pitch, from -2.5 degrees
        s = line / (n - 1) * frame_s
        return euler_pose(-2.5 + 300 * s, 60 * s)

    comp = Compositor(ctx, display)
    tex = EyeTextures(ctx, src)
    target, used = comp.composite_continuous(tex, lambda b: (truth_pose(b.first_line), truth_pose(b.last_line)), bands=16)
    out = target.read()
    line = scanline_of(gw, gh, scan)
    errors = []
    for view in used:
        mid = (view.band.first_line + view.band.last_line) // 2
        truth = render_scene(ctx, truth_pose(mid), disp_fov, gw, gh).color
        errors.append(np.abs(out[..., :3].astype(float) - truth[..., :3])[line == mid].mean())
    assert len(errors) == 16
    assert np.mean(errors) < 2.0, f"per-band mean abs errors /255: {np.round(errors, 2)}"
    comp.release()
    tex.release()


@pytest.mark.parametrize("mode", ["rotation", "forward-depth", "reverse-depth"])
def test_every_warp_mode_runs_in_bands(ctx, euler_pose, mode):
    """Through the compositor, bands fed the single pass's per-scanline poses reproduce the
    single pass for each warp of the common interface (depth modes: a translation too)."""
    display = DisplaySpec(W, H, FOV, "top-to-bottom")
    src = EyeTextures(ctx, render_scene(ctx, Pose(), FOV, W, H))
    start, end = euler_pose(-3, 1, position=(0.02, 0.0, 0.0)), euler_pose(4, -2, position=(0.04, 0.01, 0.0))
    comp = Compositor(ctx, display, mode=mode)
    single = comp.composite(src, start, end).read()
    banded, _ = comp.composite_continuous(src, lambda b: (slerp(start, end, b.t_first), slerp(start, end, b.t_last)), bands=5)
    np.testing.assert_allclose(banded.read().astype(int), single.astype(int), atol=1)
    comp.release()
    src.release()
