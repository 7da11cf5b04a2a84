"""The compositor pacer (warp.pacing.CompositorPacer) under a fake clock: Monado's defaults,
adaptation after misses and to measured work, bounds, never the same vsync twice."""

from fractions import Fraction

import numpy as np
import pytest

from warp.pacing import CompositorPacer, VsyncClock, client_frame

HZ = Fraction(75)
PERIOD = 1e9 / 75


def _pacer(**kw):
    return CompositorPacer(PERIOD, **kw), VsyncClock(HZ, phase_ns=1_000_000)


def test_defaults_are_monados():
    p, clock = _pacer()
    assert p.present_to_display_ns == 4_000_000 and p.margin_ns == 1_000_000
    assert p.comp_time_ns == round(0.10 * PERIOD)
    pred = p.predict(0, clock)
    assert pred.desired_present_ns == clock.next(p.lead_ns)  # the first vsync it can still wake for
    assert pred.wake_up_ns == pred.desired_present_ns - round(0.10 * PERIOD) - 1_000_000
    assert pred.predicted_display_ns == pred.desired_present_ns + 4_000_000
    assert pred.period_ns == round(PERIOD)


def test_wake_is_never_in_the_past_and_vsyncs_advance():
    p, clock = _pacer()
    now = 0
    last = -1
    for _ in range(200):
        pred = p.predict(now, clock)
        assert pred.wake_up_ns >= now
        assert pred.desired_present_ns > last
        last = pred.desired_present_ns
        now = pred.desired_present_ns - 1  # asking again just before that vsync gives the next one
        p.info(pred.frame_id, pred.desired_present_ns, pred.wake_up_ns + 100_000, 100_000)


@pytest.mark.parametrize("misses, expect_fraction", [(0, 0.10), (1, 0.14), (3, 0.22), (10, 0.30)])
def test_a_miss_adds_four_percent_up_to_thirty(misses, expect_fraction):
    p, clock = _pacer(relax_fraction=0.0)
    for _ in range(misses):
        pred = p.predict(0, clock)
        p.info(pred.frame_id, pred.desired_present_ns, pred.desired_present_ns + 1, 1)
    assert p.comp_time_ns == pytest.approx(expect_fraction * PERIOD, abs=2)
    assert p.missed == misses


def test_measured_work_is_covered_before_it_misses():
    p, clock = _pacer()
    p.observe_work(int(0.2 * PERIOD))
    assert p.comp_time_ns == pytest.approx(0.2 * PERIOD * 1.2, abs=2)
    q, _ = _pacer()
    q.observe_work(int(0.3 * PERIOD))           # past Monado's 30 %: the measured need is followed
    assert q.comp_time_ns == pytest.approx(0.3 * PERIOD * 1.2, abs=2)
    q.observe_work(int(0.9 * PERIOD))
    q.observe_work(int(0.9 * PERIOD))           # typically more than fits: the period less the margin
    assert q.comp_time_ns == int(PERIOD) - 1_000_000



def test_past_thirty_percent_the_budget_follows_the_median_not_one_slow_warp():
    """Warps of 2 ms with one of 12 ms (a preemption on a shared CPU): the budget stays at
    Monado's 30 %, 1.2 x 12 ms would be 14.4 ms, the whole period. Warps of 5 ms typically
    (38 % of the period) take it to 1.2 x 5 ms."""
    p, _ = _pacer()
    for w in [2_000_000] * 59 + [12_000_000]:
        p.observe_work(w)
    assert p.comp_time_ns == round(0.30 * PERIOD)
    q, _ = _pacer()
    for w in [5_000_000] * 59 + [12_000_000]:
        q.observe_work(w)
    assert q.comp_time_ns == pytest.approx(1.2 * 5_000_000, abs=2)


def test_idle_refreshes_do_not_erase_what_client_warps_cost():
    """A client's 3 ms warps, then 300 idle refreshes (0.35 ms clears, not learned): the budget
    still covers 1.2 x 3 ms when the next client frame comes. Learning the clears (the old way,
    negative control) relaxes it to the 10 % floor, under the 3 ms the next frame needs."""
    def run(learn_idle: bool) -> int:
        p, clock = _pacer()
        now = 0
        for k in range(360):
            idle = k >= 60
            pred = p.predict(now, clock)
            work = 350_000 if idle else 3_000_000
            p.info(pred.frame_id, pred.desired_present_ns, pred.wake_up_ns + work, work, learn_work=learn_idle or not idle)
            now = pred.desired_present_ns
        return p.comp_time_ns

    assert run(False) == pytest.approx(1.2 * 3_000_000, abs=2)
    assert run(True) == round(0.10 * PERIOD) < 3_000_000


