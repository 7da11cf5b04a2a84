"""The per-refresh shortcuts of latency/shown.py and latency/metrics.py against the direct
computation: vsync times, scan times, broadcast per-refresh values, known min/max/sum, the
scanout stage per scan-length class, sparse histogram counts; and the figures of a run against
plain numpy over its whole arrays (an independent second computation)."""

from __future__ import annotations

from fractions import Fraction

import numpy as np
import pytest

from latency.config import load_pipeline
from latency.metrics import Series, _known, _scanout_rows, measure, one_image_per_refresh, run_budget
from latency.pipeline import simulate
from latency.shown import Showing, scan_positions
from warp.pacing import VsyncClock

CASES = [("carmack/timewarp", "cv1", ["display.refresh_hz=90"]), ("carmack/vsync", "dk2", []),
         ("carmack/continuous-warp", None, []), ("carmack/unsynchronized", None, []),
         ("carmack/timewarp", None, ["display.refresh_hz=59.94"])]


@pytest.mark.parametrize("hz", [90, Fraction(60000, 1001), 59.94, 72])
@pytest.mark.parametrize("first", [0, 12, 10**6, 10**9])
def test_vsyncs_are_the_clocks_times(hz, first):
    cfg = load_pipeline("carmack/timewarp", sets=[f"display.refresh_hz={float(hz)!r}"], frames=30)
    showing = Showing(cfg, simulate(cfg))
    clock = VsyncClock(cfg.display.refresh_hz)
    got = showing.vsyncs(first, 50)
    assert got.tolist() == [clock.time(n) for n in range(first, first + 50)]


@pytest.mark.parametrize("name, headset, sets", CASES)
def test_shown_equals_the_direct_per_line_computation(name, headset, sets):
    cfg = load_pipeline(name, headset=headset, sets=sets, frames=300)
    log = simulate(cfg)
    pos = scan_positions(cfg)
    sh = Showing(cfg, log).refreshes(cfg.warmup_frames, cfg.frames, pos)
    clock, timing = VsyncClock(cfg.display.refresh_hz), cfg.timing
    v = np.array([clock.time(n) for n in range(cfg.warmup_frames, cfg.warmup_frames + cfg.frames + 1)])
    assert np.array_equal(sh.scan, timing.scan_ns(v[:-1, None], v[1:, None], pos[None, :]))
    assert np.array_equal(sh.photon, sh.scan + timing.delay_ns)
    if sh.scan_offsets is not None:
        assert np.array_equal(sh.scan, sh.vsync[:, None] + sh.scan_offsets[sh.period_class])
    if cfg.warp.mode != "none":         # each line's values are those of its warp record
        w = sh.warp
        assert np.array_equal(sh.read, log.warp_array("read")[w]) and np.array_equal(sh.measured, log.warp_array("measured")[w])
        assert np.array_equal(sh.frame, log.warp_array("frame")[w])
    else:
        assert np.array_equal(sh.read, log.frame_array("view_read")[sh.frame])
    broadcast = sh.frame.strides[1] == 0
    assert broadcast == one_image_per_refresh(cfg)


@pytest.mark.parametrize("name, headset, sets", CASES)
def test_figures_equal_numpy_over_the_whole_arrays(name, headset, sets):
    """min, max and mean exactly, p50/p99 within the histogram's bin (independent of Series)."""
    cfg = load_pipeline(name, headset=headset, sets=sets, frames=1500)
    b = measure(cfg, simulate(cfg))
    f = run_budget(cfg, chunk=211)
    order = np.argsort(scan_positions(cfg))        # the sampled lines along the scan (DK2: right to left)
    first, last = int(order[0]), int(order[-1])
    for key, x in (("view", b.view), ("action", b.action), ("age", b.age)):
        x = np.asarray(x, dtype=np.int64)
        for pos, col in (("first", x[:, first]), ("last", x[:, last]), ("all", x.ravel())):
            got = getattr(f, key)[pos]
            assert got["min"] == round(col.min() / 1e6, 4) and got["max"] == round(col.max() / 1e6, 4)
            assert got["mean"] == round(col.sum() / col.size / 1e6, 4)
            span = int(col.max() - col.min())
            width = 1 << max(0, (span // (1 << 18)).bit_length())   # the bin width for that span, or less
            for q in (50, 99):
                err = np.percentile(col, q) / 1e6 - got[f"p{q}"]
                assert -1e-4 <= err < width / 1e6 + 1e-4, (key, pos, q, err)
    for name_, x in b.stages.items():
        x = np.broadcast_to(x, b.view.shape)
        assert f.stages[name_]["all"] == round(int(x.sum()) / x.size / 1e6, 4)
        assert f.stages[name_]["first"] == round(int(x[:, first].sum()) / len(x) / 1e6, 4)


def test_known_bounds_equal_the_direct_ones_and_can_fail():
    rng = np.random.default_rng(3)
    offsets = np.sort(rng.integers(0, 10_000_000, (2, 129)), axis=1)
    cls = rng.integers(0, 2, 500)
    rows = rng.integers(1_000_000, 9_000_000, 500)
    x = rows[:, None] + offsets[cls] - offsets[cls, :1]
    assert _known(x, (cls, offsets)) == (int(x.min()), int(x.max()), int(x.sum()))
    wrong = offsets.copy()
    wrong[0, 5] += 1_000_000_000      # negative control: offsets that are not x's
    assert _known(x, (cls, wrong)) != (int(x.min()), int(x.max()), int(x.sum()))
    seg = -np.full(500, 7)            # scanout = offsets - the image's start (7 ns after the vsync)
    scan = offsets[cls] + seg[:, None]
    parts = _scanout_rows(scan, (cls, offsets))
    assert sorted((int(c), r.tolist()) for r, c in parts) == sorted(
        (int((cls == c).sum()), (offsets[c] - 7).tolist()) for c in (0, 1))
    scan[3] += 1                      # one refresh whose image starts elsewhere: no shortcut
    assert _scanout_rows(scan, (cls, offsets)) is None


@pytest.mark.parametrize("span", [10_000, 16_000_000, 64_000_000])
def test_series_sparse_counts_equal_dense(span):
    """Few values over a wide histogram (counted bin by bin) give the same series as many."""
    rng = np.random.default_rng(span)
    x = rng.integers(5_000_000, 5_000_000 + span, 30_000)
    dense, sparse = Series(), Series()
    dense.add(x)
    for c in np.array_split(x, 3000):              # 10 values a chunk: the sparse path
        sparse.add(c)
    assert (sparse.shift, sparse.base, sparse.n, sparse.total) == (dense.shift, dense.base, dense.n, dense.total)
    assert np.array_equal(sparse.counts, dense.counts)
    rep = Series()
    rep.add(x[:10], repeat=7)
    ref = Series()
    ref.add(np.repeat(x[:10], 7))
    assert np.array_equal(rep.counts, ref.counts) and rep.total == ref.total
