"""Scene.render(window=...): a rectangle of the image rendered on its own equals those pixels
of the whole render (the closed loop renders its ground truth band by band)."""

import numpy as np
import pytest

from devices.pose import Pose
from warp.errors import WarpError
from warp.eye import Fov
from warp.scene import Scene

FOV = Fov.from_degrees(-50, 40, 35, -45)


@pytest.mark.parametrize("window", [(0, 0, 120, 10), (0, 37, 120, 23), (31, 0, 17, 90), (5, 80, 100, 10)])
def test_window_equals_the_pixels_of_the_whole_render(ctx, window) -> None:
    scene = Scene(ctx)
    pose = Pose((0.05, 0.2, 0.01, 0.978), (0.0, 0.0, 0.0))
    whole = scene.render(pose, FOV, 120, 90)
    x, y, w, h = window
    part = scene.render(pose, FOV, 120, 90, window=window)
    got, want = part.color[..., :3].astype(float), whole.color[y:y + h, x:x + w, :3].astype(float)
    assert got.shape == want.shape
    assert np.abs(got - want).mean() < 0.5 and np.abs(got - want).max() <= 8
    # negative control: the same rectangle one row off differs
    dy, dx = (1 if y + h < 90 else -1, 0) if h < 90 else (0, 1)
    off = whole.color[y + dy:y + h + dy, x + dx:x + w + dx, :3].astype(float)
    assert np.abs(got - off).mean() > 2 * np.abs(got - want).mean() + 0.5
    scene.release()


def test_window_outside_the_image_is_refused(ctx) -> None:
    scene = Scene(ctx)
    with pytest.raises(WarpError):
        scene.render(Pose(), FOV, 120, 90, window=(100, 0, 30, 10))
    scene.release()


def test_colour_only_render_has_the_same_colour_and_no_depth(ctx) -> None:
    scene = Scene(ctx)
    pose = Pose((0.0, 0.3, 0.0, 0.954), (0.0, 0.0, 0.0))
    full, colour = scene.render(pose, FOV, 64, 48), scene.render(pose, FOV, 64, 48, depth=False)
    assert colour.depth is None and full.depth is not None
    np.testing.assert_array_equal(colour.color, full.color)
    scene.release()


def test_windows_drawn_in_one_pass_equal_each_window_rendered_on_its_own(ctx) -> None:
    """Scene.render_windows (the closed loop's truth: every band at its own pose, one read-back)
    equals Scene.render(window=...) per window; negative control: the poses swapped differ."""
    scene = Scene(ctx)
    a, b = Pose((0.05, 0.2, 0.01, 0.978), (0.0, 0.0, 0.0)), Pose((0.0, -0.1, 0.0, 0.995), (0.03, 0.0, 0.0))
    views = [(a, (0, 3, 120, 4)), (b, (0, 40, 120, 2)), (a, (31, 0, 17, 90)), (b, (5, 80, 100, 10))]
    got = scene.render_windows(FOV, 120, 90, views)
    swapped = scene.render_windows(FOV, 120, 90, [(b if p is a else a, w) for p, w in views])
    for (pose, window), part, wrong in zip(views, got, swapped):
        want = scene.render(pose, FOV, 120, 90, window=window, depth=False).color.astype(float)
        assert part.shape == want.shape
        err = np.abs(part.astype(float) - want)
        assert err.mean() < 0.5 and err.max() <= 8, window
        assert np.abs(wrong.astype(float) - want).mean() > 2 * err.mean() + 0.5, window
    with pytest.raises(WarpError):
        scene.render_windows(FOV, 120, 90, [(a, (100, 0, 30, 10))])
    scene.release()


@pytest.mark.parametrize("samples", [0, 4])
def test_render_texture_holds_the_colour_render_gives(ctx, samples) -> None:
    """Scene.render_texture leaves on the GPU (GL rows, bottom first) the colour render() reads back."""
    scene = Scene(ctx, samples=samples)
    pose = Pose((0.0, 0.3, 0.0, 0.954), (0.0, 0.0, 0.0))
    tex = scene.render_texture(pose, FOV, 64, 48)
    got = np.frombuffer(tex.color.read(), dtype=np.uint8).reshape(48, 64, 4)[::-1]
    np.testing.assert_array_equal(got, scene.render(pose, FOV, 64, 48, depth=False).color)
    assert tex.depth is None and tex.size == (64, 48) and tex.pose == pose
    tex.release()
    scene.release()


def test_the_shader_resolve_matches_the_drivers_resolve(ctx) -> None:
    """The multisample resolve is a shader pass (cheaper on llvmpipe): it equals glBlitFramebuffer's
    resolve of the same samples to within one level; negative control: one sample alone does not."""
    from warp.gpu import DisplayTarget
    scene = Scene(ctx, samples=4)
    if scene.samples < 2:
        pytest.fail("the GL context offers no multisampling")
    pose = Pose((0.05, 0.2, 0.01, 0.978), (0.0, 0.0, 0.0))
    mine = scene.render(pose, FOV, 120, 90, depth=False).color.astype(int)
    msaa = scene._targets_for(120, 90)[0]
    ref = DisplayTarget(ctx, 120, 90)
    ctx.copy_framebuffer(ref.fbo, msaa)
    driver = ref.read().astype(int)
    assert np.abs(mine - driver).max() <= 1
    single = Scene(ctx, samples=0)
    one = single.render(pose, FOV, 120, 90, depth=False).color.astype(int)
    assert np.abs(one - driver).max() > 8
    for x in (ref, single, scene):
        x.release()