def test_feasibility_says_when_the_warp_cannot_fit():
    from warp.pacing import feasibility

    ok = feasibility([2_000_000] * 100, 1_000_000, PERIOD)
    assert ok.feasible and ok.fit_scale == 1.0
    # the README's 960 x 1080 on llvmpipe: 38.51 ms a refresh's warp at 75 Hz
    bad = feasibility([38_510_000] * 99 + [40_000_000], 1_000_000, PERIOD)
    assert not bad.feasible and bad.work_p99_ns >= 38_510_000
    assert bad.fit_scale == pytest.approx((PERIOD - 1_000_000) / bad.work_p99_ns)
    # a p99 is a p99: one slow warp in a hundred does not make it infeasible, two do
    assert feasibility([2_000_000] * 99 + [20_000_000], 1_000_000, PERIOD).feasible
    assert not feasibility([2_000_000] * 97 + [20_000_000] * 3, 1_000_000, PERIOD).feasible


def test_relaxes_back_when_early():
    p, clock = _pacer()
    for _ in range(5):
        pred = p.predict(0, clock)
        p.info(pred.frame_id, pred.desired_present_ns, pred.desired_present_ns + 1, 1)
    high = p.comp_time_ns
    now = 0
    for _ in range(500):
        pred = p.predict(now, clock)
        p.info(pred.frame_id, pred.desired_present_ns, pred.wake_up_ns + 10_000, 10_000)  # done at once
        now = pred.desired_present_ns
    assert p.comp_time_ns < high and p.comp_time_ns == round(0.10 * PERIOD)


def test_info_reports_margin():
    p, clock = _pacer()
    pred = p.predict(0, clock)
    info = p.info(pred.frame_id, pred.desired_present_ns, pred.desired_present_ns - 250_000, 1_000)
    assert info.present_margin_ns == 250_000 and not info.missed


@pytest.mark.parametrize("kw", [dict(comp_fraction=0.0), dict(comp_fraction=0.5, max_fraction=0.3), dict(margin_ns=-1)])
def test_bad_settings(kw):
    with pytest.raises(ValueError):
        CompositorPacer(PERIOD, **kw)


@pytest.mark.parametrize("now, app_ms, last, expect_n", [
    (0, 0.0, -1, 1),        # vsync 1 (1 + 13.33 ms) minus 2.33 + 1 ms lead is still ahead
    (0, 12.0, -1, 2),       # a 12 ms client cannot make vsync 1 any more
    (0, 0.0, 4, 5),         # never a refresh it was already given
    (10_500_000, 0.0, -1, 1),  # 14.33 - 3.33 = 11.0 ms: still in time
    (11_500_000, 0.0, -1, 2),  # too late for vsync 1
])
def test_client_frame_targets_the_first_refresh_it_can_make(now, app_ms, last, expect_n):
    clock = VsyncClock(HZ, phase_ns=1_000_000)
    lead = round(0.10 * PERIOD) + 1_000_000
    n, wake = client_frame(now, clock, lead, int(app_ms * 1e6), 1_000_000, last)
    assert n == expect_n
    assert wake == max(now, clock.time(n) - lead - int(app_ms * 1e6) - 1_000_000)
    assert wake >= now
    # one vsync earlier would not leave the client its time (unless it was given already)
    if n - 1 > last:
        assert clock.time(n - 1) - lead - int(app_ms * 1e6) - 1_000_000 < now


# -- the pacers as the daemon (and the model) build them -----------------------------------------

from warp.pacing import band_calibration_ns, band_pacer, band_refresh, calibrated_work_ns, frame_pacer  # noqa: E402
from warp.pacing import DisplayTiming  # noqa: E402


