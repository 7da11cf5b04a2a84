"""warp.pacing's clock and geometry: the vsync clock (with phase), the one band geometry shared
by the model and the compositor, scanout and photon times. Checked against closed forms."""

from fractions import Fraction

import numpy as np
import pytest
from hypothesis import given, strategies as st

from latency.config import load_pipeline
from latency.shown import Showing, scan_positions
from latency.pipeline import simulate
from warp.pacing import DisplayTiming, VsyncClock, band_edges, band_of, late_warp_start_ns, photon_delay_ns
from warp.scan import bands as display_bands

MS = 1_000_000


@pytest.mark.parametrize("hz, n, expected_ns", [
    (60, 1, 16_666_666), (60, 3, 50_000_000), (Fraction(125, 2), 1, 16_000_000),
    (90, 9, 100_000_000), (90, 1, 11_111_111), (Fraction(120000, 1001), 1, 8_341_666),
])
def test_vsync_times_are_exact_floors(hz, n, expected_ns):
    assert VsyncClock(hz).time(n) == expected_ns == n * 10**9 * Fraction(hz).denominator // Fraction(hz).numerator


@given(st.integers(1, 10_000), st.integers(-10**15, 10**15), st.integers(-10**12, 10**12))
def test_index_at_or_after_is_the_inverse_of_time(hz, t, phase):
    c = VsyncClock(Fraction(hz, 7), phase)
    n = c.index_at_or_after(t)
    assert c.time(n) >= t > c.time(n - 1)
    assert c.next(t) == c.time(n)


def test_locking_to_a_real_vsync_keeps_the_rate_and_moves_the_phase():
    c = VsyncClock(90).locked_to(1_234_567_891)
    assert c.time(0) == 1_234_567_891
    assert c.time(9) - c.time(0) == 100_000_000
    assert c.next(1_234_567_892) == c.time(1)
    assert c.refresh_hz == 90


@pytest.mark.parametrize("lines, bands", [(1080, 16), (1200, 16), (1080, 7), (17, 17), (5, 1), (2160, 32)])
def test_band_edges_split_lines_evenly_and_band_of_agrees(lines, bands):
    edges = band_edges(lines, bands)
    assert edges[0] == 0 and edges[-1] == lines
    sizes = np.diff(edges)
    assert sizes.min() >= 1 and sizes.max() - sizes.min() <= 1
    pos = np.arange(lines)
    # independent of band_of's formula: look each line up among the edges
    assert np.array_equal(band_of(pos, lines, bands), np.searchsorted(edges, pos, side="right") - 1)


def test_the_compositor_bands_are_the_model_bands():
    # 1080 lines in 16 bands: the compositor's bands (warp.scan) hold exactly the lines the model
    # assigns to each band (the two once disagreed at bands 3, 7, 11 and 15)
    model = band_of(np.arange(1080), 1080, 16)
    for b in display_bands(1920, 1080, "top-to-bottom", 16):
        assert set(np.flatnonzero(model == b.index)) == set(range(b.first_line, b.last_line + 1))
    # negative control: the rounded-linspace split that warp.scan used before disagrees
    old = np.linspace(0, 1080, 17).round().astype(int)
    assert [b for b in range(16) if old[b] != band_edges(1080, 16)[b]] == [3, 7, 11, 15]


def test_band_edges_refuse_more_bands_than_lines():
    with pytest.raises(ValueError):
        band_edges(10, 11)


@pytest.mark.parametrize("args, expected", [
    ((0, 0, 16e6, 0), 0),
    ((1_000_000, 1, 16e6, 4_000_000), 1_000_000 + 16_000_000 + 2_000_000),
    ((0, 0, 11_111_111.1, 0, 2_000_000), 1_000_000),            # low persistence: half the window
])
def test_photon_delay(args, expected):
    assert photon_delay_ns(*args) == expected


