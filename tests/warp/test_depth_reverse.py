"""ReverseDepthWarp's own claims: disocclusions fill from the background where the forward grid
stretches the foreground across silhouettes, and the bounded search converges with its steps.
(The contract both depth warps share is in test_depth_forward.py.)"""

import numpy as np
import pytest

from devices.pose import Pose
from warp.depth_forward import ForwardDepthWarp
from warp.depth_reverse import ReverseDepthWarp
from warp.eye import DisplaySpec, EyeBuffer, Fov
from warp.gpu import DisplayTarget, EyeTextures
from warp.scene import render_scene

W, H = 128, 96
FOV = Fov.from_degrees(-45, 45, 40, -40)
DISPLAY = DisplaySpec(W, H, FOV)
NEAR_OBJECT_M = 1.5  # only the near cube is nearer than this from the origin (its faces: 1.05..1.35 m)


def run(ctx, warp, eye: EyeBuffer, display_pose: Pose) -> np.ndarray:
    tex = EyeTextures(ctx, eye)
    target = DisplayTarget(ctx, W, H)
    try:
        target.clear()
        warp.render(tex, DISPLAY, display_pose, None, target)
        return target.read()
    finally:
        target.release()
        tex.release()
        warp.release()


def disoccluded(source: EyeBuffer, truth: EyeBuffer, axis: int) -> np.ndarray:
    """Display pixels whose surface (from the ground-truth depth) the near cube hid in the
    source, shrunk by one pixel along the motion ``axis`` (0 rows, 1 columns) so that the
    sub-pixel placement of the silhouette itself does not count."""
    tl, tr, tu, td = FOV.tangents()
    tx, ty = np.meshgrid(tl + (np.arange(W) + 0.5) / W * (tr - tl), tu - (np.arange(H) + 0.5) / H * (tu - td))
    d = truth.depth
    world = np.stack([tx * d, ty * d, -d], axis=-1) @ truth.pose.rotation.as_matrix().T + truth.pose.position
    local = (world - source.pose.position) @ source.pose.rotation.as_matrix()  # source pose: rotation only here
    sx, sy, depth = local[..., 0] / -local[..., 2], local[..., 1] / -local[..., 2], -local[..., 2]
    col = np.clip(((sx - tl) / (tr - tl) * W).astype(int), 0, W - 1)
    row = np.clip(((tu - sy) / (tu - td) * H).astype(int), 0, H - 1)
    hidden_by = source.depth[row, col]
    hole = (hidden_by < 0.9 * depth) & (hidden_by < NEAR_OBJECT_M)
    p = np.pad(hole, 1)
    if axis == 1:
        return hole & p[1:-1, :-2] & p[1:-1, 2:]
    return hole & p[:-2, 1:-1] & p[2:, 1:-1]


def foreground_label(eye: EyeBuffer) -> EyeBuffer:
    """The same eye buffer with its colour replaced by a label: near cube red, all else blue."""
    label = np.zeros_like(eye.color)
    near = eye.depth < NEAR_OBJECT_M
    label[..., 3] = 255
    label[near, 0] = 255
    label[~near, 2] = 255
    return EyeBuffer(label, eye.pose, eye.fov, eye.depth)


@pytest.mark.parametrize("position, axis", [((0.15, 0.0, 0.0), 1), ((-0.15, 0.0, 0.0), 1), ((0.0, -0.1, 0.0), 0)], ids=["right", "left", "down"])
def test_disocclusions_fill_from_background_not_foreground(ctx, position, axis):
    source = render_scene(ctx, Pose(), FOV, W, H)
    moved = Pose(position=position)
    hole = disoccluded(source, render_scene(ctx, moved, FOV, W, H), axis)
    assert hole.sum() >= 30
    label = foreground_label(source)
    # Linear foreground share of each hole pixel (the target is sRGB: 0.35 encoded ~ 10% linear).
    fg_forward = run(ctx, ForwardDepthWarp(ctx), label, moved)[..., 0][hole] > 0.35 * 255
    fg_reverse = run(ctx, ReverseDepthWarp(ctx), label, moved)[..., 0][hole] > 0.35 * 255
    assert fg_forward.mean() > 0.4  # the grid's triangles stretch the cube across the hole
    assert fg_reverse.mean() <= 0.02  # the search fills it from the background


def test_search_converges(ctx):
    """The default search (1 px steps along the epipolar segment, at most 32, 6 bisections)
    is as good as a far finer one, and no worse than a 2-step one."""
    source = render_scene(ctx, Pose(), FOV, W, H)
    moved = Pose(position=(0.1, 0.02, 0.0))
    truth = render_scene(ctx, moved, FOV, W, H).color

    def error(**options) -> float:
        out = run(ctx, ReverseDepthWarp(ctx, **options), source, moved)
        return float(np.abs(out[..., :3].astype(float) - truth[..., :3]).mean())

    coarse, default, fine = error(steps=2), error(), error(steps=256, step_px=0.25, refine=10)
    assert default <= coarse
    assert abs(fine - default) < 0.25
