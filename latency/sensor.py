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

from bisect import bisect_right

import numpy as np

from configs.headsets import sample_period_ns
from latency.config import SensorConfig

__all__ = ["Sensor"]


class Sensor:
    """Answers ``measured_at(read_ns)`` for a :class:`SensorConfig`, drawing from ``rng``;
    ``end_ns`` bounds the reads (sample times are drawn up to it when they jitter)."""

    __slots__ = ("_period", "_phase", "_poll", "_poll_phase", "_filter", "_os", "_times", "_starts", "_block", "_block_at", "_prev")

    #: jittered sample times are held as one int64 array (8 B a sample: an hour at 1 kHz is 29 MB)
    #: and searched as Python lists of this many samples, made when a read first needs them
    BLOCK = 1 << 14

    def __init__(self, cfg: SensorConfig, rng: np.random.Generator, end_ns: int) -> None:
        self._period = sample_period_ns(cfg.rate_hz)
        self._poll = sample_period_ns(cfg.poll_hz)
        # phases relative to the display clock: drawn once per run
        self._phase = 0 if self._period is None else int(rng.integers(0, self._period))
        self._poll_phase = 0 if self._poll is None else int(rng.integers(0, self._poll))
        self._filter = cfg.filter_delay_ns
        self._os = cfg.os_delay.bind(rng)
        self._times: np.ndarray | None = None
        self._starts: list[int] = []
        self._block: list[int] = []
        self._block_at = -1
        self._prev: tuple[int, list[int]] = (-1, [])
        if self._period is not None and cfg.jitter_ns > 0:
            n = int(end_ns // self._period) + 16
            steps = np.maximum(rng.normal(self._period, cfg.jitter_ns, n), 1.0)
            np.cumsum(steps, out=steps)
            start = self._phase - self._period
            self._times = start + np.rint(steps).astype(np.int64)
            del steps
            self._starts = self._times[::self.BLOCK].tolist()      # first sample time of each block

    def measured_at(self, read_ns: int) -> int:
        """The instant (ns) the newest sample visible to a read at ``read_ns`` was measured."""
        t = read_ns - self._os.draw()
        poll = self._poll
        if poll is not None:
            t -= (t - self._poll_phase) % poll
        t -= self._filter
        period = self._period
        if period is None:
            return t
        if self._times is not None:
            # the newest jittered sample time <= t (inline: the pipeline's hottest call, 2 a frame, 1 a band)
            b = bisect_right(self._starts, t) - 1
            if b >= 0:
                block = self._block if b == self._block_at else self._load_block(b)
                return block[bisect_right(block, t) - 1]
        return t - (t - self._phase) % period

    def _load_block(self, b: int) -> list[int]:
        """Make block ``b`` the current one (two kept: reads near a block's edge go back and forth)."""
        assert self._times is not None
        prev, self._block_at = (self._block_at, self._block), b
        self._block = prev[1] if prev[0] == b else self._times[b * self.BLOCK:(b + 1) * self.BLOCK].tolist()
        self._prev = prev
        return self._block
