"""Replay: drift-free pacing under a fake clock, speed, looping, fast mode, simpy-driven
release, close from another thread, and a short real-clock run."""

import threading

import numpy as np
import pytest
import simpy

from devices.replay import ReplayError, ReplaySchedule, ReplaySource
from devices.samples import IMUSample
from devices.source import SampleSource
from devices.trace_format import Trace, empty_rows


def _trace(times_ns) -> Trace:
    rows = empty_rows("imu", len(times_ns))
    rows["t_ns"] = times_ns
    rows["ay"] = 9.8
    rows["gx"] = np.arange(len(times_ns))  # sample index, to check order
    return Trace("imu", rows, {}, "mem")


class FakeClock:
    """A clock that only moves when slept on; each sleep overshoots by `late` ns (a slow OS)."""

    def __init__(self, start: int = 5_000, late: int = 0) -> None:
        self.now = start
        self.late = late
        self.sleeps: list[int] = []

    def __call__(self) -> int:
        return self.now

    def sleep_until(self, t: int) -> None:
        self.sleeps.append(t)
        if t > self.now:
            self.now = t + self.late


# irregular spacing: 0, 1, 3, 3.5, 10 ms
TIMES = [100_000_000, 101_000_000, 103_000_000, 103_500_000, 110_000_000]


@pytest.mark.parametrize("speed", [1.0, 2.0, 0.5])
@pytest.mark.parametrize("late", [0, 300_000])
def test_release_targets_are_start_plus_offset(speed: float, late: int) -> None:
    clock = FakeClock(late=late)
    released: list[tuple[int, int]] = []
    src = ReplaySource(_trace(TIMES), speed=speed, clock=clock, sleep_until=clock.sleep_until,
                       on_release=lambda target, actual: released.append((target, actual)))
    out = list(src)
    offsets = np.array(TIMES) - TIMES[0]
    # targets from the one start instant, never from the previous (late) release: no drift
    np.testing.assert_array_equal([t for t, _ in released], 5_000 + np.round(offsets / speed).astype(int))
    # sample times keep the trace's own spacing, re-based to the start
    np.testing.assert_array_equal([s.t_ns for s in out], 5_000 + offsets)
    np.testing.assert_array_equal([s.gyro[0] for s in out], range(len(TIMES)))
    assert all(isinstance(s, IMUSample) for s in out)


def test_loop_continues_one_period_after_the_end() -> None:
    sched = ReplaySchedule(_trace([0, 10, 20]), start_ns=1000, loop=True)
    got = [sched.pop().t_ns for _ in range(7)]
    assert got == [1000, 1010, 1020, 1030, 1040, 1050, 1060]


def test_due_returns_everything_up_to_now() -> None:
    sched = ReplaySchedule(_trace(TIMES), start_ns=0)
    assert [s.t_ns for s in sched.due(2_999_999)] == [0, 1_000_000]
    assert [s.t_ns for s in sched.due(3_500_000)] == [3_000_000, 3_500_000]
    assert sched.due(9_000_000) == []
    assert len(sched.due(10_000_000)) == 1 and sched.finished


def test_fast_mode_never_sleeps() -> None:
    clock = FakeClock()
    out = list(ReplaySource(_trace(TIMES), fast=True, clock=clock, sleep_until=clock.sleep_until))
    assert len(out) == len(TIMES) and clock.sleeps == []


def test_simpy_environment_drives_release() -> None:
    env = simpy.Environment(initial_time=1_000)
    src = ReplaySource(_trace(TIMES), clock=env, speed=2.0)
    log: list[tuple[float, int]] = []
    env.process(src.process(lambda s: log.append((env.now, s.t_ns))))
    env.run()
    offsets = np.array(TIMES) - TIMES[0]
    np.testing.assert_array_equal([now for now, _ in log], 1_000 + offsets // 2)
    np.testing.assert_array_equal([t for _, t in log], 1_000 + offsets)
    with pytest.raises(ReplayError):
        iter(src).__next__()


def test_close_from_another_thread_ends_a_looping_replay() -> None:
    src = ReplaySource(_trace([0, 1_000_000, 2_000_000]), loop=True)  # real clock, 1 kHz, forever
    assert isinstance(src, SampleSource)
    n = [0]

    def consume() -> None:
        for _ in src:
            n[0] += 1

    th = threading.Thread(target=consume)
    th.start()
    while n[0] < 20:
        th.join(0.01)
    src.close()
    th.join(2)
    assert not th.is_alive() and n[0] >= 20


def test_real_clock_replay_is_in_order_and_context_managed() -> None:
    times = np.arange(30) * 1_000_000
    with ReplaySource(_trace(times)) as src:
        out = [s.t_ns for s in src]
    assert src.closed
    assert np.all(np.diff(out) == 1_000_000) and len(out) == 30


@pytest.mark.parametrize("kw", [{"speed": 0.0}, {"speed": -1.0}, {"speed": 1e-300}, {"speed": float("nan")},
                                {"speed": float("inf")}])
def test_bad_speed(kw) -> None:
    with pytest.raises(ReplayError) as exc:
        ReplaySource(_trace(TIMES), **kw)
    assert exc.value.where == "speed" and "must be between" in exc.value.what
