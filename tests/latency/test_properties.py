"""Properties every run must have, whatever the pipeline, headset or seed."""

from __future__ import annotations

import os

import numpy as np
import pytest
from hypothesis import event, given, settings
from hypothesis import strategies as st

from latency.cli import ARTICLE_ORDER
from latency.errors import LatencyError

HEADSETS = [None, "dk1", "dk2", "cv1", "generic-lcd-60", "crt-desktop"]


@pytest.mark.parametrize("headset", HEADSETS)
@pytest.mark.parametrize("name", ARTICLE_ORDER + ("front-buffer",))
def test_no_latency_is_negative_and_stages_add_up(run_budget, name, headset):
    b = run_budget(name, headset=headset, frames=40)
    for arr in (b.view, b.action, b.age):
        assert arr.min() >= 0
    for stage, x in b.stages.items():
        assert x.min() >= 0, stage
    np.testing.assert_array_equal(sum(b.stages.values()), b.view)


@pytest.mark.parametrize("name", ARTICLE_ORDER)
def test_top_to_bottom_scan_never_shows_the_bottom_first(run_budget, name):
    b = run_budget(name, frames=60)
    # same refresh, same source: a lower line is never lit before a higher one
    assert np.all(np.diff(b.photon, axis=1) >= 0)
    same = b.frame[:, 0] == b.frame[:, -1]
    if name in ("carmack/unsynchronized", "carmack/continuous-warp"):
        return    # tear bands and warp bands restart the latency at each band's top
    assert np.all(b.view[same, -1] >= b.view[same, 0])


@pytest.mark.parametrize("direction, lit_first", [
    ("top-to-bottom", 0), ("bottom-to-top", -1), ("left-to-right", 0), ("right-to-left", -1),
])
def test_scan_direction_sets_which_line_is_lit_first(run_budget, direction, lit_first):
    """``first`` is the first line along the scan whatever the direction: the sampled column (image
    order) that is lit first, 16 ms after its sample, and ``last`` the one lit a frame later."""
    b = run_budget("vsync", sets=[f'scanout.direction="{direction}"'], frames=20)
    v = b.summary(b.view)
    assert v["first"]["mean"] == pytest.approx(16.0, abs=0.01)
    assert v["last"]["mean"] > v["first"]["mean"] + 15
    assert v["first"]["mean"] == pytest.approx(b.view[:, lit_first].mean() / 1e6, abs=1e-3)
    assert v["last"]["mean"] == pytest.approx(b.view[:, -1 - lit_first].mean() / 1e6, abs=1e-3)


def test_sequential_eyes_scan_the_second_eye_after_the_first(run_budget):
    both = run_budget("vsync", frames=20)
    seq = run_budget("vsync", sets=['scanout.eyes="sequential"', 'scanout.direction="left-to-right"'], frames=20)
    # the middle line of a sequential panel is the first line of the second eye: half a frame in
    assert seq.summary(seq.view)["middle"]["mean"] == pytest.approx(24.0, abs=0.05)
    assert both.summary(both.view)["first"]["mean"] == pytest.approx(16.0, abs=0.01)


@settings(max_examples=20, deadline=None)
@given(st.floats(20.0, 240.0), st.floats(20.0, 240.0))
def test_a_faster_refresh_never_raises_vsync_latency(run_budget, hz_a, hz_b):
    slow, fast = sorted((hz_a, hz_b))
    a = run_budget("vsync", sets=[f"display.refresh_hz={slow}"], frames=30)
    b = run_budget("vsync", sets=[f"display.refresh_hz={fast}"], frames=30)
    for pos in ("first", "middle", "last", "all"):
        assert b.summary(b.view)[pos]["mean"] <= a.summary(a.view)[pos]["mean"] + 1e-6


@pytest.mark.parametrize("argv", [
    ("budget", "timewarp", "--headset", "dk2", "--json", "--seed", "7"),
    ("budget", "continuous-warp", "--json", "--frames", "50"),
])
def test_the_same_seed_gives_the_same_json_byte_for_byte(cli, argv):
    rc1, out1, _ = cli(*argv)
    rc2, out2, _ = cli(*argv)
    assert rc1 == rc2 == 0
    assert out1 == out2
    rc3, out3, _ = cli(*argv[:-1], str(int(argv[-1]) + 1))
    assert out3 != out1          # and the seed matters where something is random


def test_jittered_stages_drop_and_repeat_frames(run_budget):
    b = run_budget("timewarp", sets=['gpu.draw_ms={dist="normal", mean_ms=15.0, sd_ms=3.0}'], frames=200)
    assert b.frames_repeated > 0
    age = b.summary(b.age)
    # a re-warped old frame keeps its view fresh, its content gets older
    assert age["all"]["max"] > age["all"]["min"] + b.cfg.display.period_ns / 1e6
    assert b.summary(b.view)["first"]["max"] <= 3.0


