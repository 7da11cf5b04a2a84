"""GPU-bound queueing against its closed form (docs/latency.md, "GPU-bound queueing").

A GPU-bound pipeline (draw time D longer than the refresh period P, the CPU's work short) with
driver queue depth Q and swap chain S, vsync presentation, after-submit GPU start:

* S = 2: the GPU draws frame m only once m - 1 is on screen, so it starts on vsyncs, one frame per
  T = ceil(D / P) * P; S >= 3: it never waits for a buffer and draws back to back, T = D;
* the submitting thread, blocked with a rendered frame while the queue is full, hands it over when
  the GPU takes the oldest queued frame, so frame m's view is read at pace(g[m - Q - 1]), where g
  is the GPU start and pace is the next vsync (``cpu.pacing = "vsync"``) or no wait (``"free"``);
* frame m is flipped at the first vsync after it is drawn: p[m] = next_vsync(g[m] + D).

The model is checked frame by frame against these times, computed with the vsync clock alone,
and for S = 2 against the closed form L = (Q + 2) * T of the top scanline's first refresh.
"""

from __future__ import annotations

import math

import pytest

from latency.config import load_pipeline
from latency.metrics import measure
from latency.pipeline import simulate

try:                                    # the clock moves to warp/pacing.py with the pacing foundation
    from warp.pacing import VsyncClock
except ImportError:                     # pragma: no cover - before the foundation lands
    from latency.clock import VsyncClock

P_MS = 16.0                              # carmack/vsync runs at 62.5 Hz: 16 ms exactly

ROWS = [(d, q, s, pacing) for pacing in ("vsync", "free") for s in (2, 3) for q in (1, 2, 3) for d in (20.0, 32.0, 40.0)]


def _run(d: float, q: int, s: int, pacing: str, frames: int = 120):
    sets = [f"gpu.draw_ms={d}", f"gpu.buffered_frames={q}", f"present.swap_chain={s}",
            f'cpu.pacing="{pacing}"', "run.warmup_frames=40"]
    cfg = load_pipeline("carmack/vsync", sets=sets, frames=frames)
    return cfg, simulate(cfg)


def _closed_form(cfg, log, d_ns: int, q: int):
    """Per steady-state frame m: (expected read time, expected flip time) from g[m - q - 1] and g[m]."""
    clock = VsyncClock(cfg.display.refresh_hz)
    pace = clock.next if cfg.cpu.pacing == "vsync" else (lambda t: t)
    shown = [f for f in log.frames if f.present >= 0]
    out = []
    for f in shown[30:]:                # past the start-up transient
        g_before = log.frames[f.id - q - 1].gpu_start
        out.append((f, pace(g_before), clock.next(f.gpu_start + d_ns)))
    return out


@pytest.mark.parametrize("d, q, s, pacing", ROWS, ids=[f"{p}-S{s}-Q{q}-D{d:g}" for d, q, s, p in ROWS])
def test_gpu_bound_frames_follow_the_closed_form(d, q, s, pacing):
    cfg, log = _run(d, q, s, pacing)
    d_ns, p_ns = int(d * 1e6), int(P_MS * 1e6)
    rows = _closed_form(cfg, log, d_ns, q)
    assert len(rows) > 20
    t_ns = math.ceil(d / P_MS) * p_ns if s == 2 else d_ns           # the frame period
    for prev, (f, _r, _p) in zip(rows, rows[1:]):
        assert f.gpu_start - prev[0].gpu_start == t_ns, f.id
    for f, read, flip in rows:
        assert (f.view_read, f.present) == (read, flip), f.id
        if s == 2:
            assert f.present - f.view_read == (q + 2) * t_ns, f.id


@pytest.mark.parametrize("d, q", [(20.0, 1), (20.0, 2), (20.0, 3), (40.0, 1), (40.0, 3)])
def test_gpu_bound_budget_top_line(d, q):
    """The measured mean of the top scanline: (Q + 2) * T on a frame's first refresh, + P on each
    repeat; a frame stays up T / P refreshes, so the mean is (Q + 2) * T + (T - P) / 2."""
    cfg, log = _run(d, q, 2, "vsync", frames=240)
    b = measure(cfg, log)
    t = math.ceil(d / P_MS) * P_MS
    assert b.summary(b.view)["first"]["mean"] == pytest.approx((q + 2) * t + (t - P_MS) / 2, abs=1e-9)


def test_negative_control_depth_off_by_one_fails():
    """The check tells depths apart: the closed form of Q - 1 or Q + 1 matches no frame of a Q run
    (the pre-fix model read the free-paced frame when the previous frame finished, T - D earlier)."""
    cfg, log = _run(20.0, 2, 2, "free")
    for wrong in (1, 3):
        rows = _closed_form(cfg, log, int(20e6), wrong)
        assert not any((f.view_read, f.present) == (r, p) for f, r, p in rows)
