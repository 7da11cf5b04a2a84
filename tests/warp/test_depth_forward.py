"""The contract both depth-aware warps share, checked against the test scene as ground truth
(identity, pure rotation = the rotation warp, translation beats rotation-only, per-scanline
poses, edges, translation clamp, scissor, bad options), plus the forward grid's own options."""

from functools import partial

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from devices.pose import Pose, slerp
from warp.depth_forward import ForwardDepthWarp, positional_params
from warp.depth_reverse import ReverseDepthWarp
from warp.errors import WarpError
from warp.eye import SCAN_DIRECTIONS, DisplaySpec, EyeBuffer, Fov
from warp.gpu import DisplayTarget, EyeTextures
from warp.rotation import RotationWarp
from warp.scan import scanline_count, scanline_of
from warp.scene import render_scene

W, H = 96, 80
FOV = Fov.from_degrees(-45, 45, 40, -40)
DISPLAY = DisplaySpec(W, H, FOV)
# 4 px cells on these small images (the default 8 px is sized for full-resolution eye buffers).
DEPTH_WARPS = [partial(ForwardDepthWarp, cell_px=4), ReverseDepthWarp]
IDS = ["forward", "reverse"]


def pose(yaw=0.0, pitch=0.0, roll=0.0, position=(0.0, 0.0, 0.0)) -> Pose:
    return Pose(tuple(Rotation.from_euler("YXZ", [yaw, pitch, roll], degrees=True).as_quat()), position)


def run(ctx, warp, eye: EyeBuffer, start: Pose, end: Pose | None = None, display: DisplaySpec = DISPLAY, scissor=None, clear=(0.0, 0.0, 0.0, 1.0)) -> np.ndarray:
    tex = EyeTextures(ctx, eye)
    target = DisplayTarget(ctx, display.width_px, display.height_px)
    try:
        target.clear(clear)
        warp.render(tex, display, start, end, target, scissor=scissor)
        return target.read()
    finally:
        target.release()
        tex.release()
        warp.release()


def mae(a: np.ndarray, b: np.ndarray, mask: np.ndarray | None = None) -> float:
    """Mean absolute RGB error, in 1/255 units."""
    e = np.abs(a[..., :3].astype(float) - b[..., :3].astype(float)).mean(axis=-1)
    return float(e.mean() if mask is None else e[mask].mean())


def black(img: np.ndarray) -> np.ndarray:
    return (img[..., :3] == 0).all(axis=-1)


@pytest.mark.parametrize("cls", DEPTH_WARPS, ids=IDS)
@pytest.mark.parametrize("at", [pose(), pose(30, -10, 5, (0.3, 0.1, -1.0))], ids=["origin", "elsewhere"])
def test_identity_reproduces_the_input(ctx, cls, at):
    eye = render_scene(ctx, at, FOV, W, H)
    out = run(ctx, cls(ctx), eye, at)
    np.testing.assert_allclose(out.astype(int), eye.color.astype(int), atol=1)


@pytest.mark.parametrize("cls", DEPTH_WARPS, ids=IDS)
def test_pure_rotation_matches_the_rotation_warp(ctx, cls):
    eye = render_scene(ctx, pose(), FOV, W, H)
    start, end = pose(4, -2, 1), pose(-3, 2, 0)
    rot = run(ctx, RotationWarp(ctx), eye, start, end)
    out = run(ctx, cls(ctx), eye, start, end)
    both = ~black(rot) & ~black(out)
    assert (black(rot) != black(out)).mean() < 0.01  # the same pixels lack a source
    assert mae(out, rot, both) < 1.0


TRANSLATIONS = [
    (pose(0, 0, 0, (0.1, 0.0, 0.0)), 0.35),         # 10 cm sideways
    (pose(3, 1, 0, (-0.06, 0.04, 0.05)), 0.45),     # a small turn while moving
    (pose(0, 0, 0, (0.0, 0.0, -0.15)), 0.45),       # 15 cm forward
]