@settings(max_examples=int(os.environ.get("M2P_EXAMPLES", "40")), deadline=None)
@given(
    name=st.sampled_from(ARTICLE_ORDER),
    hz=st.floats(30.0, 144.0),
    sim=st.floats(0.5, 20.0),
    render=st.floats(0.5, 20.0),
    draw=st.floats(0.5, 30.0),
    sd=st.floats(0.0, 3.0),
    vblank=st.floats(0.0, 1.0),
    rate=st.sampled_from(['"ideal"', "125.0", "1000.0"]),
    direction=st.sampled_from(["top-to-bottom", "bottom-to-top", "left-to-right", "right-to-left"]),
    eyes=st.sampled_from(["simultaneous", "sequential"]),
    seed=st.integers(0, 1000),
    mix=st.lists(st.sampled_from([
        'cpu.pacing="free"', 'present.mode="immediate"', 'warp.mode="late"', 'warp.mode="continuous"',
        'gpu.start="streaming"', 'gpu.start="vsync"', 'gpu.start="after-submit"', 'input.view="render"',
        'input.view="gpu-start"', "input.late_lead_ms=3.0", "cpu.threads=2", "gpu.sync_after_swap=true",
        "gpu.buffered_frames=2", "present.swap_chain=3", "display.buffered_frames=1",
        'display.persistence="low"', "sensor.transport_poll_hz=125.0",
    ]), max_size=4),
)
def test_any_pipeline_is_causal_and_adds_up(run_budget, name, hz, sim, render, draw, sd, vblank, rate, direction, eyes, seed, mix):
    sets = [
        f"display.refresh_hz={hz}", f"scanout.vblank_ms={vblank}", f"sensor.rate_hz={rate}",
        f'scanout.direction="{direction}"', f'scanout.eyes="{eyes}"', "run.warmup_frames=40",
        f'cpu.simulation_ms={{dist="normal", mean_ms={sim}, sd_ms={sd}}}',
        f'cpu.render_ms={{dist="normal", mean_ms={render}, sd_ms={sd}}}',
        f'gpu.draw_ms={{dist="normal", mean_ms={draw}, sd_ms={sd}}}',
    ] + mix
    try:
        b = run_budget(name, sets=sets, frames=30, seed=seed)
    except LatencyError as err:
        # combinations the model rejects must say so in one line, never crash
        assert "needs" in err.what or "shows no frame yet" in err.what, err.line()
        event("rejected in one line")
        return
    event("simulated")
    for arr in (b.view, b.action, b.age):
        assert arr.min() >= 0
    assert np.all(b.action >= b.age)       # the simulation's input is sampled before it starts
    for stage, x in b.stages.items():
        assert x.min() >= 0, stage
    np.testing.assert_array_equal(sum(b.stages.values()), b.view)
    # every image shown was drawn before its first line was lit, from a sample taken before that
    gpu_end = b.log.frame_array("gpu_end")[b.frame]
    assert np.all(gpu_end <= b.photon)


@pytest.mark.parametrize("name", ["carmack/vsync", "carmack/unsynchronized", "carmack/continuous-warp"])
def test_sampled_lines_agree_with_every_line(run_budget, name):
    every = run_budget(name, sets=['report.lines="all"'], frames=60)
    some = run_budget(name, frames=60)
    assert every.view.shape[1] == 1080
    e, s = every.summary(every.view), some.summary(some.view)
    for pos in ("first", "middle", "last"):
        assert s[pos] == e[pos]                                 # the same lines, the same figures
    assert s["all"]["mean"] == pytest.approx(e["all"]["mean"], abs=0.05)      # 129 evenly spaced lines: little bias
    assert s["all"]["min"] >= e["all"]["min"] and s["all"]["max"] <= e["all"]["max"]


# -- within one refresh, a later scanline never shows an older frame ---------------------------

import configs  # noqa: E402
from latency.config import load_pipeline  # noqa: E402
from latency.pipeline import simulate  # noqa: E402

def _older_later(frame_ids: np.ndarray, sim_start: np.ndarray) -> np.ndarray:
    """(N,) per refresh: True when some line, in scan order, shows an older frame (a lower id, or
    content simulated earlier) than a line scanned before it. ``frame_ids`` is (N, K) in scan order."""
    content = sim_start[frame_ids]
    return (np.diff(frame_ids, axis=1) < 0).any(axis=1) | (np.diff(content, axis=1) < 0).any(axis=1)


_EVERY = [(p, h) for p in configs.names("pipelines") for h in [None, *configs.names("headsets")]]


