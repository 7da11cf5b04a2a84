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
    if not omega or kind not in ("extrapolated", "clamped"):
        # position is interpolated, and extrapolated from the last two samples' velocity
        np.testing.assert_allclose(r.pose.position[0], yaw, atol=1e-12)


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


@pytest.mark.parametrize("omega", [False, True])
def test_get_many_agrees_with_get(omega: bool) -> None:
    h = _filled(omega=omega)
    times = np.array([-5, 0, 3, 10, 17, 25, 50, 55, 64, 70, 71, 200]) * MS
    q, p, kinds = h.get_many(times)
    for i, t in enumerate(times):
        r = h.get(int(t))
        assert kinds[i] == r.kind
        assert abs(float(np.dot(q[i], r.pose.orientation))) == pytest.approx(1.0, abs=1e-12)
        np.testing.assert_allclose(p[i], r.pose.position, atol=1e-12)
