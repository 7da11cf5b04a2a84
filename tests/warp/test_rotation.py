"""RotationWarp: identity, the numpy reference (every scan direction, both interpolations, both
edge modes, motion blur), ground truth from the test scene, per-scanline rows, and the
slerp/lerp gap."""

import numpy as np
import pytest

from devices.pose import Pose, slerp
from warp.errors import WarpError
from warp.eye import SCAN_DIRECTIONS, DisplaySpec, EyeBuffer, Fov
from warp.gpu import DisplayTarget, EyeTextures
from warp.reference import reference_rotation_warp
from warp.rotation import RotationWarp, interpolated_matrix, interpolation_error_deg
from warp.scan import scanline_count, scanline_of
from warp.scene import render_scene

W, H = 96, 80
SOURCE_FOV = Fov.from_degrees(-45, 45, 40, -40)


def run_warp(ctx, eye: EyeBuffer, display: DisplaySpec, start: Pose, end: Pose | None, **options) -> np.ndarray:
    tex = EyeTextures(ctx, eye)
    target = DisplayTarget(ctx, display.width_px, display.height_px)
    warp = RotationWarp(ctx, **options)
    target.clear()
    warp.render(tex, display, start, end, target)
    out = target.read()
    for obj in (warp, target, tex):
        obj.release()
    return out


@pytest.mark.parametrize("scan", SCAN_DIRECTIONS)
@pytest.mark.parametrize("interp", ["slerp", "lerp"])
def test_identity_warp_reproduces_the_input(ctx, pattern, euler_pose, scan, interp):
    pose = euler_pose(30, -10, 5)  # any pose: only the difference matters
    img = pattern(W, H)
    out = run_warp(ctx, EyeBuffer(img, pose, SOURCE_FOV), DisplaySpec(W, H, SOURCE_FOV, scan), pose, pose, interp=interp)
    np.testing.assert_allclose(out.astype(int), img.astype(int), atol=1)


CASES = [
    # (display fov, start yaw/pitch/roll, end yaw/pitch/roll)
    ((-45, 45, 40, -40), (4, 2, 0), (-6, -3, 2)),
    ((-35, 35, 30, -30), (-8, 0, 4), (10, 5, -3)),  # overscan: display narrower than the source
    ((-50, 40, 45, -35), (0, 0, 0), (0, 12, 0)),  # asymmetric display fov, pitch only
]


@pytest.mark.parametrize("scan", SCAN_DIRECTIONS)
@pytest.mark.parametrize("interp", ["slerp", "lerp"])
@pytest.mark.parametrize("case", CASES)
def test_shader_matches_the_numpy_reference(ctx, pattern, euler_pose, scan, interp, case):
    fov, a, b = case
    display = DisplaySpec(W, H, Fov.from_degrees(*fov), scan)
    eye = EyeBuffer(pattern(W, H), euler_pose(1, 1, 0), SOURCE_FOV)
    start, end = euler_pose(*a), euler_pose(*b)
    out = run_warp(ctx, eye, display, start, end, interp=interp)
    ref, has = reference_rotation_warp(eye, display, start, end, interp=interp)
    assert has.mean() > 0.5
    np.testing.assert_allclose(out.astype(int), ref.astype(int), atol=1)


@pytest.mark.parametrize("edge", ["black", "clamp"])
def test_edge_modes_match_the_reference(ctx, pattern, euler_pose, edge):
    display = DisplaySpec(W, H, SOURCE_FOV, "top-to-bottom")
    eye = EyeBuffer(pattern(W, H), Pose(), SOURCE_FOV)
    start, end = euler_pose(15, 8), euler_pose(12, 4)
    out = run_warp(ctx, eye, display, start, end, edge=edge)
    ref, has = reference_rotation_warp(eye, display, start, end, edge=edge)
    np.testing.assert_allclose(out.astype(int), ref.astype(int), atol=1)
    black = out[..., :3].max(axis=2) == 0
    if edge == "black":
        assert 0.1 < black.mean() < 0.5
        np.testing.assert_array_equal(black, ~has)
    else:
        assert not black.any()


@pytest.mark.parametrize("samples,extent", [(4, 1.0), (7, 0.5)])
def test_motion_blur_matches_the_reference(ctx, pattern, euler_pose, samples, extent):
    display = DisplaySpec(W, H, SOURCE_FOV, "left-to-right")
    eye = EyeBuffer(pattern(W, H), Pose(), SOURCE_FOV)
    start, end = euler_pose(3), euler_pose(5, 1)
    out = run_warp(ctx, eye, display, start, end, blur_samples=samples, blur_extent=extent)
    ref, _ = reference_rotation_warp(eye, display, start, end, blur_samples=samples, blur_extent=extent)
    sharp, _ = reference_rotation_warp(eye, display, start, end)
    assert np.abs(ref.astype(int) - sharp).mean() > 3  # the blur is visible at all
    np.testing.assert_allclose(out.astype(int), ref.astype(int), atol=1)


