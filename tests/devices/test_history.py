"""Pose history: lookups of every kind, time order, ring overwrite, and one writer with many
readers that never see a torn sample."""

import threading

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from devices.history import HistoryError, PoseHistory

MS = 1_000_000


def _yaw(rad: float) -> tuple:
    return tuple(Rotation.from_rotvec([0.0, rad, 0.0]).as_quat())


def _filled(capacity: int = 8, n: int = 6, omega: bool = False) -> PoseHistory:
    h = PoseHistory(capacity, max_extrapolation_ns=20 * MS)
    for i in range(n):  # 10 ms apart, turning at 1 rad/s about +Y, moving 1 m/s along x
        h.push(i * 10 * MS, _yaw(0.01 * i), (0.01 * i, 0.0, 0.0), (0.0, 1.0, 0.0) if omega else None)
    return h


@pytest.mark.parametrize("omega", [False, True])
@pytest.mark.parametrize("t_ms, kind, sample_ms, yaw", [
    (20, "exact", 20, 0.02),
    (25, "interpolated", 25, 0.025),
    (0, "exact", 0, 0.0),
    (-5, "oldest", 0, 0.0),
    (60, "extrapolated", 60, 0.06),
    (70, "extrapolated", 70, 0.07),
    (100, "clamped", 70, 0.07),
])
def test_lookup_kinds(omega: bool, t_ms: int, kind: str, sample_ms: int, yaw: float) -> None:
    r = _filled(omega=omega).get(t_ms * MS)
    assert r.kind == kind
    assert r.sample_t_ns == sample_ms * MS
    np.testing.assert_allclose(Rotation.from_quat(r.pose.orientation).as_rotvec(), [0.0, yaw, 0.0], atol=1e-12)
    # position is interpolated, and extrapolated from the last two samples' velocity, whether or
    # not an angular velocity is stored (1 m/s along x: x = 0.06 m at +10 ms, not 0.05)
    np.testing.assert_allclose(r.pose.position, (yaw, 0.0, 0.0), atol=1e-12)


@pytest.mark.parametrize("t", [50 * MS, 10 * MS])
def test_rejects_time_going_backwards_or_repeating(t: int) -> None:
    h = _filled()
    with pytest.raises(HistoryError) as exc:
        h.push(t, _yaw(0.0))
    assert ("repeats" if t == 50 * MS else "goes backwards") in exc.value.what
    assert h.newest()[0] == 50 * MS


def test_ring_overwrites_oldest() -> None:
    h = _filled(capacity=4, n=6)
    assert len(h) == 4
    r = h.get(0)
    assert r.kind == "oldest" and r.sample_t_ns == 20 * MS


@pytest.mark.parametrize("call", [lambda h: h.get(0), lambda h: h.newest()])
def test_empty_history_is_an_error(call) -> None:
    with pytest.raises(HistoryError):
        call(PoseHistory(4))


def test_single_sample_extrapolation_holds_it() -> None:
    h = PoseHistory(4)
    h.push(0, _yaw(0.3))
    r = h.get(10 * MS)
    assert r.kind == "extrapolated"
    np.testing.assert_allclose(Rotation.from_quat(r.pose.orientation).as_rotvec(), [0.0, 0.3, 0.0], atol=1e-12)


def test_one_writer_many_readers_no_torn_reads() -> None:
    """Each pose encodes its own time twice (yaw angle and x position); a reader that ever saw a
    mix of two samples would find them disagree."""
    h = PoseHistory(64, max_extrapolation_ns=0)
    n = 3000
    stop = threading.Event()
    bad: list[str] = []
    reads = [0]

    def writer() -> None:
        for i in range(1, n + 1):
            h.push(i * MS, _yaw((i % 1000) * 1e-3), (float(i), 0.0, 0.0))
        stop.set()

    def reader() -> None:
        while not stop.is_set() or reads[0] < 50:
            try:
                t, pose = h.newest()
            except HistoryError:
                continue
            yaw = Rotation.from_quat(pose.orientation).as_rotvec()[1]
            i = int(round(pose.position[0]))
            if t != i * MS or abs(yaw - (i % 1000) * 1e-3) > 1e-9:
                bad.append(f"t={t} pos={pose.position[0]} yaw={yaw}")
            r = h.get(t)  # an exact hit, or 'oldest' if the ring moved on
            if r.kind == "exact" and abs(r.pose.position[0] - i) > 1e-9:
                bad.append(f"exact lookup at {t} gave position {r.pose.position[0]}")
            reads[0] += 1

    threads = [threading.Thread(target=writer)] + [threading.Thread(target=reader) for _ in range(3)]
    for th in threads:
        th.start()
    for th in threads:
        th.join(30)
    assert not any(th.is_alive() for th in threads)
    assert reads[0] >= 50
    assert not bad, bad[:3]
    assert h.newest()[0] == n * MS


