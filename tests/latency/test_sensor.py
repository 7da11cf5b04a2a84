"""The computed sensor: sample age bounded by the rates, as the article says."""

from __future__ import annotations

import numpy as np
import pytest

from latency.config import SensorConfig
from latency.distributions import parse_dist
from latency.sensor import Sensor

ZERO = parse_dist(0.0, "t", positive=False)


def _ages(cfg, seed=1, n=5000):
    s = Sensor(cfg, np.random.default_rng(seed), end_ns=10**10)
    reads = np.random.default_rng(99).integers(10**8, 9 * 10**9, n)
    return np.array([r - s.measured_at(int(r)) for r in reads]) / 1e6


@pytest.mark.parametrize("rate, poll, max_ms, reached_ms", [
    (None, None, 0.0, 0.0),           # ideal: sampled exactly when read
    (1000.0, None, 1.0, 0.95),
    (500.0, None, 2.0, 1.9),
    # the article: 125 Hz HID gives up to 8 ms of jitter; the 1 kHz sampling adds a fixed phase < 1 ms
    (1000.0, 125.0, 9.0, 7.9),
    (1000.0, 1000.0, 2.0, 0.95),
])
def test_sample_age_is_bounded_by_the_rates(rate, poll, max_ms, reached_ms):
    ages = _ages(SensorConfig(rate, 0, 0, poll, ZERO))
    assert ages.min() >= 0
    assert ages.max() <= max_ms
    assert ages.max() >= reached_ms      # and the range the poll alone spans occurs


def test_filter_and_os_delay_add_to_the_age():
    os = parse_dist({"dist": "uniform", "low_ms": 0.0, "high_ms": 2.0}, "t", positive=False)
    ages = _ages(SensorConfig(None, 0, 3_000_000, None, os))
    assert ages.min() >= 3.0 and ages.max() <= 5.0
    assert ages.mean() == pytest.approx(4.0, abs=0.05)


def test_jitter_keeps_samples_in_order_and_about_the_rate():
    ages = _ages(SensorConfig(1000.0, 20_000, 0, None, ZERO))
    assert ages.min() >= 0 and ages.max() < 1.2
    assert ages.mean() == pytest.approx(0.5, abs=0.05)