def test_motion_blur_without_motion_is_the_identity(ctx, pattern):
    img = pattern(W, H)
    out = run_warp(ctx, EyeBuffer(img, Pose(), SOURCE_FOV), DisplaySpec(W, H, SOURCE_FOV), Pose(), None, blur_samples=8)
    np.testing.assert_allclose(out.astype(int), img.astype(int), atol=1)


@pytest.mark.parametrize(
    "options,match",
    [({"interp": "cubic"}, "interp"), ({"edge": "wrap"}, "edge"), ({"blur_samples": 0}, "blur_samples"), ({"blur_extent": 2.0}, "blur_extent")],
)
def test_bad_options_are_named(ctx, options, match):
    with pytest.raises(WarpError, match=match):
        RotationWarp(ctx, **options)


# --- ground truth: the test scene -------------------------------------------------------------
# The scene is rendered at 1.5x the display's pixel density, as runtimes render eye buffers: at
# 1x, bilinear resampling of its sharp checker edges alone costs ~6.5/255 mean at 96x80 and
# ~2/255 at 384x320 (docs/warp.md). GW x GH is the display size of these tests.

GW, GH = 256, 208
DENSITY = 1.5


def _black(img: np.ndarray) -> np.ndarray:
    return img[..., :3].max(axis=2) == 0


def _source_size(src_fov: Fov, disp_fov: Fov) -> tuple[int, int]:
    sl, sr, su, sd = src_fov.tangents()
    dl, dr, du, dd = disp_fov.tangents()
    return round(GW * DENSITY * (sr - sl) / (dr - dl)), round(GH * DENSITY * (su - sd) / (du - dd))


@pytest.mark.parametrize("b", [(10, 0, 0), (-7, 6, 0), (5, -4, 8), (0.4, 0.3, 0)])
def test_pure_rotation_matches_the_scene_rendered_at_the_new_pose(ctx, euler_pose, b):
    fov = SOURCE_FOV
    a_pose, b_pose = euler_pose(20, 5), euler_pose(20 + b[0], 5 + b[1], b[2])
    src = render_scene(ctx, a_pose, fov, *_source_size(fov, fov))
    truth = render_scene(ctx, b_pose, fov, GW, GH).color
    display = DisplaySpec(GW, GH, fov)
    out = run_warp(ctx, src, display, b_pose, None)
    _, has = reference_rotation_warp(src, display, b_pose, None)  # geometry: which pixels have a source
    assert not _black(truth).any()  # the scene has no black pixels of its own
    if b[0] > 1:
        assert 0.02 < (~has).mean() < 0.6
    np.testing.assert_array_equal(_black(out), ~has)
    err = np.abs(out[..., :3].astype(float) - truth[..., :3])[has].mean()
    assert err < 2.0, f"mean abs error {err:.2f}/255 over pixels with a source"


# (interp, first-scanline yaw/pitch, last-scanline yaw/pitch, scanline offset that must be worse)
PER_SCANLINE = [
    ("slerp", (-4, 2), (5, -3), 2),  # 10 degrees in one frame (600 deg/s at 60 Hz): exact
    ("lerp", (-2, 1), (2.5, -1.5), 4),  # 5 degrees (300 deg/s at 60 Hz): lerp within 0.03 deg
    ("slerp", (-2, 1), (2.5, -1.5), 4),
]


@pytest.mark.parametrize("interp,a,b,offset", PER_SCANLINE)
@pytest.mark.parametrize("scan", SCAN_DIRECTIONS)
def test_each_scanline_matches_the_scene_at_its_own_pose(ctx, euler_pose, scan, interp, a, b, offset):
    """A fast yaw+pitch during the frame: every 16th scanline matches the scene rendered at the
    slerped pose of that scanline (overscan source, so no pixel lacks a source), and matches it
    better than the scene at the pose of a scanline a few lines earlier or later."""
    src_fov = Fov.from_degrees(-55, 55, 50, -50)
    disp_fov = Fov.from_degrees(-40, 40, 35, -35)
    start, end = euler_pose(*a), euler_pose(*b)
    src = render_scene(ctx, Pose(), src_fov, *_source_size(src_fov, disp_fov))
    display = DisplaySpec(GW, GH, disp_fov, scan)
    out = run_warp(ctx, src, display, start, end, interp=interp)
    n = scanline_count(GW, GH, scan)
    line = scanline_of(GW, GH, scan)
    assert not _black(out).any()

    def row_errors(shift: int, every: int) -> np.ndarray:
        errors = []
        for i in range(8, n - 8, every):
            truth = render_scene(ctx, slerp(start, end, (i + shift) / (n - 1)), disp_fov, GW, GH).color
            errors.append(np.abs(out[..., :3].astype(float) - truth[..., :3])[line == i].mean())
        return np.asarray(errors)

    own = row_errors(0, 4)  # one row has few pixels: average many rows for a stable figure
    assert own.mean() < 2.0, f"per-scanline mean abs errors /255: {np.round(own, 2)}"
    for shift in (-offset, offset):
        assert row_errors(shift, 16).mean() > own[::4].mean() + 0.5