def test_scan_and_photon_times_closed_form():
    t = DisplayTiming(lines=1080, vblank_ns=1_000_000, delay_ns=3_000_000)
    # 62.5 Hz: 16 ms refresh, 15 ms of active scan after a 1 ms blank
    assert t.scan_ns(0, 16 * MS, np.array([0, 540, 1079])).tolist() == [MS, MS + 7_500_000, MS + 1079 * 15 * MS // 1080]
    assert t.photon_ns(0, 16 * MS, 0) == 4 * MS
    assert t.band_starts_ns(0, 16 * MS, 4).tolist() == [MS + b * 270 * 15 * MS // 1080 for b in range(4)]
    assert late_warp_start_ns(16 * MS, 2 * MS) == 14 * MS


def test_the_model_warps_each_band_by_the_band_geometry():
    cfg = load_pipeline("continuous-warp", frames=4, sets=["report.lines=all"])
    log = simulate(cfg)
    sh = Showing(cfg, log).refreshes(cfg.warmup_frames, 2, scan_positions(cfg))
    warp_band = np.array([w.band for w in log.warps])[sh.warp]
    assert np.array_equal(warp_band, np.broadcast_to(band_of(sh.positions, 1080, 16), warp_band.shape))
    # the line each band starts with is scanned out at its warp's deadline
    deadline = np.array([w.deadline for w in log.warps])[sh.warp]
    first = np.isin(sh.positions, band_edges(1080, 16)[:-1])
    assert np.array_equal(sh.scan[:, first], deadline[:, first])


@pytest.mark.parametrize("hz", [Fraction(60), Fraction(75), Fraction(90), Fraction(8999, 100), Fraction(144000, 1001)])
def test_vsync_times_of_arrays_are_the_clock_times(hz):
    """VsyncClock.times (the one vectorised vsync arithmetic) against time(n) in Python ints, in
    the int64 fast path and past it (n so large that n x 1e9 x den overflows int64)."""
    clock = VsyncClock(hz, phase_ns=12_345)
    for n in (np.arange(-5, 500), np.array([[3, 7], [10**6, 0]]), np.array([5 * 10**9, 5 * 10**9 + 1, 10**7])):
        got = clock.times(n)
        assert got.shape == n.shape and got.dtype == np.int64
        assert got.tolist() == np.vectorize(clock.time, otypes=[object])(n).tolist()
    assert clock.times(np.array([], dtype=np.int64)).shape == (0,)
    # the exact ratio's period, rounded once (and not 1e9 / float(hz), rounded twice)
    from warp.pacing import period_ns
    assert period_ns(hz) == clock.period_ns == float(Fraction(10**9) / hz)
    # negative control: a clock of another rate disagrees by the 500th vsync
    assert (VsyncClock(hz + Fraction(1, 1000), 12_345).times(np.arange(500)) != clock.times(np.arange(500))).any()


def test_panel_timing_is_the_models_and_the_daemons():
    """warp.pacing.panel_timing builds the model's (latency.config) and the daemon's
    (warp.daemon.headset) timing alike: lines across both eyes, the low-persistence delay."""
    from latency.config import load_pipeline
    from warp.daemon.headset import load_display
    from warp.scan import panel_lines

    for headset in ("dk2", "cv1", "dk1"):
        cfg = load_pipeline("carmack/timewarp", headset=headset)
        disp = load_display(headset)
        d, s = cfg.display, cfg.scanout
        assert disp.timing == cfg.timing
        assert cfg.scan_lines == panel_lines(d.width_px, d.height_px, s.direction, s.eyes)
        assert disp.period_ns == cfg.display.period_ns == VsyncClock(d.refresh_hz).period_ns
    # closed forms: DK2, 1920 columns scanned right to left, both eyes at once, low persistence 2 ms
    assert panel_lines(960, 1080, "right-to-left", "sequential") == 1920
    assert panel_lines(960, 1080, "top-to-bottom", "simultaneous") == 1080
    from warp.pacing import panel_timing
    low = panel_timing(100, 0, 75, 0, 0, 100_000, "low", 2_000_000)
    full = panel_timing(100, 0, 75, 0, 0, 100_000, "full", 2_000_000)
    assert (low.delay_ns, full.delay_ns) == (1_050_000, 50_000)     # negative control: persistence counts


def test_sample_period_is_rounded_and_at_least_one_ns():
    from configs.headsets import sample_period_ns

    assert sample_period_ns(None) is None
    assert sample_period_ns(1000.0) == 1_000_000
    assert sample_period_ns(7.0) == 142_857_143                     # rounded, not truncated
    assert sample_period_ns(3e9) == 1
