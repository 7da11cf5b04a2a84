"""Tracker: source → fusion → history on its own thread; staleness; errors handed over."""

import threading
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from devices.errors import DeviceError
from devices.fusion import GRAVITY
from devices.readers import load_trace
from devices.replay import ReplaySource
from devices.samples import IMUSample, PoseSample
from devices.source import SourceBase
from devices.tracker import Tracker, TrackerError


class GatedSource(SourceBase):
    """Yields the samples it is handed, one at a time, until closed."""

    def __init__(self) -> None:
        super().__init__()
        self._items: list = []
        self._cv = threading.Condition()

    def give(self, *samples) -> None:
        with self._cv:
            self._items.extend(samples)
            self._cv.notify_all()

    def __iter__(self) -> Iterator:
        while True:
            with self._cv:
                while not self._items and not self.closed:
                    self._cv.wait(0.01)
                if self.closed:
                    return
                item = self._items.pop(0)
            if isinstance(item, BaseException):
                raise item
            yield item

    def _close(self) -> None:
        with self._cv:
            self._cv.notify_all()


class Clock:
    def __init__(self) -> None:
        self.now = 0

    def __call__(self) -> int:
        return self.now


def _wait_for(tracker: Tracker, n: int) -> None:
    for _ in range(500):
        if tracker.state().samples + tracker.state().rejected >= n:
            return
        threading.Event().wait(0.005)
    raise AssertionError(f"tracker did not consume {n} samples")


def test_imu_trace_through_tracker_matches_offline_fusion(data_dir: Path) -> None:
    from devices.fusion import fuse_trace

    trace = load_trace(data_dir / "euroc-imu-synthetic.csv")
    src = ReplaySource(trace, fast=True)
    with Tracker(src) as tr:
        assert tr.wait(10)
        state = tr.state()
    assert state.samples == len(trace)
    offline = fuse_trace(trace).quaternions()[-1]
    np.testing.assert_allclose(np.abs(np.dot(state.pose.orientation, offline)), 1.0, atol=1e-12)
    # history holds world angular velocity: extrapolating 10 ms turns on about +Y at 0.5 rad/s
    ahead = tr.pose_at(state.t_ns + 10_000_000)
    step = Rotation.from_quat(ahead.pose.orientation) * Rotation.from_quat(state.pose.orientation).inv()
    np.testing.assert_allclose(step.as_rotvec(), [0.0, 0.005, 0.0], atol=2e-4)


def test_staleness_holds_last_pose() -> None:
    clock = Clock()
    src = GatedSource()
    tr = Tracker(src, stale_after_ns=50_000_000, clock=clock).start()
    assert tr.state().stale and tr.state().samples == 0
    q = tuple(Rotation.from_rotvec([0.0, 0.3, 0.0]).as_quat())
    src.give(PoseSample(1_000, q))
    _wait_for(tr, 1)
    clock.now = 40_000_000
    s = tr.state()
    assert not s.stale and s.age_ns == 40_000_000
    clock.now = 60_000_001
    s = tr.state()
    assert s.stale
    np.testing.assert_allclose(s.pose.orientation, q, atol=1e-12)
    src.give(PoseSample(2_000, q))
    _wait_for(tr, 2)
    assert not tr.state().stale
    tr.stop()


def test_repeated_time_is_counted_not_fatal() -> None:
    src = GatedSource()
    tr = Tracker(src).start()
    src.give(IMUSample(10, (0.0, 0.0, 0.0), (0.0, GRAVITY, 0.0)), PoseSample(10, (0.0, 0.0, 0.0, 1.0)))
    _wait_for(tr, 2)
    s = tr.state()
    assert s.samples == 1 and s.rejected == 1
    tr.stop()


@pytest.mark.parametrize("err, expected", [(DeviceError("dk2", "unplugged for good"), DeviceError),
                                           (RuntimeError("boom"), TrackerError)])
def test_source_errors_reach_the_reader(err: BaseException, expected: type) -> None:
    src = GatedSource()
    tr = Tracker(src).start()
    src.give(err)
    assert tr.wait(2)
    with pytest.raises(expected):
        tr.state()
    with pytest.raises(expected):
        tr.stop()


# -- the lock-free snapshot the compositor's loop reads -------------------------------------------

def _turning(n: int, rate: float = 0.8) -> list[PoseSample]:
    """Pose samples 1 ms apart of a head turning about +Y at ``rate`` rad/s (no stored angular
    velocity, so extrapolation uses the last two samples), moving 0.1 m/s along +X."""
    return [PoseSample(1_000_000 * (i + 1), tuple(Rotation.from_rotvec([0.0, rate * 1e-3 * (i + 1), 0.0]).as_quat()),
                       (1e-4 * (i + 1), 0.0, 0.0)) for i in range(n)]


def test_snapshot_answers_as_the_history_does_past_the_newest() -> None:
    clock = Clock()
    src = GatedSource()
    tr = Tracker(src, stale_after_ns=50_000_000, clock=clock).start()
    assert tr.snapshot() is None and not tr.state_of(None).samples
    samples = _turning(20)
    src.give(*samples)
    _wait_for(tr, 20)
    snap = tr.snapshot()
    t_last, pose = tr.history.newest()
    assert (snap.newest.t_ns, snap.samples) == (t_last, 20)
    np.testing.assert_allclose(snap.newest.pose.orientation, pose.orientation, atol=1e-15)
    times = t_last + np.array([1, 4_000_000, 12_000_000, 80_000_000])     # the last one past the 50 ms horizon
    q, p, kinds, sample_t = snap.newest.extrapolate(times)
    hq, hp, hk, ht = tr.history.lookup(times)
    np.testing.assert_allclose(q, hq, atol=1e-15)
    np.testing.assert_allclose(p, hp, atol=1e-15)
    assert kinds.tolist() == hk.tolist() == ["extrapolated"] * 3 + ["clamped"]
    assert sample_t.tolist() == ht.tolist()
    # independent truth: 0.8 rad/s about +Y for 12 ms beyond the newest sample, 0.1 m/s along +X
    step = Rotation.from_quat(q[2]) * Rotation.from_quat(pose.orientation).inv()
    np.testing.assert_allclose(step.as_rotvec(), [0.0, 0.8 * 0.012, 0.0], atol=1e-9)
    np.testing.assert_allclose(p[2], [2e-3 + 0.1 * 0.012, 0.0, 0.0], atol=1e-9)
    clock.now = 60_000_000
    assert tr.state_of(snap).stale and tr.state_of(snap).age_ns == 60_000_000
    tr.stop()


def test_snapshot_is_a_copy_the_writer_does_not_touch() -> None:
    """A snapshot taken before more samples arrive still describes the sample it was taken at
    (negative control for a snapshot that aliases the writer's buffers)."""
    src = GatedSource()
    tr = Tracker(src).start()
    samples = _turning(5)
    src.give(*samples[:3])
    _wait_for(tr, 3)
    before = tr.snapshot()
    src.give(*samples[3:])
    _wait_for(tr, 5)
    after = tr.snapshot()
    assert before.newest.t_ns == samples[2].t_ns and after.newest.t_ns == samples[4].t_ns
    assert not np.allclose(before.newest.last, after.newest.last)
    np.testing.assert_allclose(before.newest.pose.orientation, samples[2].orientation, atol=1e-15)
    with pytest.raises(DeviceError, match="after the newest"):
        before.newest.extrapolate([before.newest.t_ns])
    tr.stop()
