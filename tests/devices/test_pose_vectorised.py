"""devices.pose's vectorised orientation maths against scipy's Rotation and Slerp (an
independent implementation) and closed forms, each with a negative control."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation, Slerp

from devices import pose as Q

R1 = Rotation.random(500, random_state=1)
R2 = Rotation.random(500, random_state=2)
SMALL = Rotation.from_rotvec(np.random.default_rng(3).normal(0, 1e-7, (500, 3)))


def test_multiply_and_conjugate() -> None:
    np.testing.assert_allclose(np.abs(np.einsum("ij,ij->i", Q.multiply(R1.as_quat(), R2.as_quat()), (R1 * R2).as_quat())), 1.0, atol=1e-12)
    np.testing.assert_allclose(Q.multiply(R1.as_quat(), Q.conjugate(R1.as_quat()))[:, 3], 1.0, atol=1e-12)


@pytest.mark.parametrize("rot", [R1, SMALL], ids=["random", "tiny"])
def test_rotvec_round_trip(rot) -> None:
    np.testing.assert_allclose(Q.to_rotvec(rot.as_quat()), rot.as_rotvec(), atol=1e-12)
    np.testing.assert_allclose(Q.angles_between(Q.from_rotvec(rot.as_rotvec()), rot.as_quat()), 0.0, atol=1e-12)


@pytest.mark.parametrize("b", [R2, R1 * SMALL], ids=["random", "tiny"])
def test_angle_between(b) -> None:
    want = (R1.inv() * b).magnitude()
    np.testing.assert_allclose(Q.angles_between(R1.as_quat(), b.as_quat()), want, rtol=1e-9, atol=1e-15)
    # and it can fail: a different rotation gives a different angle
    assert np.abs(Q.angles_between(R1.as_quat(), R2.as_quat()) - (R1.inv() * (R1 * SMALL)).magnitude()).max() > 0.1


def test_slerp_matches_scipy() -> None:
    a, b = R1[0], R1[0] * Rotation.from_rotvec([0.3, -0.2, 0.1])
    f = np.linspace(0, 1, 11)
    want = Slerp([0.0, 1.0], Rotation.concatenate([a, b]))(f)
    got = Q.slerp_quaternions(np.repeat(a.as_quat()[None], 11, 0), np.repeat(-b.as_quat()[None], 11, 0), f)  # -b: same rotation
    np.testing.assert_allclose(Q.angles_between(got, want.as_quat()), 0.0, atol=1e-12)


def test_trace_truth_is_the_slerp_of_its_samples() -> None:
    """TraceInput.truth (segment slerps prepared once) against scipy's Slerp of the same samples."""
    from latency.trace_input import TraceInput
    from tests.latency.synthetic import turn

    tr = turn(0.0, seconds=0.05, hz=100.0)
    rots = Rotation.random(len(tr), random_state=7)
    q = rots.as_quat()
    for j, c in enumerate(("qx", "qy", "qz", "qw")):
        tr.data[c] = q[:, j]
    ti = TraceInput(tr)
    t = np.linspace(tr.t_ns[0], tr.t_ns[-1], 301).astype(np.int64)
    want = Slerp(tr.t_ns.astype(float), rots)(t.astype(float))
    np.testing.assert_allclose(Q.angles_between(ti.truth(t), want.as_quat()), 0.0, atol=1e-7)
    np.testing.assert_allclose(np.linalg.norm(ti.truth(t), axis=1), 1.0, atol=1e-12)


def test_rotate_vectors_matches_scipy_and_the_one_vector_form() -> None:
    v = np.random.default_rng(4).normal(size=(500, 3))
    got = Q.rotate_vectors(R1.as_quat(), v)
    np.testing.assert_allclose(got, R1.apply(v), atol=1e-12)
    one = np.array([Q.rotate_vector(tuple(q), tuple(x)) for q, x in zip(R1.as_quat()[:50], v[:50])])
    np.testing.assert_allclose(one, got[:50], atol=1e-14)
    assert np.abs(got - R1.inv().apply(v)).max() > 0.1      # negative control: the inverse rotation differs


@pytest.mark.parametrize("rot", [R2, SMALL], ids=["random", "tiny"])
def test_angular_velocity_is_the_world_rotation_between_them_over_dt(rot) -> None:
    dt = np.random.default_rng(5).uniform(1e-4, 0.1, 500)
    q_to = (rot * R1).as_quat()                             # rot applied in the world frame after R1
    np.testing.assert_allclose(Q.angular_velocity(R1.as_quat(), -q_to, dt), rot.as_rotvec() / dt[:, None], rtol=1e-9, atol=1e-12)
    # negative control: the body-frame composition (R1 then rot in body axes) is another velocity
    body = Q.angular_velocity(R1.as_quat(), (R1 * rot).as_quat(), dt)
    if rot is R2:
        assert np.abs(body - rot.as_rotvec() / dt[:, None]).max() > 0.1


def test_slerp_extends_past_its_ends_along_the_geodesic() -> None:
    """f outside [0, 1] (the closed loop's warp poses, a line past a band's last) follows the same
    great circle: exp(f log(a⁻¹ b)) from a, a closed form."""
    a, b = R1[:50], R1[:50] * Rotation.from_rotvec([0.2, 0.1, -0.3])
    for f in (-0.5, 1.5, 2.0):
        want = a * Rotation.from_rotvec(f * (a.inv() * b).as_rotvec())
        np.testing.assert_allclose(Q.angles_between(Q.slerp_quaternions(a.as_quat(), b.as_quat(), f), want.as_quat()), 0.0, atol=1e-12)


def test_orientation_track_holds_outside_and_refuses_bad_times() -> None:
    q = Rotation.random(3, random_state=9).as_quat()
    track = Q.OrientationTrack(np.array([0, 10, 20]), q)
    np.testing.assert_allclose(Q.angles_between(track.at(np.array([-5, 0, 20, 99])), q[[0, 0, 2, 2]]), 0.0, atol=1e-12)
    with pytest.raises(ValueError):
        Q.OrientationTrack(np.array([0, 10, 10]), q)