@pytest.mark.parametrize("cls", DEPTH_WARPS, ids=IDS)
@pytest.mark.parametrize("display_pose, ratio", TRANSLATIONS, ids=["sideways", "turn-and-move", "forward"])
def test_translation_beats_rotation_only_against_ground_truth(ctx, cls, display_pose, ratio):
    eye = render_scene(ctx, pose(), FOV, W, H)
    truth = render_scene(ctx, display_pose, FOV, W, H).color
    rot = run(ctx, RotationWarp(ctx), eye, display_pose)
    out = run(ctx, cls(ctx), eye, display_pose)
    has = ~black(rot) & ~black(out)
    assert mae(out, truth, has) < ratio * mae(rot, truth, has)


@pytest.mark.parametrize("cls", DEPTH_WARPS, ids=IDS)
def test_overscan_source_to_a_smaller_narrower_display(ctx, cls):
    source_fov, display = Fov.from_degrees(-55, 55, 50, -50), DisplaySpec(80, 64, Fov.from_degrees(-40, 40, 35, -35))
    eye = render_scene(ctx, pose(), source_fov, 120, 100)
    moved = pose(4, -2, 0, (0.08, -0.03, 0.02))
    truth = render_scene(ctx, moved, display.fov, 80, 64).color
    rot = run(ctx, RotationWarp(ctx), eye, moved, display=display)
    out = run(ctx, cls(ctx), eye, moved, display=display)
    assert not black(out).any()  # the wider source covers the whole display
    assert mae(out, truth) < 0.45 * mae(rot, truth)


@pytest.mark.parametrize("cls", DEPTH_WARPS, ids=IDS)
@pytest.mark.parametrize("scan", SCAN_DIRECTIONS)
def test_each_scanline_uses_its_own_pose(ctx, cls, scan):
    """A turn while moving during the frame: every scanline is compared with the scene rendered
    at its own pose (overscan source, so no pixel lacks a source)."""
    start, end = pose(-2, 0, 0), pose(4, 2, 0, (0.08, 0.02, 0.0))
    display = DisplaySpec(W, H, FOV, scan)
    line = scanline_of(W, H, scan)
    n = scanline_count(W, H, scan)
    truth = np.empty((H, W, 4), np.uint8)
    for i in range(n):
        on_line = line == i
        truth[on_line] = render_scene(ctx, slerp(start, end, i / (n - 1)), FOV, W, H).color[on_line]
    eye = render_scene(ctx, pose(), Fov.from_degrees(-55, 55, 50, -50), 128, 112)
    per_line = run(ctx, cls(ctx), eye, start, end, display)
    assert not black(per_line).any()
    one_pose = run(ctx, cls(ctx), eye, start, None, display)
    rotation = run(ctx, RotationWarp(ctx), eye, start, end, display)  # per scanline, no translation
    assert mae(per_line, truth) < 0.3 * mae(one_pose, truth)
    assert mae(per_line, truth) < 0.7 * mae(rotation, truth)


