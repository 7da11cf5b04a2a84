"""View generators: head/neck model, sensor-ignoring view, delta correction, the render-start call."""

import dataclasses

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from devices.pose import Pose
from devices.samples import PoseSample
from warp.errors import WarpError
from warp.view_bypass import DeltaView, FixedView, HeadNeckModel, ViewParams, bypass_view


def _q(yaw=0.0, pitch=0.0, roll=0.0):
    return tuple(Rotation.from_euler("YXZ", [yaw, pitch, roll], degrees=True).as_quat())


def _pos(p: Pose) -> np.ndarray:
    return np.asarray(p.position)


# Pivot (0, -0.075, 0.08), neck→eyes (0, 0.075, -0.08) in head axes, IPD 64 mm.
@pytest.mark.parametrize(
    "q, centre, left_minus_centre",
    [
        (_q(), (0.0, 0.0, 0.0), (-0.032, 0.0, 0.0)),
        (_q(yaw=90), (-0.08, 0.0, 0.08), (0.0, 0.0, 0.032)),        # turned left: eyes swing left
        (_q(yaw=180), (0.0, 0.0, 0.16), (0.032, 0.0, 0.0)),
        (_q(pitch=-90), (0.0, -0.155, 0.005), (-0.032, 0.0, 0.0)),   # looking down: eyes drop below the pivot
        (_q(pitch=90), (0.0, 0.005, 0.155), (-0.032, 0.0, 0.0)),     # looking up
        (_q(roll=90), (-0.075, -0.075, 0.0), (0.0, -0.032, 0.0)),   # head tilted onto the left shoulder
    ],
    ids=["level", "yaw-left", "yaw-back", "down", "up", "roll-left"],
)
def test_head_neck_model_moves_eyes_with_orientation(q, centre, left_minus_centre):
    view = HeadNeckModel()(PoseSample(t_ns=123, orientation=q))
    np.testing.assert_allclose(_pos(view.head), centre, atol=1e-12)
    np.testing.assert_allclose(_pos(view.left) - _pos(view.head), left_minus_centre, atol=1e-12)
    np.testing.assert_allclose(_pos(view.right) - _pos(view.head), -np.asarray(left_minus_centre), atol=1e-12)
    for eye in view.eyes:
        np.testing.assert_allclose(eye.orientation, Pose(q).orientation, atol=1e-12)
    assert view.sensor_t_ns == 123


@settings(max_examples=50, deadline=None)
@given(st.lists(st.floats(-1, 1), min_size=4, max_size=4).filter(lambda v: np.linalg.norm(v) > 0.1), st.floats(0.05, 0.075))
def test_head_neck_model_keeps_ipd_and_neck_length(q, ipd):
    model = HeadNeckModel(ipd_m=ipd)
    view = model(PoseSample(0, tuple(q)))
    np.testing.assert_allclose(np.linalg.norm(_pos(view.right) - _pos(view.left)), ipd, rtol=1e-9)
    neck = np.linalg.norm(_pos(view.head) - np.asarray(model.neck_position_m))
    np.testing.assert_allclose(neck, np.linalg.norm(model.neck_to_eyes_m), rtol=1e-9)


def test_positional_sample_is_the_head_itself():
    view = HeadNeckModel(ipd_m=0.06)(PoseSample(5, _q(yaw=90), position=(1.0, 1.7, -2.0)))
    np.testing.assert_allclose(_pos(view.head), (1.0, 1.7, -2.0))
    np.testing.assert_allclose(_pos(view.left), (1.0, 1.7, -1.97), atol=1e-12)


def test_attached_models_follow_the_head():
    gun = Pose(position=(0.2, -0.3, -0.4))
    view = HeadNeckModel(attached={"gun": gun})(PoseSample(0, _q(yaw=90)))
    np.testing.assert_allclose(_pos(view.attached["gun"]), _pos(view.head) + (-0.4, -0.3, -0.2), atol=1e-12)
    with pytest.raises(TypeError):
        view.attached["knife"] = gun  # read-only: the renderer cannot mutate it


def test_fixed_view_ignores_the_sensor():
    cut = FixedView(Pose(_q(yaw=30), (0.5, 1.6, 3.0)))
    a = cut(PoseSample(1, _q(yaw=-80, pitch=40), position=(9.0, 9.0, 9.0)))
    b = cut(PoseSample(2, _q()))
    for pa, pb in zip((a.head, *a.eyes), (b.head, *b.eyes)):
        assert pa == pb
    np.testing.assert_allclose(_pos(a.head), (0.5, 1.6, 3.0))
    assert (a.sensor_t_ns, b.sensor_t_ns) == (1, 2)
    again = FixedView.from_view(a)(PoseSample(3, _q()))
    np.testing.assert_allclose(_pos(again.left), _pos(a.left), atol=1e-12)


