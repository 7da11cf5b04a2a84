"""Replay a trace as a live source: paced to the monotonic clock, as fast as possible, or
driven by a simpy clock; optionally looping.

Pacing never accumulates drift: sample i is released at ``start + offset_i / speed`` where
``offset_i`` is its time since the trace's first sample (plus whole loop periods), measured
from one start instant, not from the previous release.

Released samples are re-timed onto the replay's clock: ``t_ns = start + offset_i`` (the trace's
own spacing is kept even at other speeds, so gyro rates stay consistent with time).

:class:`ReplaySchedule` is the clock-free core (it takes *now* and returns what is due),
so the same code runs live, under a fake clock in tests and inside a simulation.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Generator, Iterator
from typing import Any

import numpy as np

from devices.errors import DeviceError
from devices.source import Clock, Sample, SourceBase
from devices.trace_format import Trace

__all__ = ["ReplaySchedule", "ReplaySource", "ReplayError", "Clock", "precise_sleep_until", "check_speed",
           "MIN_SPEED", "MAX_SPEED"]
# Clock (a callable returning now, int ns) is devices.source's, re-exported here.


class ReplayError(DeviceError):
    """A replay that cannot run as asked (bad speed, empty trace, simpy misuse)."""


def _is_simpy_env(obj: Any) -> bool:
    return hasattr(obj, "timeout") and hasattr(obj, "now") and hasattr(obj, "process")


MIN_SPEED = 1e-3
"""Slowest playback factor: 1000× slower than real time (slower ones overflow the clock)."""
MAX_SPEED = 1e6
"""Fastest paced playback factor (use fast=True for no pacing at all)."""


def check_speed(speed: float, where: str = "speed") -> float:
    """speed if it is a usable playback factor, else ReplayError(where, ...)."""
    if not MIN_SPEED <= speed <= MAX_SPEED:  # False for nan too
        raise ReplayError(where, f"must be between {MIN_SPEED:g} and {MAX_SPEED:g} "
                                 f"(1 = real time), got {speed:g}")
    return speed


class ReplaySchedule:
    """Which sample comes next and when (target ns on the replay clock).

    start_ns: the replay clock's time for the trace's first sample. speed: 2.0 plays twice as
    fast. loop: start again after the last sample, one median sample period later.
    """

    def __init__(self, trace: Trace, start_ns: int, speed: float = 1.0, loop: bool = False) -> None:
        if len(trace) == 0:
            raise ReplayError(trace.path, "trace has no samples")
        check_speed(speed)
        self.trace = trace
        self.start_ns = int(start_ns)
        self.speed = float(speed)
        self.loop = loop
        t = trace.t_ns.astype(np.int64)
        self._offsets = (t - t[0]).tolist()
        period = int(np.median(np.diff(t))) if len(t) > 1 else 1_000_000
        self._loop_ns = int(t[-1] - t[0]) + max(period, 1)
        self._i = 0
        self._lap = 0

    @property
    def finished(self) -> bool:
        return not self.loop and self._i >= len(self._offsets)

    def _offset(self) -> int:
        return self._offsets[self._i] + self._lap * self._loop_ns

    def next_target_ns(self) -> int | None:
        """When the next sample is due on the replay clock, or None when finished."""
        if self.finished:
            return None
        return self.start_ns + int(round(self._offset() / self.speed))

    def pop(self) -> Sample:
        """The next sample, re-timed to start_ns + its offset; advances the schedule."""
        if self.finished:
            raise ReplayError(None, "replay is finished")
        s = self.trace.sample(self._i, self.start_ns + self._offset())
        self._i += 1
        if self.loop and self._i >= len(self._offsets):
            self._i = 0
            self._lap += 1
        return s

    def due(self, now_ns: int) -> list[Sample]:
        """Every sample whose release time is at or before now_ns."""
        out = []
        while (t := self.next_target_ns()) is not None and t <= now_ns:
            out.append(self.pop())
        return out


def precise_sleep_until(target_ns: int, clock: Clock = time.monotonic_ns, spin_ns: int = 200_000) -> None:
    """Sleep until target_ns on clock: time.sleep for most of it, then spin the last spin_ns."""
    while True:
        left = target_ns - clock()
        if left <= 0:
            return
        if left > spin_ns:
            time.sleep((left - spin_ns) * 1e-9)


class ReplaySource(SourceBase):
    """A trace as a :class:`~devices.source.SampleSource`.

    speed: playback rate (1.0 = real time). fast: release every sample at once, no waiting
    (times still re-timed from the start instant). loop: repeat forever (until close()).
    clock: a callable returning ns (default time.monotonic_ns), or a simpy Environment (its
    ``now`` in ns): then run ``env.process(source.process(sink))`` instead of iterating.
    sleep_until: how to wait for a target time on clock (default: time.sleep then spin the
    last spin_ns, which assumes clock runs at wall-clock speed: pass one with any other clock).
    on_release: called with (target_ns, released_ns) for every paced sample (pacing stats).
    """

    def __init__(self, trace: Trace, *, speed: float = 1.0, fast: bool = False, loop: bool = False,
                 clock: Clock | Any | None = None, sleep_until: Callable[[int], None] | None = None,
                 spin_ns: int = 200_000, on_release: Callable[[int, int], None] | None = None) -> None:
        super().__init__()
        self.trace = trace
        self.speed = speed
        self.fast = fast
        self.loop = loop
        self._env = clock if _is_simpy_env(clock) else None
        if self._env is not None:
            env = self._env
            self._clock: Clock = lambda: int(env.now)
        else:
            self._clock = clock if clock is not None else time.monotonic_ns
        clk = self._clock
        self._sleep_until = sleep_until or (lambda t: precise_sleep_until(t, clk, spin_ns))
        self._on_release = on_release
        check_speed(speed)
        if len(trace) == 0:
            raise ReplayError(trace.path, "trace has no samples")

    def __iter__(self) -> Iterator[Sample]:
        if self._env is not None:
            raise ReplayError(None, "a simpy-driven replay runs as env.process(source.process(sink))")
        sched = ReplaySchedule(self.trace, self._clock(), self.speed, self.loop)
        while not self.closed:
            target = sched.next_target_ns()
            if target is None:
                return
            if not self.fast:
                self._sleep_until(target)
                if self.closed:
                    return
                if self._on_release is not None:
                    self._on_release(target, self._clock())
            yield sched.pop()

    def process(self, sink: Callable[[Sample], None]) -> Generator[Any, Any, None]:
        """A simpy process releasing each sample at its time on env.now (ns) into sink."""
        if self._env is None:
            raise ReplayError(None, "process() needs a simpy Environment passed as clock=")
        env = self._env
        sched = ReplaySchedule(self.trace, int(env.now), self.speed, self.loop)
        while not self.closed:
            target = sched.next_target_ns()
            if target is None:
                return
            if target > env.now:
                yield env.timeout(target - env.now)
            sink(sched.pop())
