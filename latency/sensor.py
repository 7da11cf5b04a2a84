"""The head sensor, computed from sample times instead of one simulation event per sample.

Samples are taken every ``1 / rate_hz`` from a random phase; with ``jitter_ms`` each interval is
drawn around that period (the sensor's clock is not locked to the display's), and the sample
times are drawn once, for the whole run, as one array. Each sample is ready ``filter_delay``
after it was taken. A USB HID transport delivers what is ready at each poll (every
``1 / poll_hz`` from a random phase); the OS then hands the report to the application after a
random delay, drawn once per read. :meth:`Sensor.measured_at` answers the one question the
pipeline asks: reading at time t, when was the motion measured that I get? (``ideal``: at t,
less any filter and OS delay.)
"""

from __future__ import annotations

import bisect

import numpy as np

from latency.config import SensorConfig

__all__ = ["Sensor"]


class Sensor:
    """Answers ``measured_at(read_ns)`` for a :class:`SensorConfig`, drawing from ``rng``;
    ``end_ns`` bounds the reads (sample times are drawn up to it when they jitter)."""

    __slots__ = ("_period", "_phase", "_poll", "_poll_phase", "_filter", "_os", "_times")

    def __init__(self, cfg: SensorConfig, rng: np.random.Generator, end_ns: int) -> None:
        self._period = None if cfg.rate_hz is None else max(1, int(round(1e9 / cfg.rate_hz)))
        self._poll = None if cfg.poll_hz is None else max(1, int(round(1e9 / cfg.poll_hz)))
        # phases relative to the display clock: drawn once per run
        self._phase = 0 if self._period is None else int(rng.integers(0, self._period))
        self._poll_phase = 0 if self._poll is None else int(rng.integers(0, self._poll))
        self._filter = cfg.filter_delay_ns
        self._os = cfg.os_delay.bind(rng)
        self._times: list[int] | None = None
        if self._period is not None and cfg.jitter_ns > 0:
            n = int(end_ns // self._period) + 16
            steps = np.maximum(rng.normal(self._period, cfg.jitter_ns, n), 1.0)
            start = self._phase - self._period
            self._times = (start + np.rint(np.cumsum(steps))).astype(np.int64).tolist()

    def measured_at(self, read_ns: int) -> int:
        """The instant (ns) the newest sample visible to a read at ``read_ns`` was measured."""
        t = read_ns - self._os.draw()
        if self._poll is not None:
            t = self._poll_phase + (t - self._poll_phase) // self._poll * self._poll
        t -= self._filter
        if self._period is None:
            return t
        if self._times is not None:
            i = bisect.bisect_right(self._times, t) - 1
            if i >= 0:
                return self._times[i]
        return self._phase + (t - self._phase) // self._period * self._period
