"""The pipeline model: each stage a simpy process on one Environment whose clock counts integer ns.

Processes (one concept each):

* main thread (CPU1): frame pacing, input sampling (I), simulation (S), late frame scheduling,
  and, with one CPU thread, the render submission (R);
* render thread (CPU2, with two threads): takes simulated frames through a one-slot hand-off
  queue, at the next vsync (plus an offset), view bypass input, render submission (R);
* one process per GPU (alternate frame rendering: frame k on GPU k mod count), fed through a
  driver queue of ``gpu.buffered_frames`` frames; streaming, after-submit or vsync start;
  swap-chain back-pressure; vsync'd (in order) or immediate presentation;
* the warp (late: once per refresh; continuous: once per band), woken a fixed lead before its
  deadline or, with ``warp.pacer = "adaptive"``, by the compositor daemon's own pacer
  (:mod:`warp.pacing`, built as ``warpd serve`` builds it, calibrated with ``observe_work``, then
  driven by the daemon's own refresh loop, :class:`warp.refresh.RefreshLoop`), on simpy's clock
  instead of the monotonic one.

A stage computes its own end time from its drawn duration and yields one timeout to get there;
the sensor and the vsync clock are computed, not simulated (see :mod:`latency.sensor`,
:mod:`warp.pacing`). Everything is logged as records (:mod:`latency.records`).
"""

from __future__ import annotations

from collections.abc import Callable, Generator
from typing import Any

import numpy as np
import simpy

from latency.channel import Channel
from warp.pacing import CALIBRATION_WARPS, VsyncClock, band_edges, band_pacer, calibrated_work_ns, frame_pacer, late_warp_start_ns, band_calibration_ns
from warp.refresh import RefreshLoop
from latency.config import PipelineConfig
from latency.records import EventLog, FrameRecord, WarpRecord, no_cyclic_gc
from latency.sensor import Sensor

__all__ = ["Model", "simulate", "model_for", "register_streamed"]

Proc = Generator[simpy.Event, Any, None]


