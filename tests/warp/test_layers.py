"""Layers after the warp: a head-locked quad covers the same pixels whatever the warp does; the
near-field layer is warped rotation-only with a clamped angle; blending is in linear light."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from devices.pose import Pose
from warp.compositor import Compositor
from warp.errors import WarpError
from warp.eye import DisplaySpec, EyeBuffer, Fov
from warp.gpu import DisplayTarget, EyeTextures
from warp.layers import HeadLockedQuad, NearFieldLayer, clamp_rotation, premultiply
from warp.rotation import RotationWarp
from warp.scene import render_scene

W, H = 96, 80
FOV = Fov.from_degrees(-45, 45, 40, -40)
DISPLAY = DisplaySpec(W, H, FOV)
RED, BLUE = (255, 0, 0, 255), (0, 0, 255, 255)


def pose(yaw=0.0, pitch=0.0, position=(0.0, 0.0, 0.0)) -> Pose:
    return Pose(tuple(Rotation.from_euler("YX", [yaw, pitch], degrees=True).as_quat()), position)


def two_tone(h=8, w=8) -> np.ndarray:
    """Top half red, bottom half blue: pins the quad's row order."""
    img = np.empty((h, w, 4), np.uint8)
    img[: h // 2] = RED
    img[h // 2 :] = BLUE
    return img


def quad_pixels(center, size):
    """Rows and columns (row 0 top) of the pixels whose centres the quad covers, from the
    tangent-space rectangle it spans (the quad faces the eye)."""
    tl, tr, tu, td = FOV.tangents()
    z = -center[2]
    x0, x1 = (center[0] - size[0] / 2) / z, (center[0] + size[0] / 2) / z
    y0, y1 = (center[1] - size[1] / 2) / z, (center[1] + size[1] / 2) / z
    cols = np.nonzero((x0 < tl + (np.arange(W) + 0.5) / W * (tr - tl)) & (tl + (np.arange(W) + 0.5) / W * (tr - tl) < x1))[0]
    rows = np.nonzero((y0 < tu - (np.arange(H) + 0.5) / H * (tu - td)) & (tu - (np.arange(H) + 0.5) / H * (tu - td) < y1))[0]
    return rows, cols


@pytest.mark.parametrize("mode", ["rotation", "forward-depth", "reverse-depth"])
def test_head_locked_quad_stays_on_the_same_pixels(ctx, mode):
    center, size = (0.1, 0.05, -1.0), (0.4, 0.2)
    quad = HeadLockedQuad(ctx, two_tone(), center_m=center, size_m=size)
    comp = Compositor(ctx, DISPLAY, mode=mode, layers=[quad])
    tex = EyeTextures(ctx, render_scene(ctx, Pose(), FOV, W, H))
    rows, cols = quad_pixels(center, size)
    assert len(rows) > 6 and len(cols) > 15
    inner = np.zeros((H, W), bool)
    inner[rows[1:-1, None], cols[None, 1:-1]] = True
    outside = np.ones((H, W), bool)
    outside[rows[0] - 1 : rows[-1] + 2, cols[0] - 1 : cols[-1] + 2] = False
    images = []
    try:
        for display_pose, end in [(pose(), None), (pose(8, -4), pose(12, -2)), (pose(-5, 3, (0.08, 0.02, 0.0)), None)]:
            images.append(comp.composite(tex, display_pose, end).read())
    finally:
        for obj in (comp, quad, tex):
            obj.release()
    mid = (rows[0] + rows[-1]) / 2
    for img in images:
        top = inner & (np.arange(H)[:, None] < mid - 1)
        bottom = inner & (np.arange(H)[:, None] > mid + 1)
        assert (img[top] == RED).all() and (img[bottom] == BLUE).all()
        np.testing.assert_array_equal(img[inner], images[0][inner])
    # ...while the scene around it did move.
    assert np.abs(images[1][outside].astype(int) - images[0][outside]).mean() > 10


@pytest.mark.parametrize("eye_x", [-0.032, 0.032], ids=["left-eye", "right-eye"])
def test_quad_placed_for_each_eye_has_disparity(ctx, eye_x):
    center, size = (0.0, 0.0, -0.8), (0.3, 0.2)
    quad = HeadLockedQuad(ctx, two_tone(), center_m=center, size_m=size, eye_offset_m=(eye_x, 0.0, 0.0))
    try:
        out = _target_with(ctx, quad, pose())
    finally:
        quad.release()
    rows, cols = quad_pixels((center[0] - eye_x, center[1], center[2]), size)
    covered = ~(out[..., :3] == 0).all(axis=-1)
    expected = np.zeros((H, W), bool)
    expected[rows[:, None], cols[None, :]] = True
    np.testing.assert_array_equal(covered, expected)
    # The left eye sees the quad right of centre, the right eye left of it: the pair converges at 0.8 m.
    assert (cols.mean() - (W - 1) / 2) * eye_x < 0


def _target_with(ctx, layer, display_pose, end=None, clear=(0.0, 0.0, 0.0, 1.0), scissor=None):
    target = DisplayTarget(ctx, W, H)
    try:
        target.clear(clear)
        layer.render(DISPLAY, display_pose, end, target, scissor=scissor)
        return target.read()
    finally:
        target.release()


def test_blending_is_in_linear_light(ctx):
    img = np.full((4, 4, 4), 255, np.uint8)
    img[..., 3] = 128  # half-covered white
    quad = HeadLockedQuad(ctx, img, center_m=(0.0, 0.0, -1.0), size_m=(1.0, 1.0))
    try:
        out = _target_with(ctx, quad, pose())
    finally:
        quad.release()
    # Linear 128/255 over black, encoded sRGB: 188 (an sRGB-space blend would give 128).
    np.testing.assert_allclose(out[H // 2, W // 2, :3].astype(int), 188, atol=1)


def test_quad_opacity_and_premultiply():
    img = np.zeros((1, 2, 4), np.uint8)
    img[0, 0] = (200, 100, 50, 255)
    img[0, 1] = (200, 100, 50, 0)
    out = premultiply(img)
    np.testing.assert_array_equal(out[0, 0], img[0, 0])
    np.testing.assert_array_equal(out[0, 1], (0, 0, 0, 0))


def run_rotation(ctx, eye, start, end=None):
    tex = EyeTextures(ctx, eye)
    target = DisplayTarget(ctx, W, H)
    warp = RotationWarp(ctx)
    try:
        target.clear()
        warp.render(tex, DISPLAY, start, end, target)
        return target.read()
    finally:
        for obj in (warp, target, tex):
            obj.release()


@pytest.mark.parametrize(
    "max_angle, start, end, same_as",
    [
        (180.0, pose(7, -3), None, (pose(7, -3), None)),           # unclamped: a rotation warp of the layer
        (4.0, pose(10), None, (pose(4), None)),                    # clamped to 4 degrees of the 10
        (5.0, pose(2), pose(10), (pose(2), pose(5))),              # per scanline, each end clamped
        (0.0, pose(10, 5, (0.1, 0.0, 0.0)), None, (pose(), None)),  # fully head-locked; position ignored
    ],
    ids=["free", "clamped", "per-scanline", "locked"],
)
def test_near_field_layer_uses_a_clamped_rotation_warp(ctx, max_angle, start, end, same_as):
    eye = render_scene(ctx, Pose(), FOV, W, H)  # fully opaque: compares with the plain warp
    layer = NearFieldLayer(ctx, eye, max_angle_deg=max_angle)
    try:
        out = _target_with(ctx, layer, start, end)
    finally:
        layer.release()
    expected = run_rotation(ctx, eye, *same_as)
    diff = np.abs(out.astype(int) - expected.astype(int))
    # Same maths, separately compiled shaders: allow a rare 2/255 rounding difference.
    assert diff.max() <= 2 and (diff > 1).mean() < 1e-3


def test_near_field_layer_is_transparent_where_it_has_nothing(ctx):
    eye = render_scene(ctx, Pose(), FOV, W, H)
    color = eye.color.copy()
    color[..., 3] = np.where(eye.depth < 1.5, 255, 0)  # only the near cube: a held object
    layer = NearFieldLayer(ctx, EyeBuffer(color, eye.pose, eye.fov), max_angle_deg=3.0)
    try:
        out = _target_with(ctx, layer, pose(20), clear=(0.0, 1.0, 0.0, 1.0))
    finally:
        layer.release()
    green = (out == (0, 255, 0, 255)).all(axis=-1)
    assert 0.8 < green.mean() < 0.99  # the background shows through everywhere but the cube
    assert (np.abs(out[~green][:, :3].astype(int) - (0, 255, 0)).sum(axis=-1) > 100).mean() > 0.8


def test_layers_respect_the_scissor(ctx):
    quad = HeadLockedQuad(ctx, two_tone(), center_m=(0.0, 0.0, -0.5), size_m=(2.0, 2.0))
    try:
        out = _target_with(ctx, quad, pose(), scissor=(0, 0, W, 20))
    finally:
        quad.release()
    assert (out[:20] == RED).all()
    assert (out[20:] == (0, 0, 0, 255)).all()


def test_clamp_rotation_keeps_the_axis():
    r = Rotation.from_rotvec(np.radians(30) * np.array([0.0, 0.6, 0.8]))
    c = clamp_rotation(r, 10.0)
    np.testing.assert_allclose(c.as_rotvec(), np.radians(10) * np.array([0.0, 0.6, 0.8]), atol=1e-12)
    np.testing.assert_allclose(clamp_rotation(r, 45.0).as_rotvec(), r.as_rotvec())


@pytest.mark.parametrize(
    "make, where",
    [
        (lambda ctx: HeadLockedQuad(ctx, two_tone(), size_m=(0.0, 1.0)), "size_m"),
        (lambda ctx: HeadLockedQuad(ctx, two_tone(), opacity=1.5), "opacity"),
        (lambda ctx: HeadLockedQuad(ctx, two_tone(), eye_offset_m=(0.0, 0.0)), "eye_offset_m"),
        (lambda ctx: HeadLockedQuad(ctx, np.zeros((4, 4, 3), np.uint8)), "layer"),
        (lambda ctx: NearFieldLayer(ctx, EyeBuffer(two_tone(), Pose(), FOV), max_angle_deg=-1.0), "max_angle_deg"),
    ],
    ids=["size", "opacity", "eye-offset", "rgb-only", "angle"],
)
def test_bad_layer_options(ctx, make, where):
    with pytest.raises(WarpError) as err:
        make(ctx)
    assert err.value.line().startswith(f"{where}:")
