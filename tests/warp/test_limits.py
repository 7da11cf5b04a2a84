"""warp.limits and the compositor's use of them: the 40 ms warp limit, the fade to black, the
translation clamp."""

import numpy as np
import pytest

from devices.pose import Pose, angle_between_deg
from warp.compositor import Compositor
from warp.errors import WarpError
from warp.eye import DisplaySpec, EyeBuffer, Fov
from warp.gpu import EyeTextures
from warp.limits import DEFAULT_LIMITS, WarpLimits, fade_gain, limit_pose
from warp.reference import linear_to_srgb, srgb_to_linear

MS = 1_000_000
FOV = Fov.from_degrees(-45, 45, 40, -40)


def test_defaults_follow_the_article():
    assert DEFAULT_LIMITS.max_age_ns == 40 * MS


@pytest.mark.parametrize("age_ms,gain", [(0, 1.0), (40, 1.0), (45, 0.75), (50, 0.5), (60, 0.0), (500, 0.0)])
def test_fade_gain_is_linear_after_the_limit(age_ms, gain):
    assert fade_gain(age_ms * MS, WarpLimits(max_age_ns=40 * MS, fade_ns=20 * MS)) == pytest.approx(gain)


def test_zero_fade_time_cuts_to_black():
    limits = WarpLimits(fade_ns=0)
    assert fade_gain(40 * MS, limits) == 1.0 and fade_gain(40 * MS + 1, limits) == 0.0


@pytest.mark.parametrize("age_ms,expected_deg", [(20, 10.0), (40, 10.0), (80, 5.0), (200, 2.0)])
def test_pose_older_than_the_limit_is_warped_only_the_limits_worth(euler_pose, age_ms, expected_deg):
    render, display = euler_pose(0), euler_pose(10)
    got = limit_pose(render, display, age_ms * MS)
    assert angle_between_deg(render.orientation, got.orientation) == pytest.approx(expected_deg, abs=1e-6)


@pytest.mark.parametrize("moved,expected", [((0.03, 0.0, 0.0), 0.03), ((0.3, 0.4, 0.0), 0.1)])
def test_translation_clamp(euler_pose, moved, expected):
    render = euler_pose(0, position=(1.0, 1.6, 0.0))
    got = limit_pose(render, euler_pose(5, position=(1.0 + moved[0], 1.6 + moved[1], moved[2])), 0)
    d = np.asarray(got.position) - render.position
    assert np.linalg.norm(d) == pytest.approx(expected)
    np.testing.assert_allclose(d / np.linalg.norm(d), np.asarray(moved) / np.linalg.norm(moved))


@pytest.mark.parametrize("kw", [{"max_age_ns": 0}, {"fade_ns": -1}, {"max_translation_m": -0.1}])
def test_bad_limits_are_named(kw):
    with pytest.raises(WarpError, match=next(iter(kw))):
        WarpLimits(**kw)


def test_compositor_fades_per_scanline_in_linear_light(ctx):
    """First scanline 45 ms old (gain 0.75), last 55 ms (gain 0.25): rows fade in between."""
    h, w = 64, 8
    grey = np.full((h, w, 4), 200, np.uint8)
    grey[..., 3] = 255
    display = DisplaySpec(w, h, FOV, "top-to-bottom")
    comp = Compositor(ctx, display)
    src = EyeTextures(ctx, EyeBuffer(grey, Pose(), FOV))
    out = comp.composite(src, Pose(), Pose(), age_ns=45 * MS, age_end_ns=55 * MS).read()
    gains = np.linspace(0.75, 0.25, h)
    expected = np.round(linear_to_srgb(srgb_to_linear(200 / 255) * gains) * 255)
    np.testing.assert_allclose(out[:, :, 0].astype(float), np.repeat(expected[:, None], w, axis=1), atol=1)
    comp.release()
    src.release()


def test_compositor_is_black_when_the_pose_is_far_too_old(ctx, pattern, euler_pose):
    display = DisplaySpec(96, 80, FOV)
    comp = Compositor(ctx, display)
    src = EyeTextures(ctx, EyeBuffer(pattern(96, 80), Pose(), FOV))
    out = comp.composite(src, euler_pose(3), None, age_ns=61 * MS).read()
    assert out[..., :3].max() == 0
    fresh = comp.composite(src, euler_pose(3), None, age_ns=10 * MS).read()
    assert fresh[..., :3].max() > 200
    comp.release()
    src.release()


def test_compositor_warps_an_old_pose_only_as_far_as_the_limit(ctx, pattern, euler_pose):
    """80 ms old and 8 degrees away: the image is the fresh 4-degree warp (40 ms of the arc),
    dimmed by the fade (a long one here, so the gain is 1 - 40/1000 = 0.96)."""
    display = DisplaySpec(96, 80, FOV)
    limits = WarpLimits(fade_ns=1000 * MS)
    comp = Compositor(ctx, display, limits=limits)
    src = EyeTextures(ctx, EyeBuffer(pattern(96, 80), Pose(), FOV))
    old = comp.composite(src, euler_pose(8), None, age_ns=80 * MS).read().astype(float)
    half = comp.composite(src, euler_pose(4), None, age_ns=0).read().astype(float)
    expected = np.round(linear_to_srgb(srgb_to_linear(half[..., :3] / 255) * 0.96) * 255)
    np.testing.assert_allclose(old[..., :3], expected, atol=1)
    comp.release()
    src.release()
