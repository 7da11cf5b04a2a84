"""The article's twelve diagrams, reproduced from the model's event log (one table-driven test)."""

from __future__ import annotations

import pytest

TOL = 0.5

# file, the article's top and bottom scanline view latency (ms), and for the diagrams whose
# range is about every scanline (tear bands, warp bands) the lowest and highest scanline figure.
ARTICLE = [
    ("vsync", 16, 32, None, None),
    ("unsynchronized", 5, 8, 5, 10),
    ("pipelined", 32, 48, None, None),
    ("two-cpu", 48, 64, None, None),
    ("minimal-gpu-buffering", 32, 48, None, None),
    ("afr", 48, 64, None, None),
    ("late-frame-scheduling", 18, 34, None, None),
    ("view-bypass", 16, 32, None, None),
    ("tiler-view-bypass", 16, 32, None, None),
    ("late-input-view-bypass", 12, 28, None, None),
    ("timewarp", 2, 18, None, None),
    ("continuous-warp", 2, 3, 1, 4),
]


@pytest.mark.parametrize("name, top, bottom, lowest, highest", ARTICLE, ids=[r[0] for r in ARTICLE])
def test_article_range(run_budget, name, top, bottom, lowest, highest):
    b = run_budget(f"carmack/{name}")
    v = b.summary(b.view)
    if name == "unsynchronized":
        # tear bands: every scanline's mean lies in the article's 5 – 8 range; the lowest is
        # ~5 and none exceeds 10 (the article's "lowest scanline latency ≈ 5, highest ≤ 10")
        for pos in ("first", "middle", "last"):
            assert top - TOL <= v[pos]["mean"] <= bottom + TOL, (pos, v[pos])
    else:
        assert v["first"]["mean"] == pytest.approx(top, abs=TOL)
        assert v["last"]["mean"] == pytest.approx(bottom, abs=TOL)
    if lowest is not None:
        assert v["all"]["min"] == pytest.approx(lowest, abs=TOL)
        assert v["all"]["max"] <= highest + TOL


@pytest.mark.parametrize("name, view_top, action_top", [
    ("timewarp", 2, 32),          # the article: actions still take 32 – 48 ms
    ("view-bypass", 16, 32),
    ("tiler-view-bypass", 16, 48),
    ("vsync", 16, 16),
])
def test_warp_and_bypass_cut_view_latency_only(run_budget, name, view_top, action_top):
    b = run_budget(f"carmack/{name}")
    v, a = b.summary(b.view), b.summary(b.action)
    assert v["first"]["mean"] == pytest.approx(view_top, abs=TOL)
    assert a["first"]["mean"] == pytest.approx(action_top, abs=TOL)
    assert a["last"]["mean"] == pytest.approx(action_top + 16, abs=TOL)


def test_late_frame_scheduling_reports_its_busy_wait(run_budget):
    b = run_budget("carmack/late-frame-scheduling")
    # S (9 ms) ends 9 ms into the frame; the view input is sampled 2 ms before the 16 ms boundary
    assert b.busy_wait_ns / 1e6 == pytest.approx(5.0, abs=0.01)


# The model's own regression pins: the figures this deterministic model gives for each shipped
# strategy with its own seed (ms, as budget --json rounds them). They were read off the model, so
# they are no evidence of being right -- the article comparison above is the independent check --
# but any change to the model's figures, a 0.4 ms regression included, fails here and must be
# explained. Per strategy: view latency (first, middle, last scanline mean), view (lowest,
# highest scanline), action latency and content age (first, middle, last mean).
PINNED = {
    "vsync": ((16.0, 24.0, 31.9852), (16.0, 31.9852), (16.0, 24.0, 31.9852), (15.0, 23.0, 30.9852)),
    "unsynchronized": ((7.0, 7.0, 7.9852), (5.0, 9.9926), (7.0, 7.0, 7.9852), (6.0, 6.0, 6.9852)),
    "pipelined": ((32.0, 40.0, 47.9852), (32.0, 47.9852), (32.0, 40.0, 47.9852), (31.0, 39.0, 46.9852)),
    "two-cpu": ((48.0, 56.0, 63.9852), (48.0, 63.9852), (48.0, 56.0, 63.9852), (47.0, 55.0, 62.9852)),
    "minimal-gpu-buffering": ((32.0, 40.0, 47.9852), (32.0, 47.9852), (32.0, 40.0, 47.9852), (31.0, 39.0, 46.9852)),
    "afr": ((48.0, 56.0, 63.9852), (48.0, 63.9852), (48.0, 56.0, 63.9852), (47.0, 55.0, 62.9852)),
    "late-frame-scheduling": ((18.0, 26.0, 33.9852), (18.0, 33.9852), (34.0, 42.0, 49.9852), (32.0, 40.0, 47.9852)),
    "view-bypass": ((16.0, 24.0, 31.9852), (16.0, 31.9852), (32.0, 40.0, 47.9852), (31.0, 39.0, 46.9852)),
    "tiler-view-bypass": ((16.0, 24.0, 31.9852), (16.0, 31.9852), (48.0, 56.0, 63.9852), (47.0, 55.0, 62.9852)),
    "late-input-view-bypass": ((12.0, 20.0, 27.9852), (12.0, 27.9852), (32.0, 40.0, 47.9852), (31.0, 39.0, 46.9852)),
    "timewarp": ((2.0, 10.0, 17.9852), (2.0, 17.9852), (32.0, 40.0, 47.9852), (31.0, 39.0, 46.9852)),
    # bottom 3.0685 before warp.pacing.band_edges (ceil) moved the last band's start one line
    "continuous-warp": ((1.9963, 1.9956, 3.0517), (1.0026, 4.0491), (33.0716, 41.0716, 33.0529), (31.0, 39.0, 30.9852)),
}
PIN_ABS = 1e-4      # budget --json rounds to 0.1 us


@pytest.mark.parametrize("name", list(PINNED))
def test_pinned_figures(run_budget, name):
    view, extremes, action, age = PINNED[name]
    b = run_budget(f"carmack/{name}")

    def three(x):
        s = b.summary(x)
        return tuple(s[p]["mean"] for p in ("first", "middle", "last"))

    v = b.summary(b.view)
    assert three(b.view) == pytest.approx(view, abs=PIN_ABS)
    assert (v["all"]["min"], v["all"]["max"]) == pytest.approx(extremes, abs=PIN_ABS)
    assert three(b.action) == pytest.approx(action, abs=PIN_ABS)
    assert three(b.age) == pytest.approx(age, abs=PIN_ABS)


def test_pins_catch_a_small_regression(run_budget):
    """Negative control: 0.4 ms on one figure, within the article tolerance, fails the pin."""
    view = PINNED["vsync"][0]
    assert view[0] + 0.4 == pytest.approx(view[0], abs=TOL)
    assert view[0] + 0.4 != pytest.approx(view[0], abs=PIN_ABS)
