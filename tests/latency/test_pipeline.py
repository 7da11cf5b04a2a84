"""The model's exact event log for frame 3 of some strategies (times in ms from the article's
diagrams: frame 3 starts at vsync 3 = 48 ms), the hand-off queue, and driver buffering."""

from __future__ import annotations

import numpy as np
import pytest
import simpy

from latency import load_pipeline, simulate
from latency.channel import Channel

MS = 1_000_000


@pytest.mark.parametrize("name, expected", [
    ("vsync", dict(input_start=48, input_end=49, sim_start=49, sim_end=50, render_start=50, render_end=51,
                   gpu_start=51, gpu_end=52, present=64, view_measured=48, action_measured=48)),
    # CPU1:ISSSSSSSS-------|  CPU2: |RRRRRRRRR-------|  GPU: ||GGGGGGGGGG------|  VID: |||VVVV
    ("two-cpu", dict(input_start=48, sim_end=57, render_start=64, render_end=73, gpu_start=80, gpu_end=90, present=96)),
    # GPU2: | GGGGGGGGGGGGGGGGGGGGGGGG  (frame 3 is odd: the second GPU)
    ("afr", dict(render_start=64, render_end=73, gpu=1, gpu_start=65, gpu_end=89, present=96)),
    # CPU2: |RRRRRRRRRR------|I   GPU: ||-GGGGGGGGGG-----|: the view is sampled when the GPU is kicked off
    ("tiler-view-bypass", dict(render_start=64, render_end=74, ginput_start=80, gpu_start=81, gpu_end=91,
                               present=96, view_measured=80, action_measured=48)),
    # CPU1:SSSSSSSSS------I|: 5 ms of busy-waiting; the simulation used the previous frame's late input
    ("late-frame-scheduling", dict(sim_start=48, sim_end=57, late_start=62, busy_wait=5, render_start=64,
                                   gpu_start=65, present=80, view_measured=62, action_measured=46)),
])
def test_exact_event_log_of_frame_3(name, expected):
    f = simulate(load_pipeline(name, frames=10)).frames[3]
    got = {k: getattr(f, k) if k == "gpu" else getattr(f, k) / MS for k in expected}
    assert got == expected


def test_late_warp_log():
    log = simulate(load_pipeline("timewarp", frames=10))
    w = log.warps[3]
    # CPU2: ...----IR|: refresh 4 (64 ms) is warped from a sample at 62 ms, showing frame 2
    assert (w.refresh, w.read / MS, w.end / MS, w.deadline / MS, w.frame, w.on_time) == (4, 62, 63, 64, 2, True)


