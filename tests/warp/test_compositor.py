"""Compositor: warp modes chosen by name (depth modes imported lazily), layers after the warp."""

import numpy as np
import pytest

from devices.pose import Pose
from warp.compositor import MODES, Compositor, warp_class
from warp.errors import WarpError
from warp.eye import DisplaySpec, EyeBuffer, Fov
from warp.gpu import EyeTextures
from warp.scene import render_scene

W, H = 96, 80
FOV = Fov.from_degrees(-45, 45, 40, -40)


class PatchLayer:
    """A head-locked stand-in layer: paints a fixed displayed rectangle white (within the
    scissor it is given) and records the poses it was drawn with."""

    def __init__(self, rect):
        self.rect, self.calls = rect, []

    def render(self, display, pose_start, pose_end, target, *, scissor=None):
        self.calls.append((pose_start, pose_end, scissor))
        x, y, w, h = self.rect
        if scissor is not None:  # intersect with the band
            sx, sy, sw, sh = scissor
            x0, y0, x1, y1 = max(x, sx), max(y, sy), min(x + w, sx + sw), min(y + h, sy + sh)
            if x1 <= x0 or y1 <= y0:
                return
            x, y, w, h = x0, y0, x1 - x0, y1 - y0
        target.clear((1.0, 1.0, 1.0, 1.0), scissor=(x, y, w, h))


@pytest.mark.parametrize("mode", sorted(MODES))
def test_every_mode_is_available_and_follows_the_interface(ctx, euler_pose, mode):
    cls = warp_class(mode)
    assert callable(getattr(cls, "render"))
    src = render_scene(ctx, euler_pose(0), FOV, W, H)
    display = DisplaySpec(W, H, FOV)
    comp = Compositor(ctx, display, mode=mode, edge="black")
    out = comp.composite(EyeTextures(ctx, src), euler_pose(0), None).read()
    # Identity pose: every mode must give the input back (filtering aside).
    assert np.abs(out[..., :3].astype(float) - src.color[..., :3]).mean() < 1.0
    comp.release()


def test_unknown_mode_is_named(ctx):
    with pytest.raises(WarpError, match="mode: must be one of rotation, forward-depth, reverse-depth"):
        Compositor(ctx, DisplaySpec(W, H, FOV), mode="magic")


@pytest.mark.parametrize(
    "mode,options,match",
    [("rotation", {"edge": "mirror"}, "edge"), ("forward-depth", {"interp": "lerp"}, "forward-depth options: .*interp"), ("rotation", {"cell_px": 4}, "rotation options: .*cell_px")],
)
def test_bad_warp_option_surfaces_as_warp_error(ctx, mode, options, match):
    with pytest.raises(WarpError, match=match):
        Compositor(ctx, DisplaySpec(W, H, FOV), mode=mode, **options)


def test_layers_are_drawn_after_the_warp_and_stay_head_locked(ctx, pattern, euler_pose):
    display = DisplaySpec(W, H, FOV)
    layer = PatchLayer((10, 5, 20, 12))
    comp = Compositor(ctx, display, layers=[layer])
    src = EyeTextures(ctx, EyeBuffer(pattern(W, H), Pose(), FOV))
    for yaw in (0, 8, -8):
        out = comp.composite(src, euler_pose(yaw), None).read()
        np.testing.assert_array_equal(out[5:17, 10:30, :3], 255)
        assert out[20:, 40:, :3].max() < 255  # the rest is the warped image
    assert len(layer.calls) == 3
    comp.release()
    src.release()


def test_layers_are_drawn_per_band_in_the_continuous_warp(ctx, pattern, euler_pose):
    display = DisplaySpec(W, H, FOV)
    layer = PatchLayer((0, 30, W, 20))
    comp = Compositor(ctx, display, layers=[layer])
    src = EyeTextures(ctx, EyeBuffer(pattern(W, H), Pose(), FOV))
    target, used = comp.composite_continuous(src, lambda b: (euler_pose(b.index), None), bands=4)
    out = target.read()
    assert [c[2] for c in layer.calls] == [u.band.rect for u in used]
    np.testing.assert_array_equal(out[30:50, :, :3], 255)
    comp.release()
    src.release()


def test_a_real_head_locked_quad_stays_fixed_while_the_world_is_warped(ctx, euler_pose):
    """The compositor with the layers module's HeadLockedQuad: the quad's pixels are the same
    for every display pose, the warped scene around it is not."""
    from warp.layers import HeadLockedQuad

    hud = np.zeros((8, 8, 4), np.uint8)
    hud[..., 1] = 255
    hud[..., 3] = 255
    quad = HeadLockedQuad(ctx, hud, center_m=(0.0, 0.0, -1.0), size_m=(0.4, 0.3))
    display = DisplaySpec(W, H, FOV)
    comp = Compositor(ctx, display, layers=[quad])
    src = EyeTextures(ctx, render_scene(ctx, Pose(), FOV, W, H))
    outs = [comp.composite(src, euler_pose(yaw, pitch), None).read() for yaw, pitch in ((0, 0), (6, -3), (-5, 4))]
    green = (outs[0][..., 1] == 255) & (outs[0][..., 0] == 0)
    assert 0.01 < green.mean() < 0.2  # the quad is there and covers part of the view
    for out in outs[1:]:
        np.testing.assert_array_equal(out[green], outs[0][green])
        assert np.abs(out[~green].astype(float) - outs[0][~green]).mean() > 5  # the world moved
    comp.release()
    quad.release()
    src.release()