def test_delta_view_corrects_the_game_view_by_head_motion():
    game_head = Pose(_q(), (0.0, 1.6, 0.0))
    game_view = HeadNeckModel()(PoseSample(0, _q()))
    game_view = ViewParams(*(Pose(p.orientation, tuple(_pos(p) + (0.0, 1.6, 0.0))) for p in (game_view.left, game_view.right, game_view.head)))
    delta = DeltaView(game_view, game_head)
    same = delta(PoseSample(10, game_head.orientation))
    np.testing.assert_allclose(_pos(same.left), _pos(game_view.left), atol=1e-12)
    turned = delta(PoseSample(20, _q(yaw=90)))
    np.testing.assert_allclose(_pos(turned.left), (0.0, 1.6, 0.032), atol=1e-12)  # rotated about the head
    np.testing.assert_allclose(turned.left.orientation, Pose(_q(yaw=90)).orientation, atol=1e-12)
    moved = delta(PoseSample(30, _q(), position=(0.1, 1.6, 0.0)))
    np.testing.assert_allclose(_pos(moved.right), (0.132, 1.6, 0.0), atol=1e-12)


def test_bypass_samples_once_at_render_start():
    calls = []

    def sample(t_ns):
        calls.append(t_ns)
        return PoseSample(t_ns - 2_000_000, _q(yaw=10))

    view = bypass_view(HeadNeckModel(), sample, 16_000_000)
    assert calls == [16_000_000]
    assert view.sensor_t_ns == 14_000_000


@pytest.mark.parametrize("make", [HeadNeckModel, lambda: FixedView(Pose())], ids=["head-neck", "fixed"])
def test_generators_hold_no_mutable_state(make):
    gen = make()
    sample = PoseSample(7, _q(yaw=20, pitch=5))
    first = gen(sample)
    with pytest.raises(dataclasses.FrozenInstanceError):
        gen.ipd_m = 0.07
    second = gen(sample)
    assert first.left == second.left and first.right == second.right


@pytest.mark.parametrize(
    "call, match",
    [
        (lambda: HeadNeckModel(ipd_m=-0.01), "ipd_m"),
        (lambda: HeadNeckModel(neck_to_eyes_m=(0.0, float("nan"), 0.0)), "neck_to_eyes_m"),
        (lambda: HeadNeckModel(attached={"x": (0, 0, 0)}), "attached"),
        (lambda: HeadNeckModel()((0, 0, 0, 1)), "PoseSample or a Pose"),
        (lambda: bypass_view(lambda s: "view", lambda t: Pose(), 0), "not ViewParams"),
        (lambda: bypass_view(None, lambda t: Pose(), 0), "callable"),
    ],
    ids=["ipd", "neck-nan", "attached", "sensor-type", "returns-junk", "not-callable"],
)
def test_bad_input_is_a_warp_error(call, match):
    with pytest.raises(WarpError, match=match):
        call()


def test_generated_eye_poses_render_a_stereo_pair(ctx):
    """The renderer's side: sample at render start, render each eye at its pose. The near cube
    (left of centre, 1.05 m away) sits further right in the left eye's image than in the right's."""
    from warp.eye import Fov
    from warp.scene import render_scene

    view = bypass_view(HeadNeckModel(ipd_m=0.064), lambda t_ns: PoseSample(t_ns, _q()), 0)
    fov = Fov.from_degrees(-45, 45, 40, -40)
    left, right = (render_scene(ctx, eye, fov, 96, 80) for eye in view.eyes)

    def near_cube_columns(eye):
        return np.nonzero(eye.depth < 1.5)[1].mean()

    disparity_px = near_cube_columns(left) - near_cube_columns(right)
    # 64 mm at about 1.1 m, 48 px per unit tangent: roughly 2.8 px.
    assert 1.5 < disparity_px < 4.5


def test_eye_pose_is_the_head_moved_half_the_ipd_along_its_own_x():
    """warp.eye.eye_pose against scipy's Rotation.apply; the daemon, the client library and the
    view generators share its one IPD_M."""
    from scipy.spatial.transform import Rotation

    import warp.client
    import warp.daemon.server
    from warp.eye import IPD_M, eye_pose

    rng = np.random.default_rng(3)
    for q in Rotation.random(20, random_state=rng).as_quat():
        head = Pose(tuple(q), tuple(rng.normal(size=3)))
        for eye, sign in ((0, -1.0), (1, 1.0)):
            want = np.asarray(head.position) + Rotation.from_quat(q).apply((sign * IPD_M / 2, 0.0, 0.0))
            np.testing.assert_allclose(eye_pose(head, eye).position, want, atol=1e-12)
        # negative control: the two eyes are IPD_M apart, so swapping them is caught
        assert np.linalg.norm(np.subtract(eye_pose(head, 0).position, eye_pose(head, 1).position)) == pytest.approx(IPD_M)
    assert warp.client.IPD_M is IPD_M and warp.daemon.server.IPD_M is IPD_M
    assert HeadNeckModel().ipd_m == IPD_M