def test_continuous_warp_has_a_warp_per_band():
    log = simulate(load_pipeline("continuous-warp", frames=10))
    ref = [w for w in log.warps if w.refresh == 5]
    assert [w.band for w in ref] == list(range(16))
    # each band's deadline is the scanout of its first line: band b starts at line ceil(b * 1080 / 16)
    # of a 16 ms scan (62.5 Hz, no vblank), e.g. line 68 at 81.0074 ms
    first_lines = [-(-b * 1080 // 16) for b in range(16)]
    assert [w.deadline for w in ref] == [80 * MS + line * 16 * MS // 1080 for line in first_lines]
    assert all(w.deadline - w.read == MS for w in ref)


def test_each_buffered_frame_adds_a_gpu_frame_of_latency(run_budget):
    # GPU-bound (20 ms a frame, started at a vsync: one frame every 32 ms): a deeper driver
    # queue lets the CPU sample further ahead of the GPU, one GPU frame per queued frame
    tops = []
    for depth in (1, 2, 3):
        b = run_budget("pipelined", sets=["gpu.draw_ms=20", f"gpu.buffered_frames={depth}", "run.warmup_frames=40"], frames=100)
        tops.append(b.summary(b.view)["first"]["mean"])
        assert b.frames_repeated == pytest.approx(50, abs=2)      # half the refreshes repeat
    assert tops[1] - tops[0] == pytest.approx(32, abs=0.5)
    assert tops[2] - tops[1] == pytest.approx(32, abs=0.5)


def test_channel_waits_only_when_it_must():
    env = simpy.Environment()
    ch = Channel(env, capacity=1)
    log = []

    def producer():
        for i in range(3):
            while not ch.try_put(i):
                yield ch.wait_space()
            log.append(("put", i, env.now))

    def consumer():
        yield env.timeout(5)
        for _ in range(3):
            item = ch.try_get()
            while item is None:
                yield ch.wait_item()
                item = ch.try_get()
            log.append(("got", item, env.now))
            yield env.timeout(5)

    env.process(producer())
    env.process(consumer())
    env.run()
    assert log == [("put", 0, 0), ("got", 0, 5), ("put", 1, 5), ("got", 1, 10), ("put", 2, 10), ("got", 2, 15)]


# -- the daemon's own pacer on simpy's clock (warp.pacer = "adaptive") --------------------------

from latency.config import LatencyConfigError  # noqa: E402
from latency.pipeline import Model  # noqa: E402
from warp.pacing import band_pacer, frame_pacer  # noqa: E402

_ADAPTIVE = ['warp.pacer="adaptive"']
_PERIOD_75 = 1e9 / 75


@pytest.mark.parametrize("warp_ms, lead_ms", [
    (0.5, 0.10 * _PERIOD_75 / MS + 1),     # cheaper than the 10 % floor: comp_time = 10 % of the period
    (2.0, 1.2 * 2.0 + 1),                  # m2p's rule: 1.2 x the longest recent warp, + the 1 ms margin
    (3.0, 1.2 * 3.0 + 1),
    (3.5, 1.2 * 3.5 + 1),                  # 4.2 ms needed: past Monado's 30 % (4 ms), which bounds only
                                           # the growth after misses; a measured need is followed
                                           # up to the period less the margin (docs/warpd.md)
])
def test_adaptive_lead_is_the_pacers_closed_form(warp_ms, lead_ms):
    """With a fixed warp time W at 75 Hz every warp wakes max(10 %, min(30 %, 1.2 W)) of the
    period + 1 ms before its vsync (warp.pacing.CompositorPacer's rules, worked by hand)."""
    log = simulate(load_pipeline("warpd", sets=[*_ADAPTIVE, f"warp.duration_ms={warp_ms}"], frames=100))
    leads = {round((w.deadline - w.start) / MS, 3) for w in log.warps}
    assert leads == {round(lead_ms, 3)}
    assert all(w.on_time for w in log.warps)


def test_adaptive_late_warp_follows_the_pacers_rules():
    """Warp times from 0.3 to 7 ms (some miss their vsync): each warp's lead (its deadline - its
    start, the model running the daemon's own loop, warp.refresh.RefreshLoop) covers 1.2 x the
    longest of the previous 60 warps + the 1 ms margin, and a miss raises the next lead by
    Monado's 4 % of the period (within its 30 %) unless the need already covers it."""
    cfg = load_pipeline("warpd", sets=[*_ADAPTIVE, 'warp.duration_ms={dist = "lognormal", median_ms = 1.0, sigma = 0.8}'], frames=600)
    model = Model(cfg)
    ws = model.run().warps
    period = model.clock.period_ns
    cap = period - MS                                          # the need's cap: the period less the margin
    dur = [w.end - w.start for w in ws]
    lead = [w.deadline - w.start for w in ws]
    learned = [w.frame >= 0 for w in ws]
    for i in range(1, len(ws)):
        if ws[i].start > ws[i - 1].end:                       # woken, not started late at once
            hist = [d for d, l in zip(dur[max(0, i - 200):i], learned[max(0, i - 200):i]) if l][-60:]
            need = round(1.2 * max(hist)) if hist else 0
            if need > round(0.30 * period):                   # past 30 %: the median's need
                need = max(round(0.30 * period), round(1.2 * float(np.median(hist))))
            need = min(cap, need)
            assert lead[i] - MS >= need - 1, i
            if not ws[i - 1].on_time:
                assert lead[i] >= min(lead[i - 1] + round(0.04 * period), max(lead[i - 1], 0.30 * period + MS)) - 1, i
    assert any(not w.on_time for w in ws)                      # the case covers misses
    assert len(set(lead)) > 10                                 # and a lead that moves


def test_adaptive_continuous_warp_paces_each_band_on_one_thread():
    """Continuous: each band wakes the band pacer's lead before its scanout (or at once, when the
    previous band ran late), the bands of a refresh run one after another, and a refresh starts
    no earlier than the frame pacer's wake-up."""
    cfg = load_pipeline("warpd", sets=[*_ADAPTIVE, 'warp.mode="continuous"', "warp.bands=8",
                                       'warp.duration_ms={dist = "uniform", low_ms = 0.2, high_ms = 0.6}'], frames=200)
    model = Model(cfg)
    log = model.run()
    bp = band_pacer(model.clock.period_ns, 8, cfg.timing.delay_ns)
    assert bp.min_comp_ns == round(0.10 * model.clock.period_ns / 8)
    ws = log.warps
    assert all(b.start >= a.end for a, b in zip(ws, ws[1:]))            # one thread, in turn
    assert [w.band for w in ws[:16]] == list(range(8)) * 2
    lead = [w.deadline - w.start for w in ws]
    assert min(lead) > 0 and max(lead) <= 0.75 * model.clock.period_ns / 8 + bp.margin_ns
    b = measure_view(cfg, log)
    fixed = measure_view(load_pipeline("warpd", sets=['warp.pacer="fixed"', "warp.lead_ms=2.333", 'warp.mode="continuous"', "warp.bands=8"], frames=200))
    assert b < fixed           # racing the beam band by band with a sub-ms lead beats one warp's 2.33 ms


def measure_view(cfg, log=None) -> float:
    from latency.metrics import measure
    return float(measure(cfg, log if log is not None else simulate(cfg)).view.mean())


def test_pacer_key_is_checked():
    with pytest.raises(LatencyConfigError, match="warp.pacer"):
        load_pipeline("warpd", sets=['warp.pacer="sometimes"'])


def test_fixed_pacer_is_the_default_and_keeps_the_lead():
    cfg = load_pipeline("timewarp", frames=10)
    assert cfg.warp.pacer == "fixed"
    assert {w.deadline - w.start for w in simulate(cfg).warps} == {cfg.warp.lead_ns}


# -- the model fed by any daemon run (warp.duration_ms.csv=RUN.csv) -------------------------------

def _warpd_run_csv(path, idle: int, client_ms: list[float]) -> None:
    """A warpd run's per-refresh CSV, written by the daemon's own record ring: ``idle`` clear-only
    refreshes (0.35 ms, no client frame), then client-frame warps of ``client_ms``."""
    from warp.daemon.records import RecordRing

    ring = RecordRing(1024)
    for k in range(idle):
        ring.add({"refresh": k, "shown": 4, "warped": -1, "frame": -1, "warp_work": 350_000, "miss_cause": -1}, np.zeros(33, np.int64))
    for k, ms in enumerate(client_ms):
        ring.add({"refresh": idle + k, "shown": 0, "warped": k + 1, "frame": k + 1, "warp_work": int(ms * MS), "miss_cause": -1}, np.zeros(33, np.int64))
    path.write_text(ring.csv_text())


def test_a_daemon_runs_csv_gives_the_models_warp_times(tmp_path, cli):
    """``--set warp.duration_ms.csv=RUN.csv`` takes the warp_work of the refreshes that warped a
    client frame; the idle clears are left out (with them, negative control, the shortest warp
    time would be the 0.35 ms clear)."""
    run = tmp_path / "run.csv"
    _warpd_run_csv(run, 72, [2.0, 3.0, 4.0] * 10)
    cfg = load_pipeline("warpd", sets=[f"warp.duration_ms.csv={run}"])
    assert sorted(set(cfg.warp.duration.values_ns)) == [2 * MS, 3 * MS, 4 * MS] and len(cfg.warp.duration.values_ns) == 30
    from warp.daemon.records import read_csv

    raw = read_csv(run)["warp_work"]                                    # what the file holds: the clears too
    assert len(raw) == 102 and raw.min() == 350_000
    rc, out, err = cli("budget", "configs/pipelines/warpd.toml", "--frames", "200", "--set", f"warp.duration_ms.csv={run}")
    assert rc == 0, err
    idle_only = tmp_path / "idle.csv"
    _warpd_run_csv(idle_only, 10, [])
    rc, out, err = cli("budget", "configs/pipelines/warpd.toml", "--set", f"warp.duration_ms.csv={idle_only}")
    assert rc == 2 and err.startswith("error: ") and "all idle" in err and "Traceback" not in err


def test_the_shipped_warp_times_have_no_idle_clears():
    from pathlib import Path

    rows = (Path(__file__).resolve().parents[2] / "configs" / "pipelines" / "warpd-warp-times.csv").read_text().split()[1:]
    ms = np.array([float(x) for x in rows])
    assert len(ms) == 2928 and ms.min() > 1.0        # the run's clears took 0.24-0.6 ms
