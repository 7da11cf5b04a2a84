"""devices.pose's angle between orientations, its one-vector rotation and its slerp, against
scipy's Rotation (an independent implementation) and closed forms (the array forms:
test_pose_vectorised.py)."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from devices.pose import angle_between_deg, angles_between_deg, rotate_vector

RNG = np.random.default_rng(7)
A = Rotation.random(200, random_state=1)
B = Rotation.random(200, random_state=2)


def test_angles_match_scipy_magnitude() -> None:
    got = angles_between_deg(A.as_quat(), B.as_quat())
    np.testing.assert_allclose(got, np.degrees((A.inv() * B).magnitude()), atol=1e-10)


@pytest.mark.parametrize("angle_deg", [0.0, 1e-6, 1e-3, 0.5, 90.0, 179.999, 180.0])
def test_angles_closed_form_about_an_axis(angle_deg: float) -> None:
    """A rotation of exactly angle_deg about a random axis, from random starting orientations
    and with either sign of the second quaternion (same rotation, other hemisphere)."""
    axis = RNG.normal(size=3)
    step = Rotation.from_rotvec(np.radians(angle_deg) * axis / np.linalg.norm(axis))
    b = (step * A).as_quat()
    for sign in (1.0, -1.0):
        np.testing.assert_allclose(angles_between_deg(A.as_quat(), sign * b), angle_deg, atol=1e-9)


def test_scalar_form_and_unnormalised_inputs() -> None:
    q = (0.0, np.sin(0.25), 0.0, np.cos(0.25))  # 0.5 rad about +Y
    assert angle_between_deg((0, 0, 0, 1), q) == pytest.approx(np.degrees(0.5), abs=1e-12)
    assert angle_between_deg((0, 0, 0, 3.0), tuple(1e-5 * np.array(q))) == pytest.approx(np.degrees(0.5), abs=1e-12)
    with pytest.raises(ValueError):
        angle_between_deg((0, 0, 0, 0), q)


def test_rotate_vector_matches_scipy() -> None:
    v = RNG.normal(size=(200, 3))
    got = np.array([rotate_vector(tuple(q), tuple(x)) for q, x in zip(A.as_quat(), v)])
    np.testing.assert_allclose(got, A.apply(v), atol=1e-12)
    # negative control: the conjugate rotation gives a different answer
    assert np.abs(got - A.inv().apply(v)).max() > 0.1


def test_slerp_matches_scipy_on_the_short_arc() -> None:
    from scipy.spatial.transform import Slerp

    from devices.pose import slerp_quaternions

    f = RNG.uniform(0.0, 1.0, 200)
    got = slerp_quaternions(A.as_quat(), -B.as_quat(), f)       # either sign of b: the same rotation
    want = np.array([Slerp([0.0, 1.0], Rotation.concatenate([a, b]))([t]).as_quat()[0]
                     for a, b, t in zip(A, B, f)])
    np.testing.assert_allclose(angles_between_deg(got, want), 0.0, atol=1e-6)
    np.testing.assert_allclose(np.linalg.norm(got, axis=1), 1.0, atol=1e-12)
