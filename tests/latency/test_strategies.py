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
        for pos in ("top", "middle", "bottom"):
            assert top - TOL <= v[pos]["mean"] <= bottom + TOL, (pos, v[pos])
    else:
        assert v["top"]["mean"] == pytest.approx(top, abs=TOL)
        assert v["bottom"]["mean"] == pytest.approx(bottom, abs=TOL)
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
    assert v["top"]["mean"] == pytest.approx(view_top, abs=TOL)
    assert a["top"]["mean"] == pytest.approx(action_top, abs=TOL)
    assert a["bottom"]["mean"] == pytest.approx(action_top + 16, abs=TOL)


def test_late_frame_scheduling_reports_its_busy_wait(run_budget):
    b = run_budget("carmack/late-frame-scheduling")
    # S (9 ms) ends 9 ms into the frame; the view input is sampled 2 ms before the 16 ms boundary
    assert b.busy_wait_ns / 1e6 == pytest.approx(5.0, abs=0.01)