def test_frame_and_band_pacers():
    f = frame_pacer(PERIOD, 1_550_000)
    assert (f.present_to_display_ns, f.margin_ns, f.min_comp_ns, f.max_comp_ns) == (1_550_000, 1_000_000, round(0.1 * PERIOD), round(0.3 * PERIOD))
    b = band_pacer(PERIOD, 8, 1_550_000)
    slot = PERIOD / 8
    assert (b.margin_ns, b.min_comp_ns, b.max_comp_ns, b.miss_step_ns) == (int(slot // 4), round(0.1 * slot), round(0.75 * slot), round(0.1 * slot))
    assert band_pacer(PERIOD, 2, 0).margin_ns == 1_000_000          # a long slot keeps the 1 ms margin


@pytest.mark.parametrize("times, expect", [
    ([90, 80, 5, 6, 7, 8, 9, 10], 7),        # the first two (compilation, first use) dropped: median of 5..10
    ([1, 1, 4, 2, 3], 3),
])
def test_calibration_is_the_median_after_the_first_two(times, expect):
    assert calibrated_work_ns(times) == int(expect)


def test_calibration_needs_three_warps():
    with pytest.raises(ValueError, match="at least 3"):
        calibrated_work_ns([1, 2])


def test_band_refresh_never_skips_a_refresh():
    """A continuous warp of 8 band warps a refresh on a 75 Hz panel: the last band ends ~2 ms
    before the next vsync. The band pacer's choice (the first band's wake-up) takes every refresh;
    the refresh pacer's own predict (a 2.33 ms lead before the vsync) skips every other one, the
    daemon's behaviour before band_refresh (negative control)."""
    clock = VsyncClock(HZ)
    timing = DisplayTiming(240, 500_000, 1_550_000)

    def run(choose) -> list[int]:
        bp = band_pacer(PERIOD, 8, timing.delay_ns)
        bp.observe_work(band_calibration_ns(3_200_000, 8))
        refresh = frame_pacer(PERIOD, timing.delay_ns)
        now, out = 0, []
        for _ in range(60):
            pred = choose(bp, refresh, now)
            n = clock.index_at_or_after(pred.desired_present_ns)
            out.append(n)
            now = max(now, pred.wake_up_ns)
            for deadline in timing.band_starts_ns(clock.time(n), clock.time(n + 1), 8).tolist():
                now = max(now, bp.deadline(deadline)) + 450_000
                bp.info(pred.frame_id, deadline, now, 450_000)
        return out

    banded = run(lambda bp, refresh, now: band_refresh(bp, now, clock, timing.vblank_ns))
    assert banded == list(range(banded[0], banded[0] + 60))
    by_vsync = run(lambda bp, refresh, now: refresh.predict(now, clock))
    assert by_vsync[-1] - by_vsync[0] >= 2 * 59 - 1


@pytest.mark.parametrize("work_ms", [2.0, 4.0, 8.0])
def test_a_client_is_paced_from_its_wake_up_on_a_fake_clock(work_ms):
    """A client of known work (it wakes at wakeTime, ends its frame ``work_ms`` later, asks for the
    next at once) under the daemon's rules on a fake clock: its wake-to-display settles within
    0.1 ms of work + compositor lead (budget + margin) + its margin + vsync-to-display. Timing it
    from the answer instead (the old estimate, negative control) counts the sleep as work: it
    settles a refresh or more early."""
    from warp.pacing import CLIENT_TIME_SMOOTHING, client_woke_ns

    clock = VsyncClock(HZ, phase_ns=0)
    lead, margin, to_display = round(0.10 * PERIOD) + 1_000_000, 1_000_000, 7_000_000
    work = int(work_ms * 1e6)

    def run(woke_rule) -> float:
        now, app, last, out = 0, 0.0, -1, []
        for k in range(300):
            n, wake = client_frame(now, clock, lead, int(app), margin, last)
            last = n
            end = max(now, wake) + work                    # it sleeps until wake, then works
            took = end - woke_rule(now, wake)
            app = took if k == 0 else (1 - CLIENT_TIME_SMOOTHING) * app + CLIENT_TIME_SMOOTHING * took
            out.append(clock.time(n) + to_display - wake)
            now = end
        return float(np.median(out[-50:])) / 1e6

    want = work_ms + lead / 1e6 + margin / 1e6 + to_display / 1e6
    assert run(client_woke_ns) == pytest.approx(want, abs=0.1)
    assert run(lambda answered, wake: answered) - want > 5.0
