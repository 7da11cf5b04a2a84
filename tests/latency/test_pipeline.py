"""The model's exact event log for frame 3 of some strategies (times in ms from the article's
diagrams: frame 3 starts at vsync 3 = 48 ms), the hand-off queue, and driver buffering."""

from __future__ import annotations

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
        tops.append(b.summary(b.view)["top"]["mean"])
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
