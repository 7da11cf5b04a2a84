"""The warp processes skip their timeout when no event is due before the warp (latency/pipeline.py):
the log is the same as when they always wait, with fewer events."""

import dataclasses

import pytest

from latency.config import load_pipeline
from latency.pipeline import Model


def _run(cfg, always_wait: bool):
    m = Model(cfg)
    if always_wait:       # the processes read env.peek when they start: make every warp wait
        m.env.peek = lambda: -1
    log = m.run()
    return log, next(m.env._eid)


@pytest.mark.parametrize("name, headset, sets", [
    ("carmack/continuous-warp", None, []),
    ("carmack/continuous-warp", "cv1", ["warp.bands=16"]),
    ("timewarp", "cv1", ["display.refresh_hz=90"]),
    ("carmack/continuous-warp", "dk2", ["gpu.draw_ms=30"]),     # a GPU-bound run: frames re-warped
])
def test_skipping_a_wait_changes_nothing_but_the_event_count(name, headset, sets):
    cfg = load_pipeline(name, headset=headset, sets=sets, frames=400)
    fast, events = _run(cfg, always_wait=False)
    slow, events_waiting = _run(cfg, always_wait=True)
    assert [dataclasses.astuple(w) for w in fast.warps] == [dataclasses.astuple(w) for w in slow.warps]
    assert [dataclasses.astuple(f) for f in fast.frames] == [dataclasses.astuple(f) for f in slow.frames]
    assert len(fast.warps) > 400
    if cfg.warp.mode == "continuous":      # most bands have nothing due before them
        assert events < 0.5 * events_waiting, (events, events_waiting)
    else:
        assert events <= events_waiting



def test_a_warp_that_skipped_past_due_events_would_log_otherwise():
    """Negative control: a warp that skips its wait when an event is due up to 2 ms before it
    (as if it were not due yet) misses frames that finish in between, and the log shows it."""
    cfg = load_pipeline("carmack/continuous-warp", frames=200)
    m = Model(cfg)
    real = m.env.peek
    m.env.peek = lambda: real() + 2_000_000
    wrong = m.run()
    right, _ = _run(cfg, always_wait=True)
    assert [w.frame for w in wrong.warps] != [w.frame for w in right.warps]