# Closed-form motion: a constant world angular velocity about a tilted axis and a constant
# linear velocity. Slerp between two samples of it and extrapolation by that angular velocity
# (stored, or implied by the last two samples) are both exact, so every lookup must match the
# formula to rounding, at irregular sample spacing.
OMEGA = np.array([0.3, -1.1, 0.6])      # rad/s, world frame
VEL = np.array([0.4, -0.2, 1.5])        # m/s
Q0 = Rotation.from_euler("YXZ", [20, -10, 5], degrees=True)
P0 = np.array([0.1, 1.6, -0.3])
SAMPLE_MS = np.array([0.0, 4.0, 11.0, 13.5, 21.0, 30.0])
HORIZON_MS = 15.0


def _truth(t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    q = (Rotation.from_rotvec(np.outer(t_s, OMEGA)) * Q0).as_quat()
    return q, P0 + np.outer(t_s, VEL)


def _moving(omega: bool) -> PoseHistory:
    h = PoseHistory(16, max_extrapolation_ns=int(HORIZON_MS * MS))
    q, p = _truth(SAMPLE_MS / 1e3)
    for t, qi, pi in zip(SAMPLE_MS, q, p):
        h.push(int(t * MS), tuple(qi), tuple(pi), tuple(OMEGA) if omega else None)
    return h


QUERY_MS = np.array([-3.0, 0.0, 2.0, 4.0, 7.7, 12.0, 13.5, 17.25, 29.9, 30.0, 31.0, 38.0, 45.0, 60.0])
EXPECTED_KIND = ["oldest", "exact", "interpolated", "exact", "interpolated", "interpolated", "exact",
                 "interpolated", "interpolated", "exact", "extrapolated", "extrapolated", "extrapolated",
                 "clamped"]
# what each lookup describes: before the oldest sample, the oldest; past the horizon, the horizon
DESCRIBED_MS = np.clip(QUERY_MS, 0.0, SAMPLE_MS[-1] + HORIZON_MS)


@pytest.mark.parametrize("omega", [False, True], ids=["omega-from-samples", "omega-stored"])
@pytest.mark.parametrize("how", ["get", "get_many"])
def test_lookups_follow_closed_form_motion(omega: bool, how: str) -> None:
    h = _moving(omega)
    times = (QUERY_MS * MS).astype(np.int64)
    if how == "get":
        results = [h.get(int(t)) for t in times]
        q = np.array([r.pose.orientation for r in results])
        p = np.array([r.pose.position for r in results])
        kinds = [r.kind for r in results]
        np.testing.assert_array_equal([r.sample_t_ns for r in results], (DESCRIBED_MS * MS).astype(np.int64))
    else:
        q, p, kinds = h.get_many(times)
    assert list(kinds) == EXPECTED_KIND
    q_true, p_true = _truth(DESCRIBED_MS / 1e3)
    angle = (Rotation.from_quat(q).inv() * Rotation.from_quat(q_true)).magnitude()
    np.testing.assert_allclose(angle, 0.0, atol=1e-9)
    np.testing.assert_allclose(p, p_true, atol=1e-12)


def test_closed_form_check_can_fail() -> None:
    """Negative control: holding the newest pose (no extrapolation) misses the closed form by
    far more than the tolerance above, so a lookup that forgot to extrapolate would fail."""
    q_last, p_last = _truth(SAMPLE_MS[-1:] / 1e3)
    q_true, p_true = _truth(np.array([SAMPLE_MS[-1] + 8.0]) / 1e3)
    assert (Rotation.from_quat(q_last).inv() * Rotation.from_quat(q_true)).magnitude()[0] > 1e-3
    assert np.abs(p_last - p_true).max() > 1e-3


def test_extrapolation_is_the_one_prediction_bounded_at_its_horizon():
    """devices.history.extrapolate_orientations: devices.predict.predict_orientations up to the
    bound, held at the bound past it (a closed form: a constant turn about +Y)."""
    from devices.history import extrapolate_orientations
    from devices.pose import angles_between_deg
    from devices.predict import MAX_EXTRAPOLATION_NS, predict_orientations

    q0 = np.array([0.0, 0.0, 0.0, 1.0])
    w = np.array([0.0, np.radians(100.0), 0.0])
    dt = np.array([10_000_000, 50_000_000, 80_000_000])
    q, used, clamped = extrapolate_orientations(q0, w, dt)
    assert MAX_EXTRAPOLATION_NS == 50_000_000
    assert used.tolist() == [10_000_000, 50_000_000, 50_000_000] and clamped.tolist() == [False, False, True]
    np.testing.assert_allclose(angles_between_deg(np.broadcast_to(q0, (3, 4)), q), [1.0, 5.0, 5.0], atol=1e-9)
    # negative control: the unbounded prediction goes on to 8 degrees
    np.testing.assert_allclose(angles_between_deg(q0, predict_orientations(q0, w, 0.08)), 8.0, atol=1e-9)
