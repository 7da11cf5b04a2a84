"""The Rift's clock anchor follows a drifting device clock (devices/rift/timing.py): a fake host
clock, a DK2 whose crystal runs 100 ppm slow or fast, transport delays of at least 100 µs, a
300 ms host stall. Independent truth: the host time at which each sample was really taken."""

import sys
from pathlib import Path

import numpy as np
import pytest

from devices.rift import ReportAssembler

sys.path.insert(0, str(Path(__file__).resolve().parent))
from hid_fake import RawSample, encode_dk2  # noqa: E402

MS = 1_000_000
FLOOR_NS = 100_000          # the transport's fastest delivery: no clock estimate can see below it
ZERO = RawSample((0, 0, 0), (0, 0, 0))


def _run(asm: ReportAssembler, drift_ppm: float, seconds: float = 20.0, seed: int = 7):
    """Feed one report a device millisecond; returns (emitted t_ns, true host time of each sample)."""
    rng = np.random.default_rng(seed)
    n = int(seconds * 1000)
    k = np.arange(n, dtype=np.int64)
    host0 = 5 * 10**12
    true_ns = host0 + np.round(k * MS * (1 + drift_ppm * 1e-6)).astype(np.int64)   # when it was sampled
    arrive = true_ns + FLOOR_NS + rng.exponential(200_000, n).astype(np.int64)
    stall = (k >= n // 2) & (k < n // 2 + 300)             # 300 ms in which the host reads nothing
    arrive[stall] = max(arrive[stall].max(), true_ns[n // 2 + 300])
    arrive = np.maximum.accumulate(arrive)                 # reports are read in order
    got = []
    for i in range(n):
        samples, lost = asm.feed(encode_dk2([ZERO], timestamp=int(k[i] * 1000) % (1 << 32)), int(arrive[i]))
        assert lost == 0
        got.extend(s.t_ns for s in samples)
    return np.array(got, dtype=np.int64), true_ns


@pytest.mark.parametrize("drift_ppm", [100.0, -100.0])
def test_the_anchor_follows_a_drifting_device_clock(drift_ppm):
    t, true_ns = _run(ReportAssembler("dk2"), drift_ppm)
    err = t - true_ns - FLOOR_NS           # what the estimate adds beyond the unknowable floor
    # a drift that raises host − device lags by drift × the window (100 ppm × 1 s = 100 µs) plus
    # the fastest delivery's excess in the window (exponential, mean 200 µs / 1000 reports)
    assert np.abs(err).max() < 150_000, np.abs(err).max()
    assert np.abs(err[-1000:]).max() < 150_000
    # the samples keep the device's spacing to within the slew (500 ppm of 1 ms), never backwards
    d = np.diff(t)
    assert d.min() > 0 and np.abs(d - MS * (1 + drift_ppm * 1e-6)).max() <= 500 + 100 + 1


def test_the_old_fixed_anchor_is_off_by_the_drift():
    """Negative control: an anchor fixed at open (the minimum of the first 32 reports, never
    updated, as the driver had it) is off by 100 ppm × 20 s = 2 ms at the end."""
    fixed = ReportAssembler("dk2", anchor_reports=32, anchor_window=32, slew_ppm=0)
    t, true_ns = _run(fixed, 100.0)
    err = t - true_ns - FLOOR_NS
    assert err[-1] == pytest.approx(-2_000_000, abs=300_000)
    assert np.abs(err).max() > 1_700_000