class Model:
    """One run of a :class:`PipelineConfig` with one seeded generator."""

    def __init__(self, cfg: PipelineConfig, rng: np.random.Generator | None = None) -> None:
        self.cfg = cfg
        self.rng = rng if rng is not None else np.random.default_rng(cfg.seed)
        self.env = simpy.Environment()
        self.clock = VsyncClock(cfg.display.refresh_hz)
        self.server_clock = self.clock            # the game's frame clock (a streamed server's may be offset)
        self.sensor = Sensor(cfg.sensor, self.rng, self.end_ns())
        self.log = EventLog()
        rng_ = self.rng
        self._input = cfg.cpu.input.bind(rng_)
        self._sim = cfg.cpu.simulation.bind(rng_)
        self._render = cfg.cpu.render.bind(rng_)
        self._draw = cfg.gpu.draw.bind(rng_)
        self._warp = cfg.warp.duration.bind(rng_)
        env = self.env
        self._gpu_q = [Channel(env, cfg.gpu.buffered_frames) for _ in range(cfg.gpu.count)]
        self._render_q = Channel(env, 1) if cfg.cpu.threads == 2 else None
        self._latest = -1                         # newest finished frame id
        self._waiting: dict[int, simpy.Event] = {}  # frame id -> event fired when it is presented
        self._finish_wait: dict[int, simpy.Event] = {}  # frame id -> event fired when the GPU is done
        self._next_present = 0                    # vsync presentation is in frame order
        self._last_vsync = -1
        self.calibration_ns: int | None = None    # adaptive pacer: what its calibration measured (ns)
        env.process(self._main_thread())
        if self._render_q is not None:
            env.process(self._render_thread())
        for i in range(cfg.gpu.count):
            env.process(self._gpu(i))
        if cfg.warp.mode == "late":
            env.process(self._late_warp())
        elif cfg.warp.mode == "continuous":
            env.process(self._continuous_warp())

    # -- CPU ---------------------------------------------------------------------------------
    def _main_thread(self) -> Proc:
        env, cfg, clock, sensor = self.env, self.cfg, self.server_clock, self.sensor
        # this body runs once a frame: the config's choices and the bound methods are read once
        append_frame, render_q = self.log.frames.append, self._render_q
        late = cfg.input.late_lead_ns
        render_view = cfg.input.view == "render"
        vsync_paced = cfg.cpu.pacing == "vsync"
        next_vsync, measured_at, timeout = clock.next, sensor.measured_at, env.timeout
        draw_input, draw_sim = self._input.draw, self._sim.draw
        prev_late: tuple[int, int] | None = None
        k = 0
        while True:
            now = env.now
            start = next_vsync(now) if vsync_paced else now
            f = FrameRecord(k)
            append_frame(f)
            f.cpu_start = t = start
            if late is None:
                f.action_read = t
                f.action_measured = f.view_measured = measured_at(t)
                f.view_read = t
                f.input_start = t
                t += draw_input()
                f.input_end = t
            f.sim_start = t
            t += draw_sim()
            f.sim_end = t
            if late is not None:
                boundary = next_vsync(start + 1)
                while boundary - late < t:
                    boundary = next_vsync(boundary + 1)
                read = boundary - late
                f.busy_wait = read - t
                measured = measured_at(read)
                f.late_start = f.view_read = read
                f.view_measured = measured
                t = read + draw_input()
                f.late_end = t
                # the simulation consumed the input sampled late in the previous frame
                f.action_read, f.action_measured = prev_late if prev_late else (read, measured)
                prev_late = (read, measured)
            if render_q is None:
                if render_view:
                    t = self._render_input(f, t)
                yield from self._submit(f, t)
            else:
                if t > now:
                    yield timeout(t - now)
                if not render_q.try_put(f):       # what put() does first; it waits only when full
                    yield from render_q.put(f)
            k += 1

    def _render_input(self, f: FrameRecord, t: int) -> int:
        f.rinput_start = f.view_read = t
        f.view_measured = self.sensor.measured_at(t)
        t += self._input.draw()
        f.rinput_end = t
        return t

    def _render_thread(self) -> Proc:
        env, cfg, clock = self.env, self.cfg, self.server_clock
        assert self._render_q is not None
        q = self._render_q
        vsync_start, offset = cfg.cpu.render_start == "vsync", cfg.cpu.render_offset_ns
        render_view = cfg.input.view == "render"
        next_vsync, submit = clock.next, self._submit
        while True:
            f = q.try_get()                       # what get() does first; it waits only when empty
            if f is None:
                f = yield from q.get()
            now = env.now
            t = (next_vsync(now) if vsync_start else now) + offset
            if render_view:
                t = self._render_input(f, t)
            yield from submit(f, t)

    def _submit(self, f: FrameRecord, t: int) -> Proc:
        """Render submission (R) of frame ``f`` from ``t`` on the calling thread, into its GPU's queue."""
        env, cfg = self.env, self.cfg
        q = self._gpu_q[f.id % cfg.gpu.count]
        dur = self._render.draw()
        f.render_start, f.render_end = t, t + dur
        if cfg.gpu.start == "streaming":
            # the GPU may take the frame now: it will not start before render_start + lag. This
            # thread is the queue's only producer, so room now is room at t.
            if not q.try_put(f):
                yield from q.put(f)     # blocks while the driver queue is full
            now = env.now
            if now > t:
                f.render_start, f.render_end = now, now + dur
            yield env.timeout(f.render_end - now)
        else:
            yield env.timeout(f.render_end - env.now)
            if not q.try_put(f):
                yield from q.put(f)
        if cfg.gpu.sync_after_swap and f.gpu_end < 0:
            ev = self._finish_wait[f.id] = env.event()
            yield ev

    # -- GPU and presentation ------------------------------------------------------------------
    def _gpu(self, index: int) -> Proc:
        """GPU ``index``: takes its frames (``index``, ``index + count``, ...) off its driver queue
        in order and draws them. With vsync presentation and no warp, frame k may not start before
        frame k - swap_chain + 1 is on screen (its buffer is free); the GPU waits for that buffer
        *before* taking frame k off the queue, so a frame waiting for a buffer still counts toward
        ``gpu.buffered_frames`` and the submitting thread stays blocked (docs/latency.md, GPU-bound
        queueing, gives the closed form this matches)."""
        env, cfg, clock = self.env, self.cfg, self.server_clock
        q = self._gpu_q[index]
        log = self.log
        frames = log.frames
        chain = cfg.present.swap_chain - 1
        back_pressure = cfg.warp.mode == "none" and cfg.present.mode == "vsync"
        # this body runs once a frame: the config's choices and the bound methods are read once
        streaming, vsync_start, lag = cfg.gpu.start == "streaming", cfg.gpu.start == "vsync", cfg.gpu.stream_lag_ns
        gpu_view, count = cfg.input.view == "gpu-start", cfg.gpu.count
        timeout, draw, finished = env.timeout, self._draw.draw, self._finished
        k = index                                  # the next frame id this GPU draws
        while True:
            if back_pressure:
                j = k - chain
                base = log.frame_base              # records before it were measured and dropped: on screen long ago
                if j >= base:
                    if j - base >= len(frames) or frames[j - base].present < 0:
                        ev = self._waiting.setdefault(j, env.event())   # fired when frame j's flip is known
                        yield ev
                        base = log.frame_base
                    present = frames[j - base].present
                    if present > env.now:                                # the flip is at a later vsync
                        yield timeout(present - env.now)
            f = q.try_get()                        # what get() does first; it waits only when empty
            if f is None:
                f = yield from q.get()
            k += count
            now = env.now
            if streaming:
                start = max(now, f.render_start + lag)
            elif vsync_start:
                start = clock.next(now)
            else:
                start = now
            f.gpu = index
            t = start
            if gpu_view:
                f.ginput_start = f.view_read = t
                f.view_measured = self.sensor.measured_at(t)
                t += self._input.draw()
                f.ginput_end = t
            f.gpu_start = t
            end = t + draw()
            yield timeout(end - now)
            now = env.now
            if f.render_end > now:           # streaming: not done before the last command arrives
                yield timeout(f.render_end - now)
                now = env.now
            f.gpu_end = now
            finished(f)

    def _finished(self, f: FrameRecord) -> None:
        cfg = self.cfg
        if f.id > self._latest:
            self._latest = f.id
        if cfg.warp.mode == "none":
            if cfg.present.mode == "immediate":
                f.present = f.gpu_end
            else:
                frames, base = self.log.frames, self.log.frame_base
                while self._next_present - base < len(frames) and frames[self._next_present - base].gpu_end >= 0:
                    g = frames[self._next_present - base]
                    n = max(self.clock.index_at_or_after(g.gpu_end), self._last_vsync + 1)
                    self._last_vsync = n
                    g.present = self.clock.time(n)
                    ev = self._waiting.pop(g.id, None)
                    if ev is not None:
                        ev.succeed()
                    self._next_present += 1
        ev = self._finish_wait.pop(f.id, None)
        if ev is not None:
            ev.succeed()

    # -- warp -------------------------------------------------------------------------------
    def _late_warp(self) -> Proc:
        if self.cfg.warp.pacer == "adaptive":
            yield from self._paced_late_warp()
            return
        env, clock, lead = self.env, self.clock, self.cfg.warp.lead_ns
        append_warp, timeout, peek, draw, measured_at = self.log.warps.append, env.timeout, env.peek, self._warp.draw, self.sensor.measured_at
        vsync_time = clock.time
        n = 1
        while True:
            v = vsync_time(n)
            t = late_warp_start_ns(v, lead)
            now = env.now
            if t > now and peek() <= t:        # else nothing happens before t: see _continuous_warp
                yield timeout(t - now)
            w = t + draw()
            append_warp(WarpRecord(n, 0, t, measured_at(t), t, w, v, self._latest, w <= v))
            n += 1

    def _calibrated_ns(self, draws_per_warp: int) -> int:
        """What the daemon's calibration measures before its first refresh: the
        :func:`~warp.pacing.calibrated_work_ns` of :data:`~warp.pacing.CALIBRATION_WARPS` warps
        of ``draws_per_warp`` drawn durations each (the bands of one refresh, continuous)."""
        self.calibration_ns = calibrated_work_ns([sum(self._warp.draw() for _ in range(draws_per_warp)) for _ in range(CALIBRATION_WARPS)])
        return self.calibration_ns

    def _paced(self, loop: RefreshLoop) -> Proc:
        """Run the daemon's own refresh loop (:class:`warp.refresh.RefreshLoop`) on simpy's clock:
        each time it asks to wait until, a timeout to it."""
        env = self.env
        while True:
            steps = loop.refresh()
            try:
                t = next(steps)
                while True:
                    if t > env.now:
                        yield env.timeout(t - env.now)
                    t = steps.send(None)
            except StopIteration:
                pass

    def _paced_late_warp(self) -> Proc:
        """One warp per refresh, woken by the daemon's pacer in the daemon's own loop: predict at
        the end of the previous warp, wake, warp for the drawn duration, info (an idle refresh,
        before the first frame, does not train the pacer)."""
        pacer = frame_pacer(self.clock.period_ns, self.cfg.timing.delay_ns)
        pacer.observe_work(self._calibrated_ns(1))
        yield from self._paced(RefreshLoop(pacer, self.clock, lambda: self.env.now, self._show()))

    def _show(self) -> "_ModelShow":
        """What the paced late warp shows and records (a streamed client's own, in latency/streaming.py)."""
        return _ModelShow(self)

    def _paced_continuous_warp(self) -> Proc:
        """Band by band, woken by the daemon's band pacer in the daemon's own loop: it picks the
        refresh (:func:`~warp.pacing.band_refresh`), wakes each band before its scanout and is told
        how each went; every warp runs on the one loop thread, in turn."""
        clock, cfg = self.clock, self.cfg
        bands, timing = cfg.warp.bands, cfg.timing
        pacer = frame_pacer(clock.period_ns, timing.delay_ns)
        bpacer = band_pacer(clock.period_ns, bands, timing.delay_ns)
        bpacer.observe_work(band_calibration_ns(self._calibrated_ns(bands), bands))
        loop = RefreshLoop(pacer, clock, lambda: self.env.now, _ModelShow(self), band_pacer=bpacer,
                           band_deadlines=lambda v, v_next: timing.band_starts_ns(v, v_next, bands).tolist(),
                           first_band_ns=timing.vblank_ns)
        yield from self._paced(loop)

    def _continuous_warp(self) -> Proc:
        if self.cfg.warp.pacer == "adaptive":
            yield from self._paced_continuous_warp()
            return
        env, clock, cfg = self.env, self.clock, self.cfg
        lead, bands, timing = cfg.warp.lead_ns, cfg.warp.bands, cfg.timing
        append_warp, timeout, peek, draw, measured_at = self.log.warps.append, env.timeout, env.peek, self._warp.draw, self.sensor.measured_at
        # Each band's deadline is DisplayTiming.band_starts_ns, the scanout of its first line:
        # the vsync plus an offset that depends on the refresh's length only (scan_ns is linear
        # in the vsync), and the vsync clock's rounding gives a refresh one of two lengths. So
        # the offsets are computed once per length, in Python ints: the same integers, without
        # a numpy round trip per refresh.
        scan_ns, first_lines = timing.scan_ns, band_edges(timing.lines, bands)[:-1].tolist()
        offsets: dict[int, list[int]] = {}    # refresh length (ns) -> each band's deadline - vsync
        n = 1
        v_next = clock.time(n)
        while True:
            v, v_next = v_next, clock.time(n + 1)
            length = v_next - v
            band_offsets = offsets.get(length)
            if band_offsets is None:
                band_offsets = offsets[length] = [scan_ns(0, length, p) for p in first_lines]
            for b, offset in enumerate(band_offsets):
                deadline = v + offset
                t = late_warp_start_ns(deadline, lead)
                now = env.now
                # No event due until after t: no process runs before then, so the state at t is the
                # state now and the warp need not wait (one event a band saved; the log, the draws'
                # order and the event order are the same: its next timeout is scheduled, relative to
                # every other event, where it would have been). An event at t itself is waited for.
                if t > now and peek() <= t:
                    yield timeout(t - now)
                w = t + draw()
                append_warp(WarpRecord(n, b, t, measured_at(t), t, w, deadline, self._latest, w <= deadline))
            n += 1

    # -- running ----------------------------------------------------------------------------
    def end_ns(self) -> int:
        """Simulated time needed to scan out every measured refresh."""
        return self.clock.time(self.cfg.warmup_frames + self.cfg.frames + 1) + 1

    def run_until(self, t_ns: int) -> None:
        """Advance the simulation to ``t_ns`` (at most :meth:`end_ns`); a run may go in any
        number of steps and gives the same log (streamed measuring drops measured records between
        steps, see :meth:`EventLog.drop`)."""
        end = self.end_ns()
        with no_cyclic_gc():
            self.env.run(until=max(self.env.now + 1, min(t_ns, end)))
        self.log.end_ns = int(self.env.now)

    def run(self, progress: Callable[[float], None] | None = None, steps: int = 50) -> EventLog:
        """Run to :meth:`end_ns`; ``progress(fraction)`` is called ``steps`` times on the way."""
        end = self.end_ns()
        with no_cyclic_gc():      # no cycle outlives an event (bench/latency_sim.py counts the garbage)
            if progress is None:
                self.env.run(until=end)
            else:
                for i in range(1, steps + 1):
                    self.env.run(until=max(self.env.now + 1, end * i // steps))
                    progress(i / steps)
        self.log.end_ns = end
        return self.log


class _ModelShow:
    """The model's side of the refresh loop: the newest finished frame (None before the first), a
    drawn warp time, a WarpRecord per warp."""

    def __init__(self, model: Model) -> None:
        self.m = model

    def take(self) -> int | None:
        return self.m._latest if self.m._latest >= 0 else None

    def _warp(self, n: int, band: int, deadline: int) -> int:
        m = self.m
        t = m.env.now
        w = t + m._warp.draw()
        m.log.warps.append(WarpRecord(n, band, t, m.sensor.measured_at(t), t, w, deadline, m._latest, w <= deadline))
        return w

    def warp(self, frame, n: int, vsync_ns: int, next_vsync_ns: int) -> int:
        return self._warp(n, 0, vsync_ns)

    def warp_band(self, frame, band: int, deadline_ns: int, n: int, vsync_ns: int, next_vsync_ns: int) -> int:
        return self._warp(n, band, deadline_ns)


_STREAMED: list[type[Model]] = []


def register_streamed(cls: type[Model]) -> None:
    """The model class of streamed pipelines (:class:`latency.streaming.StreamModel`, which builds
    on :class:`Model` and registers itself when ``latency`` is imported)."""
    _STREAMED[:] = [cls]


def model_for(cfg: PipelineConfig, rng: np.random.Generator | None = None) -> Model:
    """The model of ``cfg``: the streamed one for a streamed pipeline, else :class:`Model`."""
    if cfg.stream is not None:
        return _STREAMED[0](cfg, rng)
    return Model(cfg, rng)


def simulate(cfg: PipelineConfig, progress: Callable[[float], None] | None = None) -> EventLog:
    """Simulate ``cfg`` with its seed; returns the event log (a streamed pipeline's too)."""
    return model_for(cfg).run(progress)
