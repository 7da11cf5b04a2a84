"""What a missed warp shows, one rule for the model and the daemon (warp.panel): a warp done after
its vsync is on screen from the first later vsync it was complete by, and the pose-to-photon of
that refresh counts from its own pose sample. Checked analytically on hand-made warps, through the
model's ``latency.shown.Showing`` and the daemon's ``warp.panel.Panel`` alike; the rule the model
had before (only warps that made their own deadline are ever shown) is the negative control."""

from __future__ import annotations

import numpy as np
import pytest

from latency.config import load_pipeline
from latency.records import EventLog, FrameRecord, WarpRecord
from latency.shown import Showing, scan_positions
from warp.pacing import VsyncClock
from warp.panel import NEW, REPEAT, REWARP, SAMPLED_LINES, Image, Panel, newest_done

MS = 1_000_000


def _scenario(clock: VsyncClock, late_ms: float):
    """Warps of refreshes 1, 2, 3, 5, 6 (4 skipped: the loop went on to 5 after the late 3), each
    starting 3 ms before its vsync and taking 2 ms, except refresh 3's, which ends ``late_ms``
    after its vsync. The pose sample is read at the warp's start, measured 0.25 ms before."""
    warps = []
    for n in (1, 2, 3, 5, 6):
        v = clock.time(n)
        start = v - 3 * MS
        end = v + int(late_ms * MS) if n == 3 else start + 2 * MS
        warps.append(WarpRecord(n, 0, start, start - MS // 4, start, end, v, 0, end <= v))
    return warps


def _expected(clock: VsyncClock, late_ms: float) -> dict[int, int]:
    """Refresh -> index of the warp on screen, by the rule, worked by hand."""
    shows_late_at_4 = clock.time(3) + late_ms * MS <= clock.time(4)
    return {1: 0, 2: 1, 3: 1, 4: 2 if shows_late_at_4 else 1, 5: 3, 6: 4}


def _old_rule(warps: list[WarpRecord], n: int) -> int:
    """The model's rule before: the newest warp of a refresh up to ``n`` that made its deadline."""
    return max(i for i, w in enumerate(warps) if w.refresh <= n and w.on_time)


def _check(shown: dict[int, int], clock: VsyncClock, late_ms: float) -> None:
    assert shown == _expected(clock, late_ms)


@pytest.mark.parametrize("late_ms", [2.0, 20.0])    # done before the next vsync; after it (13.3 ms)
def test_model_shows_a_late_warp_from_the_next_vsync(late_ms):
    cfg = load_pipeline("warpd", frames=10)
    clock = VsyncClock(cfg.display.refresh_hz)
    warps = _scenario(clock, late_ms)
    log = EventLog(frames=[FrameRecord(0)], warps=warps)
    pos = scan_positions(cfg)
    sh = Showing(cfg, log).refreshes(1, 6, pos)
    shown = {n: int(sh.warp[n - 1, 0]) for n in range(1, 7)}
    _check(shown, clock, late_ms)
    # its pose-to-photon counts from its own pose sample, at this refresh's photons (closed form)
    for n, i in shown.items():
        photon = cfg.timing.photon_ns(clock.time(n), clock.time(n + 1), pos)
        np.testing.assert_array_equal(sh.photon[n - 1] - sh.measured[n - 1], photon - warps[i].measured)
        assert np.all(photon - warps[i].measured > 0)
    # the late warp of refresh 3 is still a miss of refresh 3 (and 4 had no warp at all)
    assert Showing(cfg, log).missed(1, 6) == 2
    # negative control: the old rule fails the same check when the late image was complete by 4
    old = {n: _old_rule(warps, n) for n in range(1, 7)}
    if late_ms < 13:
        with pytest.raises(AssertionError):
            _check(old, clock, late_ms)


def _which(images: list[Image], img: Image) -> int:
    return next(i for i, im in enumerate(images) if im is img)


class _OnTimeOnlyPanel(Panel):
    """The negative control: a panel that never puts a late image on screen."""

    def _advance(self, t_ns: int) -> None:
        self.pending = []


def _panel_rows(panel: Panel, clock: VsyncClock, warps: list[WarpRecord]):
    images, rows = [], []
    for w in warps:
        img = Image(NEW, 7, np.full(SAMPLED_LINES, w.measured, np.int64), w.end)
        images.append(img)
        late = None if w.on_time else np.ones(SAMPLED_LINES, bool)
        rows += panel.refresh(w.refresh, clock, img, late, 1 if late is not None else -1)
    return images, rows


@pytest.mark.parametrize("late_ms", [2.0, 20.0])
def test_the_daemons_panel_shows_what_the_model_shows(late_ms):
    """The daemon's Panel fed the same warps (as a refresh loop reports them) gives the same image
    at every vsync, the late one as a repeat row at 4, and the same pose samples."""
    cfg = load_pipeline("warpd", frames=10)
    clock = VsyncClock(cfg.display.refresh_hz)
    warps = _scenario(clock, late_ms)
    images, rows = _panel_rows(Panel(), clock, warps)
    assert [r[0] for r in rows] == [1, 2, 3, 4, 5, 6]      # every vsync accounted for
    shown = {n: _which(images, img) for n, _, img, _, _ in rows}
    _check(shown, clock, late_ms)
    kinds = {n: code for n, code, _, _, _ in rows}
    assert kinds == {1: NEW, 2: REWARP, 3: REPEAT, 4: REPEAT, 5: REWARP, 6: REWARP}
    for n, _, img, samples, _ in rows:
        assert np.all(samples == warps[_which(images, img)].measured)
    if late_ms < 13:          # negative control: a panel that never shows a late image fails it
        images, rows = _panel_rows(_OnTimeOnlyPanel(), clock, warps)
        with pytest.raises(AssertionError):
            _check({n: _which(images, img) for n, _, img, _, _ in rows}, clock, late_ms)


def test_the_rule_picks_the_newest_complete_image():
    # produced in order 0, 1, 2; 1 done after 2 (it overlapped): at 25 the newest complete is 2
    done = [10, 30, 20, -1]
    assert newest_done(done, [5, 10, 19, 20, 25, 30, 99]).tolist() == [-1, 0, 0, 2, 2, 2, 2]