def test_a_single_pose_warp_is_wrong_per_scanline_where_the_interpolated_one_is_right(ctx, euler_pose):
    """The per-scanline test above can fail: warping the whole frame to the first pose leaves
    the last scanline far from the scene at the last pose."""
    src_fov, disp_fov = Fov.from_degrees(-55, 55, 50, -50), Fov.from_degrees(-40, 40, 35, -35)
    src = render_scene(ctx, Pose(), src_fov, *_source_size(src_fov, disp_fov))
    start, end = euler_pose(-4, 2), euler_pose(5, -3)
    out = run_warp(ctx, src, DisplaySpec(GW, GH, disp_fov), start, None)
    truth = render_scene(ctx, end, disp_fov, GW, GH).color
    assert np.abs(out[-1, :, :3].astype(float) - truth[-1, :, :3]).mean() > 10.0


# --- slerp vs lerp ------------------------------------------------------------------------------

@pytest.mark.parametrize("t", [0.0, 1.0])
def test_both_interpolations_agree_at_the_first_and_last_scanline(euler_pose, t):
    src, a, b = euler_pose(3, 1), euler_pose(-10, 4, 2), euler_pose(12, -5)
    np.testing.assert_allclose(interpolated_matrix(src, a, b, t, "slerp"), interpolated_matrix(src, a, b, t, "lerp"), atol=1e-12)


def test_slerp_is_the_rotation_of_the_slerped_pose(euler_pose):
    src, a, b = euler_pose(3, 1), euler_pose(-10, 4, 2), euler_pose(12, -5)
    expected = src.rotation.as_matrix().T @ slerp(a, b, 0.3).rotation.as_matrix()
    np.testing.assert_allclose(interpolated_matrix(src, a, b, 0.3, "slerp"), expected, atol=1e-12)


def test_lerp_slerp_gap_grows_quadratically_with_head_speed():
    gaps = [interpolation_error_deg(s, 1 / 60) for s in (100, 200, 300)]
    assert 0 < gaps[0] < gaps[1] < gaps[2]
    np.testing.assert_allclose(gaps[1] / gaps[0], 4.0, rtol=0.05)
    assert gaps[2] < 0.05  # 300 deg/s over a 60 Hz frame: far below a DK2 pixel (~0.1 deg)


@pytest.mark.parametrize("scan", ["top-to-bottom", "right-to-left"])
def test_large_rotation_within_a_frame_stays_exact(ctx, pattern, euler_pose, scan):
    """70 degrees between the first and last scanline: the shader's series for sin and cos
    gets more terms and still matches the reference."""
    display = DisplaySpec(W, H, SOURCE_FOV, scan)
    eye = EyeBuffer(pattern(W, H), Pose(), SOURCE_FOV)
    start, end = euler_pose(-30), euler_pose(40, 10)
    out = run_warp(ctx, eye, display, start, end)
    ref, has = reference_rotation_warp(eye, display, start, end)
    assert 0.2 < has.mean() < 0.9
    np.testing.assert_allclose(out.astype(int), ref.astype(int), atol=1)


@pytest.mark.parametrize("angle", [0.02, 0.1, 0.5, 1.2, 3.14159])
def test_series_terms_are_enough_and_not_too_many(angle):
    """The shader's polynomials (evaluated here in float64 the same way) match sin and cos over
    the frame with the number of terms chosen for the angle, and one term fewer does not."""
    from warp.rotation import SLERP_TOLERANCE, slerp_coefficients, slerp_terms

    def worst(terms: int) -> float:
        sin_c, cos_c = slerp_coefficients(angle, terms)
        t = np.linspace(0.0, 1.0, 101)
        s = np.polynomial.polynomial.polyval(t * t, sin_c) * t
        c = np.polynomial.polynomial.polyval(t * t, cos_c) * t * t
        return float(max(np.abs(s - np.sin(t * angle)).max(), np.abs(c - (1.0 - np.cos(t * angle))).max()))

    n = slerp_terms(angle)
    assert worst(n) < SLERP_TOLERANCE
    assert n == 1 or worst(n - 1) > SLERP_TOLERANCE