@pytest.mark.parametrize("pipeline, headset", _EVERY, ids=[f"{p}@{h or 'own'}" for p, h in _EVERY])
def test_a_later_scanline_never_shows_an_older_frame(pipeline, headset):
    """Over every shipped strategy and headset, every line of the panel: along the scan, the frame
    shown only gets newer (continuous warp's lower bands may show a frame its upper bands do not
    have yet, never the reverse; a tear brings in a newer frame, never an older one)."""
    from latency.shown import Showing

    cfg = load_pipeline(pipeline, headset=headset, sets=['report.lines="all"'], frames=40)
    log = simulate(cfg)
    pos = np.arange(cfg.scan_lines)                     # scan order, every line
    sh = Showing(cfg, log).refreshes(cfg.warmup_frames, cfg.frames, pos)
    bad = _older_later(sh.frame, log.frame_array("sim_start"))
    assert not bad.any(), f"refresh {int(sh.refresh[np.argmax(bad)])} shows an older frame lower down"


def test_older_frame_check_can_fail():
    """Negative control: one line that goes back to the previous frame is caught."""
    ids = np.array([[3, 3, 4, 4], [4, 4, 4, 4], [4, 5, 4, 5]])
    sim_start = np.arange(6) * 10
    assert _older_later(ids, sim_start).tolist() == [False, False, True]


# --- stage durations against the configured distributions (not guaranteed by construction) ---
# The stages adding up to the view latency holds by construction (the parts telescope). What the
# construction does not guarantee is that each stage lasts what its configured distribution
# draws: a unit slip (ms vs ns), a wrong draw or a stage timed from the wrong event would pass
# the sum and fail this. In "Ample performance, vsync" nothing waits (one thread, every stage
# well inside the 16 ms frame), so each stage's mean over the measured frames must be its
# distribution's mean, within 5 standard errors.
_STAGE_KEYS = {"input": "cpu.input_ms", "simulation": "cpu.simulation_ms", "render": "cpu.render_ms", "gpu": "gpu.draw_ms"}
_FRAMES = 300


def _uniform_ms(low: float, width: float) -> str:
    return f'{{dist="uniform", low_ms={low}, high_ms={low + width}}}'


@settings(max_examples=int(os.environ.get("M2P_EXAMPLES", "12")), deadline=None)
@given(lows=st.lists(st.floats(0.2, 2.0), min_size=4, max_size=4),
       widths=st.lists(st.floats(0.05, 1.5), min_size=4, max_size=4),
       seed=st.integers(0, 10_000))
def test_each_stage_lasts_its_configured_mean_when_nothing_waits(run_budget, lows, widths, seed):
    sets = [f"{key}={_uniform_ms(lo, w)}" for key, lo, w in zip(_STAGE_KEYS.values(), lows, widths)]
    b = run_budget("vsync", sets=sets, frames=_FRAMES, seed=seed)
    frames, first = np.unique(b.frame[:, 0], return_index=True)
    assert len(frames) == _FRAMES and b.frames_dropped == 0     # one new frame per refresh
    # (the only wait is the finished frame's, for its vsync: no stage is held up by another)
    for (stage, key), lo, w in zip(_STAGE_KEYS.items(), lows, widths):
        per_frame = b.stages[stage][first, 0] / 1e6             # ms, one value per frame
        mean, sd = lo + w / 2, w / np.sqrt(12)
        tolerance = 5 * sd / np.sqrt(len(per_frame)) + 1e-6     # + the ns rounding of each draw
        assert abs(per_frame.mean() - mean) <= tolerance, (stage, per_frame.mean(), mean)
        assert per_frame.min() >= lo - 1e-6 and per_frame.max() <= lo + w + 1e-6, stage


def test_stage_mean_check_can_fail(run_budget):
    """Negative control: the same check against a distribution shifted by 0.25 ms fails, so the
    tolerance above is far tighter than a wrong draw or a wrongly timed stage."""
    b = run_budget("vsync", sets=[f"cpu.render_ms={_uniform_ms(1.0, 1.0)}"], frames=_FRAMES, seed=3)
    _, first = np.unique(b.frame[:, 0], return_index=True)
    per_frame = b.stages["render"][first, 0] / 1e6
    tolerance = 5 * (1.0 / np.sqrt(12)) / np.sqrt(len(per_frame))
    assert abs(per_frame.mean() - 1.5) <= tolerance
    assert abs(per_frame.mean() - 1.75) > tolerance


@pytest.mark.parametrize("sets, delay_ms", [
    # delay = processing + buffered frames x period + switching / 2 (+ illumination / 2 when low);
    # the vsync config runs at 62.5 Hz: a 16 ms period
    ([], 0.0),
    (["display.processing_ms=1.5", "display.switching_ms=0.4"], 1.5 + 0.2),
    (["display.buffered_frames=1", "display.switching_ms=2.0"], 16.0 + 1.0),
    (['display.persistence="low"', "display.illumination_ms=3.0", "display.processing_ms=0.5"], 0.5 + 1.5),
])
def test_display_stage_is_the_panels_photon_delay(run_budget, sets, delay_ms):
    """The display stage of every line is the panel's delay from scanout to photons, computed
    here from the config's own numbers, not from warp.pacing."""
    b = run_budget("vsync", sets=sets, frames=20)
    display = b.stages.get("display", np.zeros_like(b.view))
    np.testing.assert_array_equal(display, round(delay_ms * 1e6))