@pytest.mark.parametrize("cls", DEPTH_WARPS, ids=IDS)
def test_edges_black_by_default_or_clamped(ctx, cls):
    eye = render_scene(ctx, pose(), FOV, W, H)
    turned = pose(12, 0, 0, (0.05, 0.0, 0.0))  # looking left of what was rendered
    dark = run(ctx, cls(ctx), eye, turned)
    clamped = run(ctx, cls(ctx, edge="clamp"), eye, turned)
    assert black(dark)[:, :5].all()  # the left columns have no source
    assert not black(dark)[10:-10, W // 2 :].any()
    assert not black(clamped).any()  # the scene has no black: clamping fills everything
    inner = ~black(dark)
    inner[:, :12] = False  # clamp may differ next to the filled region
    assert mae(clamped, dark, inner) < 1.0


@pytest.mark.parametrize("cls", DEPTH_WARPS, ids=IDS)
def test_translation_clamp(ctx, cls):
    eye = render_scene(ctx, pose(), FOV, W, H)
    moved = pose(2, 0, 0, (0.3, 0.0, 0.0))
    rot = run(ctx, RotationWarp(ctx), eye, moved)
    none = run(ctx, cls(ctx, max_translation_m=0.0), eye, moved)
    assert mae(none, rot) < 1.0  # no positional correction left: the rotation-only warp
    loose = run(ctx, cls(ctx, max_translation_m=1.0), eye, moved)
    free = run(ctx, cls(ctx), eye, moved)
    np.testing.assert_array_equal(loose, free)
    m0, _, c0, c1 = positional_params(pose(), moved, None, 0.1)
    np.testing.assert_allclose(np.linalg.norm(c0), 0.1)
    np.testing.assert_allclose(c0, c1)


@pytest.mark.parametrize("cls", DEPTH_WARPS, ids=IDS)
def test_scissor_limits_the_pixels_touched(ctx, cls):
    eye = render_scene(ctx, pose(), FOV, W, H)
    moved = pose(3, 0, 0, (0.05, 0.0, 0.0))
    full = run(ctx, cls(ctx), eye, moved)
    rect = (10, 20, 40, 30)  # x, y from the top, w, h
    part = run(ctx, cls(ctx), eye, moved, scissor=rect, clear=(1.0, 0.0, 0.0, 1.0))
    inside = np.zeros((H, W), bool)
    inside[20:50, 10:50] = True
    np.testing.assert_array_equal(part[inside], full[inside])
    assert (part[~inside] == (255, 0, 0, 255)).all()


def test_forward_resets_its_depth_so_frames_need_no_depth_clear(ctx):
    eye = render_scene(ctx, pose(), FOV, W, H)
    tex = EyeTextures(ctx, eye)
    target = DisplayTarget(ctx, W, H)
    warp = ForwardDepthWarp(ctx, cell_px=4)
    try:
        target.clear()
        warp.render(tex, DISPLAY, pose(0, 0, 0, (-0.1, 0.0, 0.1)), None, target)  # near everything
        warp.render(tex, DISPLAY, pose(0, 0, 0, (0.1, 0.0, -0.1)), None, target)  # then far: no clear
        second = target.read()
    finally:
        for obj in (warp, target, tex):
            obj.release()
    fresh = run(ctx, ForwardDepthWarp(ctx, cell_px=4), eye, pose(0, 0, 0, (0.1, 0.0, -0.1)))
    covered = ~black(fresh)
    np.testing.assert_array_equal(second[covered], fresh[covered])


@pytest.mark.parametrize("cell", [1, 4, 8])
def test_finer_grid_is_not_worse(ctx, cell):
    eye = render_scene(ctx, pose(), FOV, W, H)
    moved = pose(0, 0, 0, (0.1, 0.0, 0.0))
    truth = render_scene(ctx, moved, FOV, W, H).color
    errors = {c: mae(run(ctx, ForwardDepthWarp(ctx, cell_px=c), eye, moved), truth) for c in (cell, 16)}
    assert errors[cell] <= errors[16]


@pytest.mark.parametrize("cls", DEPTH_WARPS, ids=IDS)
@pytest.mark.parametrize("missing", [0.0, -1.0, np.inf, np.nan])
def test_depth_without_data_counts_as_far_away(ctx, cls, missing):
    eye = render_scene(ctx, pose(), FOV, W, H)
    depth = eye.depth.copy()
    depth[:, : W // 2] = missing  # e.g. the sky or a hole of a captured depth map
    holey = EyeBuffer(eye.color, eye.pose, eye.fov, depth)
    far = EyeBuffer(eye.color, eye.pose, eye.fov, np.where(np.arange(W) < W // 2, 1e6, eye.depth).astype(np.float32))
    moved = pose(2, 0, 0, (0.05, 0.0, 0.0))
    out = run(ctx, cls(ctx), holey, moved)
    np.testing.assert_array_equal(out, run(ctx, cls(ctx), far, moved))
    rot = run(ctx, RotationWarp(ctx), eye, moved)
    left = np.zeros((H, W), bool)
    left[10:-10, 8 : W // 2 - 8] = True  # away from the seam with real depth
    assert mae(out, rot, left) < 1.0  # at infinity the positional warp is the rotation-only one


def test_needs_depth(ctx):
    eye = render_scene(ctx, pose(), FOV, W, H)
    flat = EyeBuffer(eye.color, eye.pose, eye.fov)
    for cls in DEPTH_WARPS:
        with pytest.raises(WarpError, match="no depth"):
            run(ctx, cls(ctx), flat, pose())


@pytest.mark.parametrize(
    "cls, options, where",
    [
        (ForwardDepthWarp, {"cell_px": 0}, "cell_px"),
        (ForwardDepthWarp, {"cell_px": 2.5}, "cell_px"),
        (ForwardDepthWarp, {"edge": "wrap"}, "edge"),
        (ReverseDepthWarp, {"max_translation_m": -1.0}, "max_translation_m"),
        (ReverseDepthWarp, {"steps": 0}, "steps"),
        (ReverseDepthWarp, {"refine": -1}, "refine"),
        (ReverseDepthWarp, {"near_m": 0.0}, "near_m"),
    ],
)
def test_bad_options_are_warp_errors(ctx, cls, options, where):
    with pytest.raises(WarpError) as err:
        cls(ctx, **options)
    assert err.value.line().startswith(f"{where}:")


# -- the adaptive grid: coarse cells where the parallax is affine, fine cells elsewhere ----------

def _moved_error(ctx, warp, size=(256, 224)):
    fov = Fov.from_degrees(-45, 45, 40, -40)
    display = DisplaySpec(*size, fov)
    eye = render_scene(ctx, pose(), fov, *size)
    moved = pose(2.0, 0.5, 0.0, (0.08, 0.0, 0.02))
    truth = render_scene(ctx, moved, fov, *size).color
    out = run(ctx, warp, eye, moved, None, display)
    has = ~black(out)
    return mae(out, truth, has), black(out).mean()


def test_adaptive_grid_keeps_the_fine_grids_accuracy(ctx):
    adaptive = ForwardDepthWarp(ctx, cell_px=4, coarse_px=16)
    err, holes = _moved_error(ctx, adaptive)
    refined = adaptive.last_refined
    uniform_err, uniform_holes = _moved_error(ctx, ForwardDepthWarp(ctx, cell_px=4, coarse_px=4))
    coarse_err, _ = _moved_error(ctx, ForwardDepthWarp(ctx, cell_px=16, coarse_px=16))
    assert 0.02 < refined < 0.9                       # it is adaptive: some cells, not all
    assert err <= uniform_err * 1.03 + 0.02           # against the ground truth, as good as the fine grid
    assert holes <= uniform_holes + 0.001             # the crack filler leaves no gaps at refined edges
    assert coarse_err > uniform_err * 1.1             # negative control: the coarse grid alone is worse


def test_adaptive_grid_without_refinement_is_the_coarse_grid(ctx):
    lax = ForwardDepthWarp(ctx, cell_px=4, coarse_px=16)
    lax.refine_error_px = 1e9                         # nothing is ever refined
    coarse = ForwardDepthWarp(ctx, cell_px=16, coarse_px=16)
    a, _ = _moved_error(ctx, lax)
    b, _ = _moved_error(ctx, coarse)
    assert lax.last_refined == 0.0 and a == pytest.approx(b, abs=0.05)


@pytest.mark.parametrize("options", [{"coarse_px": 6}, {"coarse_px": 2}, {"coarse_px": 2048}, {"cell_px": 8, "coarse_px": 12}])
def test_coarse_cell_must_be_a_multiple_of_the_cell(ctx, options):
    with pytest.raises(WarpError) as err:
        ForwardDepthWarp(ctx, **{"cell_px": 4, **options})
    assert err.value.where == "coarse_px"
