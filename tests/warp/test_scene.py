"""The test scene is ground truth: deterministic, depth exact against a numpy ray cast, row 0 top."""

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from devices.pose import Pose
from warp.errors import WarpError
from warp.eye import Fov
from warp.scene import OBJECTS, ROOM, Scene, render_scene

W, H = 96, 80
FOV = Fov.from_degrees(-45, 45, 40, -40)


def _pose(yaw_deg=0.0, pitch_deg=0.0, roll_deg=0.0, position=(0.0, 0.0, 0.0)) -> Pose:
    """World from eye: yaw about +Y (positive turns left), then pitch about +X (positive looks up)."""
    q = Rotation.from_euler("YXZ", [yaw_deg, pitch_deg, roll_deg], degrees=True).as_quat()
    return Pose(tuple(q), position)


def raycast_depth(pose: Pose, fov: Fov, width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
    """Independent reference: depth along -Z at each pixel centre by slab-intersecting the boxes,
    and which box each pixel sees (0 the room, i the i-th object)."""
    tl, tr, tu, td = fov.tangents()
    tx = tl + (np.arange(width) + 0.5) / width * (tr - tl)
    ty = tu - (np.arange(height) + 0.5) / height * (tu - td)  # row 0 = top
    gx, gy = np.meshgrid(tx, ty)
    d_eye = np.stack([gx, gy, -np.ones_like(gx)], axis=-1)  # eye z = -1: ray parameter t is depth
    d = d_eye @ pose.rotation.as_matrix().T
    o = np.asarray(pose.position)
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / d

    def slabs(box):
        t0 = (box.lo - o) * inv
        t1 = (box.hi - o) * inv
        return np.minimum(t0, t1).max(axis=-1), np.maximum(t0, t1).min(axis=-1)

    _, depth = slabs(ROOM)  # inside the room: where the ray leaves it
    which = np.zeros(depth.shape, dtype=int)
    for i, box in enumerate(OBJECTS, start=1):
        t_in, t_out = slabs(box)
        nearer = (t_in <= t_out) & (t_in > 0) & (t_in < depth)
        depth = np.where(nearer, t_in, depth)
        which = np.where(nearer, i, which)
    return depth, which


def _interior(which: np.ndarray) -> np.ndarray:
    """Pixels whose 3x3 neighbourhood sees one box only (silhouettes excluded)."""
    p = np.pad(which, 1, mode="edge")
    h, w = which.shape
    return np.all([p[i : i + h, j : j + w] == which for i in range(3) for j in range(3)], axis=0)


def test_deterministic_across_calls_and_instances(ctx):
    a = render_scene(ctx, _pose(10, 5), FOV, W, H)
    b = render_scene(ctx, _pose(10, 5), FOV, W, H)
    scene = Scene(ctx)
    try:
        c = scene.render(_pose(10, 5), FOV, W, H)
    finally:
        scene.release()
    for other in (b, c):
        np.testing.assert_array_equal(a.color, other.color)
        np.testing.assert_array_equal(a.depth, other.depth)
    assert a.color.shape == (H, W, 4) and a.color.dtype == np.uint8
    assert a.depth.shape == (H, W) and a.depth.dtype == np.float32


@pytest.mark.parametrize(
    "pose",
    [_pose(), _pose(25, -10, 5, (0.2, 0.1, -0.5)), _pose(-70, 20, 0, (-0.5, -0.3, 0.5)), _pose(180, 0)],
    ids=["identity", "turned-and-moved", "left-up", "backwards"],
)
def test_depth_matches_ray_cast(ctx, pose):
    eye = render_scene(ctx, pose, FOV, W, H)
    ref, which = raycast_depth(pose, FOV, W, H)
    keep = _interior(which)
    assert keep.mean() > 0.8
    np.testing.assert_allclose(eye.depth[keep], ref[keep], rtol=1e-3, atol=1e-3)


@pytest.mark.parametrize(
    "pose, expected_m",
    [
        (_pose(), 8.0),                                  # the far end wall at z = -8
        (_pose(position=(0.0, 0.0, -3.0)), 5.0),         # walked 3 m towards it
        (_pose(90), 2.5),                                # turned left: the left wall at x = -2.5
        (_pose(0, 90), 1.4),                             # looking straight up: the ceiling
        (_pose(0, -90, 0, (0.0, 0.2, 0.0)), 1.8),        # straight down from 0.2 m higher: the floor
    ],
    ids=["far-wall", "closer", "left-wall", "ceiling", "floor"],
)
def test_depth_of_known_wall(ctx, pose, expected_m):
    # An even-sized image has no pixel on the optical axis: average the central 2x2.
    eye = render_scene(ctx, pose, Fov.from_degrees(-10, 10, 10, -10), 16, 16)
    np.testing.assert_allclose(eye.depth[7:9, 7:9], expected_m, rtol=2e-3)


def _yellow(color: np.ndarray) -> np.ndarray:
    r, g, b = (color[..., i].astype(int) for i in range(3))
    return (r > 150) & (g > 120) & (b < 80) & (abs(r - g) < 60)


def _orange(color: np.ndarray) -> np.ndarray:
    r, g, b = (color[..., i].astype(int) for i in range(3))
    return (r > 150) & (g > 60) & (g < 160) & (b < 60)


def test_row_zero_is_top_and_column_zero_is_left(ctx):
    eye = render_scene(ctx, _pose(), FOV, W, H)
    rows, cols = np.nonzero(_yellow(eye.color))  # the lamp hangs 0.8 m above eye height
    assert rows.size > 10 and rows.max() < H // 2
    rows, cols = np.nonzero(_orange(eye.color))  # the near cube stands left of the eye, below it
    assert cols.size > 10 and cols.mean() < W / 2 and rows.mean() > H / 2
    # Top row sees the ceiling (1.4 m up), bottom row the floor (1.6 m down): the floor is farther.
    tan_top = math.tan(math.radians(40)) * (1 - 1 / H)
    np.testing.assert_allclose(eye.depth[0, W // 2 - 1 : W // 2 + 1], 1.4 / tan_top, rtol=2e-3)
    np.testing.assert_allclose(eye.depth[-1, W // 2 - 1 : W // 2 + 1], 1.6 / tan_top, rtol=2e-3)


def test_looking_up_moves_content_down(ctx):
    level = render_scene(ctx, _pose(), FOV, W, H)
    up = render_scene(ctx, _pose(0, 15), FOV, W, H)
    assert np.nonzero(_yellow(up.color))[0].mean() > np.nonzero(_yellow(level.color))[0].mean() + 5


def test_colour_varies_enough_to_check_warps(ctx):
    eye = render_scene(ctx, _pose(), FOV, W, H)
    rgb = eye.color[..., :3].astype(float)
    assert rgb.std() > 40  # light and dark checker cells
    assert len(np.unique(eye.color[..., :3].reshape(-1, 3) // 32, axis=0)) > 12  # many distinct hues
    assert (eye.color[..., 3] == 255).all()


@pytest.mark.parametrize("size", [(0, 10), (10, -1)])
def test_bad_size_is_a_warp_error(ctx, size):
    with pytest.raises(WarpError, match="size"):
        render_scene(ctx, _pose(), FOV, *size)
