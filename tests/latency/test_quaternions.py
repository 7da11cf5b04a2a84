"""latency.quaternions against scipy's Rotation (an independent implementation)."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation, Slerp

from latency import quaternions as Q

R1 = Rotation.random(500, random_state=1)
R2 = Rotation.random(500, random_state=2)
SMALL = Rotation.from_rotvec(np.random.default_rng(3).normal(0, 1e-7, (500, 3)))


def test_multiply_and_conjugate() -> None:
    np.testing.assert_allclose(np.abs(np.einsum("ij,ij->i", Q.multiply(R1.as_quat(), R2.as_quat()), (R1 * R2).as_quat())), 1.0, atol=1e-12)
    np.testing.assert_allclose(Q.multiply(R1.as_quat(), Q.conjugate(R1.as_quat()))[:, 3], 1.0, atol=1e-12)


@pytest.mark.parametrize("rot", [R1, SMALL], ids=["random", "tiny"])
def test_rotvec_round_trip(rot) -> None:
    np.testing.assert_allclose(Q.to_rotvec(rot.as_quat()), rot.as_rotvec(), atol=1e-12)
    np.testing.assert_allclose(Q.angle_between(Q.from_rotvec(rot.as_rotvec()), rot.as_quat()), 0.0, atol=1e-12)


@pytest.mark.parametrize("b", [R2, R1 * SMALL], ids=["random", "tiny"])
def test_angle_between(b) -> None:
    want = (R1.inv() * b).magnitude()
    np.testing.assert_allclose(Q.angle_between(R1.as_quat(), b.as_quat()), want, rtol=1e-9, atol=1e-15)
    # and it can fail: a different rotation gives a different angle
    assert np.abs(Q.angle_between(R1.as_quat(), R2.as_quat()) - (R1.inv() * (R1 * SMALL)).magnitude()).max() > 0.1


def test_slerp_matches_scipy() -> None:
    a, b = R1[0], R1[0] * Rotation.from_rotvec([0.3, -0.2, 0.1])
    f = np.linspace(0, 1, 11)
    want = Slerp([0.0, 1.0], Rotation.concatenate([a, b]))(f)
    got = Q.slerp(np.repeat(a.as_quat()[None], 11, 0), np.repeat(-b.as_quat()[None], 11, 0), f)  # -b: same rotation
    np.testing.assert_allclose(Q.angle_between(got, want.as_quat()), 0.0, atol=1e-12)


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
    np.testing.assert_allclose(Q.angle_between(ti.truth(t), want.as_quat()), 0.0, atol=1e-7)
    np.testing.assert_allclose(np.linalg.norm(ti.truth(t), axis=1), 1.0, atol=1e-12)
