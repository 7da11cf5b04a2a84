"""The closed loop: a head trace drives the pipeline model, and out comes the registration error
of every sampled scanline of every refresh, in degrees and in pixels.

Registration error (../DESIGN: what the user sees wrong) of a scanline in one displayed refresh =
the angle between the head orientation its pixels were drawn or warped for and the true head
orientation at that scanline's photon time. Ground truth is the trace (slerp between samples).

What each line shows comes from :func:`latency.shown.shown` (the frame, the warp record, when
the sample that set its view was read and measured, its photon time); what that sample held
comes from :class:`latency.trace_input.TraceInput`. The pose a read yields is the sample,
optionally predicted (``predict``: ``none``, ``constant-velocity``, ``constant-acceleration``)
to the photon time the strategy aims at:

* a plain render (no warp; the frame's view sample, whether taken with the simulation's input,
  by view bypass or by late input): the middle of its display interval, the mean photon time of
  the lines that show it in the first refresh that does (OpenXR's predicted display time, as a
  runtime would tell the application);
* a late warp with ``warp.interpolate_scanlines = true``: the first and the last scanline's
  photon times of its refresh, each line slerped between the two at ``t = i / (N - 1)`` (the
  compositor's per-scanline interpolation); with ``false``: one pose for the whole refresh,
  aimed at the first scanline (the compositor's ``pose_start``, used for every line);
* continuous warp: the same, per band (its first and last scanline).

A warp's poses go through the compositor's own warp-age limits (:func:`warp.limits.limit_pose`,
with age = photon time − the instant the frame's render pose describes), exactly as
:meth:`warp.compositor.Compositor.composite` applies them. The rotation warp is taken as exact:
what a warped line shows is the scene seen from its display pose.

Pixels: the angle times the panel's centre pixel density along its width,
``width_px / (tan right − tan left)`` per radian (a config without ``display.fov_deg`` is
assumed to span 90°, and the result says so).

The run is analysed in chunks of refreshes, so memory is bounded by the chunk (refreshes ×
sampled lines × a few quaternions) and by the summary histograms, not by the run's length.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from configs.headsets import sample_period_ns
from devices.pose import Pose, angles_between, slerp_quaternions
from devices.trace_format import Trace
from latency.config import PipelineConfig, load_pipeline
from latency.errors import LatencyError
from latency.pipeline import Model, model_for
from latency.metrics import Series
from latency.quantiles import Quantiles
from latency.records import EventLog, no_cyclic_gc
from latency.shown import Showing, Shown, scan_positions
from latency.trace_input import IDEAL_DIFF_NS, PREDICTORS, TraceInput, load_input, predict
from warp.limits import DEFAULT_LIMITS, WarpLimits, limit_pose
from warp.pacing import VsyncClock, band_edges

__all__ = ["registration", "Result", "Loop", "Chunk", "POSITIONS", "PREDICTORS", "px_per_degree", "run_span"]

POSITIONS = ("first", "middle", "last", "all")
CHUNK_CELLS = 1 << 17
"""Scanline cells (refreshes × sampled lines) analysed at once: bounds the loop's memory."""
KEEP_CELLS = 4_000_000
"""Runs up to this many cells keep the per-line error array (Result.error_deg_lines)."""
HEAT_COLUMNS = 1200
"""Time columns of the error heat map (refreshes are averaged into them)."""
ASSUMED_FOV_DEG = 90.0


def px_per_degree(cfg: PipelineConfig) -> tuple[float, bool]:
    """(pixels per degree at the panel's centre along its width, whether the fov was assumed)."""
    fov = cfg.display.fov_deg
    if fov is None:
        span = 2 * math.tan(math.radians(ASSUMED_FOV_DEG / 2))
        assumed = True
    else:
        span = math.tan(math.radians(fov["right"])) - math.tan(math.radians(fov["left"]))
        assumed = False
    return cfg.display.width_px / span * math.pi / 180.0, assumed


def run_span(ti: TraceInput, start_s: float, seconds: float | None) -> tuple[int, int]:
    """(start, length) ns of the stretch of the trace to replay, from its first sample, checked."""
    dur = ti.duration_s
    if not (math.isfinite(start_s) and start_s >= 0):
        raise LatencyError("--start", f"must be >= 0 s (from the trace's first sample), got {start_s!r}")
    if start_s >= dur:
        raise LatencyError("--start", f"{start_s:g} s is past the end of {ti.path} ({dur:.3f} s long)")
    if seconds is None:
        seconds = dur - start_s
    elif not (math.isfinite(seconds) and seconds > 0):
        raise LatencyError("--seconds", f"must be > 0 s, got {seconds!r}")
    elif start_s + seconds > dur + 1e-9:
        raise LatencyError(ti.path, f"the trace is {dur:.3f} s long, shorter than the run: --start {start_s:g} s + "
                                    f"--seconds {seconds:g} s goes past its end")
    return int(round(start_s * 1e9)), int(round(seconds * 1e9))


def _refreshes(cfg: PipelineConfig, span_ns: int, where: str, earliest_ns: int | None = None) -> int:
    """Measured refreshes whose every photon falls inside a stretch of ``span_ns`` that starts
    at model time ``earliest_ns`` (default: the first measured vsync)."""
    clock = VsyncClock(cfg.display.refresh_hz)
    w0, delay = cfg.warmup_frames, cfg.timing.delay_ns
    start = clock.time(w0) if earliest_ns is None else earliest_ns
    n = max(0, int((span_ns - delay - (clock.time(w0) - start)) / clock.period_ns) + 1)
    while n > 0 and clock.time(w0 + n) - start + delay > span_ns:
        n -= 1
    if n < 1:
        back = clock.time(w0) - start
        raise LatencyError(where, f"the stretch replayed ({span_ns / 1e9:.4f} s) is shorter than the run: one refresh "
                                  f"({clock.period_ns / 1e6:.3f} ms) plus the display delay ({delay / 1e6:g} ms)"
                                  + (f" plus the {back / 1e6:.3f} ms before it that its first reads reach back" if back > 0 else ""))
    return n


@dataclass
class Chunk:
    """Poses of one chunk of refreshes (times on the trace's clock, ns; orientations x,y,z,w).

    ``shown``: what each line shows (model clock). ``frames`` (U,): the frames shown, their
    render ``frame_pose`` (U, 4) and the instant it describes, ``frame_target`` (U,). Warped
    pipelines also have ``warps`` (W,) indices into log.warps, their limited display poses
    ``pose_first``/``pose_last`` (W, 4) at ``photon_first``/``photon_last`` (W,), ages (W,)
    ns and the scan positions ``line_first``/``line_last`` (W,) of the span they cover;
    ``pose_first_unlimited``/``pose_last_unlimited``: the same poses before the warp-age limits
    (what a compositor is given, with the ages, to limit itself).
    ``display`` (N, K, 4): the orientation each line shows; ``truth`` (N, K, 4); ``error`` (N, K)
    radians.
    """

    shown: Shown
    frames: np.ndarray
    frame_pose: np.ndarray
    frame_target: np.ndarray
    display: np.ndarray
    truth: np.ndarray
    error: np.ndarray
    warps: np.ndarray | None = None
    pose_first: np.ndarray | None = None
    pose_last: np.ndarray | None = None
    photon_first: np.ndarray | None = None
    photon_last: np.ndarray | None = None
    age_first: np.ndarray | None = None
    age_last: np.ndarray | None = None
    line_first: np.ndarray | None = None
    line_last: np.ndarray | None = None
    pose_first_unlimited: np.ndarray | None = None
    pose_last_unlimited: np.ndarray | None = None


def _unique(x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """np.unique(x.ravel(), return_index, return_inverse), without the sort when x is already in
    order (frames and warps shown only move forwards, refresh by refresh and band by band)."""
    flat = x.ravel()
    if flat.size and np.all(flat[1:] >= flat[:-1]):
        new = np.concatenate([[True], flat[1:] != flat[:-1]])
        first = np.flatnonzero(new)
        return flat[first], first, np.cumsum(new) - 1
    return np.unique(flat, return_index=True, return_inverse=True)


def _summary_ms(s: Series) -> dict[str, float]:
    """p50, p95, p99, max, mean (ms, 4 digits) of an int ns :class:`~latency.metrics.Series`:
    the budget's definition, so the closed loop's view latency is the budget's figure."""
    out = {f"p{q}": s.quantile(q) for q in (50, 95, 99)}
    out["max"], out["mean"] = s.hi, s.mean()
    return {k: round(v / 1e6, 4) for k, v in out.items()}


def _limited(render: np.ndarray, display: np.ndarray, age: np.ndarray, limits: WarpLimits) -> np.ndarray:
    """The compositor's warp-age limit (warp.limits.limit_pose) on the rows older than its maximum."""
    over = np.flatnonzero(age > limits.max_age_ns)
    if over.size == 0:
        return display
    out = display.copy()
    for i in over.tolist():
        out[i] = limit_pose(Pose(tuple(render[i])), Pose(tuple(display[i])), int(age[i]), limits).orientation
    return out


class Loop:
    """One pipeline run on one trace: the model's log, and the poses of each chunk of refreshes.

    ``origin_ns``: trace time of model time 0. ``method``: a :data:`PREDICTORS` value.
    """

    def __init__(self, cfg: PipelineConfig, log: EventLog, ti: TraceInput, origin_ns: int, method: str | None,
                 positions: np.ndarray | None = None, limits: WarpLimits = DEFAULT_LIMITS, refreshes: int | None = None,
                 showing: Showing | None = None) -> None:
        self.cfg, self.log, self.ti, self.origin, self.method, self.limits = cfg, log, ti, int(origin_ns), method, limits
        self.refreshes = cfg.frames if refreshes is None else int(refreshes)
        self.positions = scan_positions(cfg) if positions is None else np.asarray(positions, dtype=np.int64)
        self.clock = VsyncClock(cfg.display.refresh_hz)
        self.timing = cfg.timing
        self.period_ns = sample_period_ns(cfg.sensor.rate_hz)
        mode = cfg.warp.mode
        self.bands = cfg.warp.bands if mode == "continuous" else 1
        self.edges = band_edges(cfg.scan_lines, self.bands)
        self._carry: dict[int, int] = {}
        self.showing = Showing(cfg, log) if showing is None else showing
        self.stream = cfg.stream
        if self.stream is not None and limits is DEFAULT_LIMITS:     # the client's own limit: client.max_warp_ms
            self.limits = WarpLimits(max_age_ns=self.stream.max_warp_ns)

    def _frame_targets(self, s: Shown) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(frames shown (U,), index of each line's frame into them (N, K), each frame's target ns)."""
        k = s.frame.shape[1]
        uf, first, inv = _unique(s.frame)
        row = first // k
        sel = s.frame[row] == uf[:, None]
        target = (np.where(sel, s.photon[row], 0).sum(axis=1) // sel.sum(axis=1)).astype(np.int64)
        for i, f in enumerate(uf.tolist()):
            if f in self._carry:
                target[i] = self._carry[f]
        last = set(s.frame[-1].tolist())
        self._carry = {f: int(t) for f, t in zip(uf.tolist(), target.tolist()) if f in last}
        return uf, inv.reshape(s.frame.shape), target

    def chunk(self, first: int, count: int) -> Chunk:
        """The poses of refreshes ``first .. first + count - 1`` (call in order: a frame's target
        carries over from the chunk before)."""
        cfg, ti, o, log = self.cfg, self.ti, self.origin, self.log
        s = self.showing.refreshes(first, count, self.positions)
        uf, inv_f, target = self._frame_targets(s)
        view_measured = log.frame_array("view_measured")[uf]
        frame_pose = predict(ti.sensed(o + view_measured, self.period_ns), o + target, self.method)
        truth = ti.truth(o + s.photon)
        if cfg.warp.mode == "none" or (self.stream is not None and self.stream.client_warp == "none"):
            display = frame_pose[inv_f]       # the frame as rendered (a streamed client that does not warp)
            err = angles_between(display, truth)
            return Chunk(s, uf, frame_pose, o + target, display, truth, err)
        uw, _, inv_w = _unique(s.warp)
        inv_w = inv_w.reshape(s.warp.shape)
        band = log.warp_array("band")[uw]
        r = log.warp_array("refresh")[uw].astype(np.int64)
        v0, v1 = self.clock.times(r), self.clock.times(r + 1)
        p0, p1 = self.edges[band], self.edges[band + 1] - 1
        ph0 = self.timing.photon_ns(v0, v1, p0)
        ph1 = self.timing.photon_ns(v0, v1, p1)
        sw = ti.sensed(o + log.warp_array("measured")[uw], self.period_ns)
        interp = cfg.warp.interpolate_scanlines
        first_pose = predict(sw, o + ph0, self.method)
        last_pose = predict(sw, o + ph1, self.method) if interp else first_pose
        k = np.searchsorted(uf, log.warp_array("frame")[uw])
        render, t_render = frame_pose[k], target[k]
        a0, a1 = ph0 - t_render, ph1 - t_render
        if self.stream is not None:
            # a streamed client limits what the model flagged (client.on_stale = "clamp"), by the age
            # the model judged: photon time - the display time the frame's pose was predicted to
            # (client.pose_up = "predicted"), else the instant its view sample was measured
            wf = log.warp_array("frame")[uw]
            t_src = log.frame_array("view_measured")[wf]
            if self.stream.pose_up == "predicted":
                t_target = log.frame_array("view_target")[wf]
                t_src = np.where(t_target >= 0, t_target, t_src)
            code = log.warp_array("stale")[uw]
            clamp = (code == 2) | (code == 3)     # (a black one is left out of the error; the compositor blacks it)
            a0 = np.where(clamp, ph0 - t_src, 0)
            a1 = np.where(clamp, ph1 - t_src, 0)
            hold = code == 1                                # held: shown at the view it was rendered for
            if hold.any():
                first_pose = np.where(hold[:, None], render, first_pose)
                last_pose = np.where(hold[:, None], render, last_pose)
        raw_first, raw_last = first_pose, last_pose
        first_pose = _limited(render, first_pose, a0, self.limits)
        last_pose = _limited(render, last_pose, a1, self.limits) if interp else first_pose
        if interp:
            span = np.maximum(p1 - p0, 1)[inv_w]
            frac = (self.positions[None, :] - p0[inv_w]) / span
            display = slerp_quaternions(first_pose[inv_w], last_pose[inv_w], frac)
        else:
            display = first_pose[inv_w]
        err = angles_between(display, truth)
        return Chunk(s, uf, frame_pose, o + target, display, truth, err, uw, first_pose, last_pose,
                     o + ph0, o + ph1, a0, a1, p0, p1, raw_first, raw_last)

    def chunks(self, chunk_refreshes: int | None = None) -> Iterator[Chunk]:
        """Every measured refresh, chunk by chunk, in order."""
        k = len(self.positions)
        step = chunk_refreshes or max(1, CHUNK_CELLS // k)
        w0, n = self.cfg.warmup_frames, self.refreshes
        self._carry = {}
        for first in range(w0, w0 + n, step):
            yield self.chunk(first, min(step, w0 + n - first))


@dataclass
class Result:
    """Registration error of one pipeline on one trace.

    ``error_deg``/``error_px``/``view_latency_ms``: per position (first, middle, last along the
    scan, and all) the p50, p95, p99, max and mean. ``error_deg_lines``: (N, K)
    degrees per measured refresh and sampled line (image order) when the run is small enough
    (see KEEP_CELLS), else None; ``positions``: scan position of each line;
    ``view_line_mean_ms`` (K,): each line's mean view latency. ``heat``: (T, K) mean
    error (deg) in T time columns starting at ``heat_t_s`` (trace seconds), with the head's
    mean angular speed ``speed_deg_s`` (T,). ``distribution``: the 'all' histogram.
    """

    pipeline: str
    cfg: PipelineConfig
    trace: str
    predictor: str
    start_s: float
    end_s: float
    refreshes: int
    frames: int
    px_per_deg: float
    px_assumed: bool
    error_deg: dict[str, dict[str, float]]
    error_px: dict[str, dict[str, float]]
    view_latency_ms: dict[str, dict[str, float]]
    warps_limited: int
    positions: np.ndarray
    heat: np.ndarray
    heat_t_s: np.ndarray
    speed_deg_s: np.ndarray
    distribution: Quantiles
    view_line_mean_ms: np.ndarray
    error_deg_lines: np.ndarray | None = None
    refresh_t_s: np.ndarray | None = None
    image_error: dict | None = None
    extra: dict = field(default_factory=dict)

    def to_json(self) -> dict:
        """The JSON object of ``vr-latency registration --json`` for this pipeline."""
        from latency.report import scan_edges

        first_edge, last_edge = scan_edges(self.cfg)
        out = {
            "pipeline": self.pipeline,
            "headset": self.cfg.headset,
            "predictor": self.predictor,
            "scan": {"direction": self.cfg.scanout.direction, "first_edge": first_edge, "last_edge": last_edge},
            "registration_error_deg": self.error_deg,
            "registration_error_px": self.error_px,
            "view_latency_ms": self.view_latency_ms,
            "px_per_deg": round(self.px_per_deg, 4),
            "px_per_deg_assumed": self.px_assumed,
            "interpolate_scanlines": self.cfg.warp.interpolate_scanlines,
            "refreshes": self.refreshes,
            "frames": self.frames,
            "warps_age_limited": self.warps_limited,
        }
        if self.image_error is not None:
            out["image_error"] = self.image_error
        out.update(self.extra)
        return out


def _columns(positions: np.ndarray) -> dict[str, int]:
    """Column of the first, middle and last line along the scan."""
    order = np.argsort(positions, kind="stable")
    return {"first": int(order[0]), "middle": int(order[len(order) // 2]), "last": int(order[-1])}


def registration(pipeline: str | PipelineConfig, trace: str | Path | Trace | TraceInput, *, headset: str | None = None,
                 predict: str | None = None, start_s: float = 0.0, seconds: float | None = None, sets: Sequence[str] = (),
                 seed: int | None = None, keep_lines: bool | None = None,
                 progress: Callable[[float], None] | None = None,
                 on_chunk: Callable[[Loop, Chunk], None] | None = None) -> Result:
    """Replay ``trace`` through ``pipeline`` and measure the registration error of every
    sampled scanline of every refresh.

    ``pipeline``: a shipped name (``timewarp``, ``carmack/vsync``), a TOML file, or a loaded
    config (then ``headset``, ``sets`` and ``seed`` must be left out; its run.frames is replaced).
    ``trace``: any trace ``vr-trace`` reads, a Trace, or a TraceInput. ``predict``: one of
    :data:`~latency.trace_input.PREDICTORS`, None: the pipeline's ``run.predict``. ``start_s``/``seconds``: the stretch of
    the trace (seconds from its first sample; default the whole trace). ``on_chunk``: called
    with every analysed chunk (the renderer uses it). Raises LatencyError (one line) on bad input.
    """
    if predict is not None and predict not in PREDICTORS:
        raise LatencyError("--predict", f"unknown predictor {predict!r}; choose one of {', '.join(PREDICTORS)}")
    if isinstance(pipeline, PipelineConfig):
        base = pipeline
    else:
        base = load_pipeline(pipeline, headset=headset, sets=list(sets), seed=seed)
    if predict is None:
        predict = str(base.values.get("run.predict", "none"))
    noise = float(base.values.get("sensor.noise_deg", 0.0) or 0.0)
    ti = trace if isinstance(trace, TraceInput) else load_input(trace, noise_deg=noise, seed=base.seed)
    start_ns, span_ns = run_span(ti, start_s, seconds)
    frames = _refreshes(base, span_ns, ti.path)
    if isinstance(pipeline, PipelineConfig):
        from dataclasses import replace
        cfg = replace(base, frames=frames)
    else:
        cfg = load_pipeline(pipeline, headset=headset, sets=list(sets), seed=seed, frames=frames)
    log = model_for(cfg).run(progress=progress)
    clock = VsyncClock(cfg.display.refresh_hz)
    # the stretch starts with the oldest sample the first measured refresh needs (its frame's
    # view sample, less the samples a velocity estimate differences): nothing before it is read
    positions = scan_positions(cfg)
    showing = Showing(cfg, log)
    s0 = showing.refreshes(cfg.warmup_frames, 1, positions)
    period = sample_period_ns(cfg.sensor.rate_hz)
    diff_ns = 2 * (IDEAL_DIFF_NS if period is None else period)
    earliest = int(min(s0.measured.min(), log.frame_array("view_measured")[s0.frame].min())) - diff_ns
    frames = min(frames, _refreshes(cfg, span_ns, ti.path, earliest))
    origin = ti.first_ns + start_ns - earliest
    loop = Loop(cfg, log, ti, origin, PREDICTORS[predict], positions, refreshes=frames, showing=showing)
    k = len(loop.positions)
    cols = _columns(loop.positions)
    keep = (frames * k <= KEEP_CELLS) if keep_lines is None else keep_lines
    err_q = {p: Quantiles() for p in POSITIONS}
    view_q = {p: Series() for p in POSITIONS}           # int ns: exact, as the budget's own figures
    per = max(1, math.ceil(frames / HEAT_COLUMNS))
    cols_t = math.ceil(frames / per)
    heat_sum = np.zeros((cols_t, k))
    heat_n = np.zeros(cols_t)
    speed_sum = np.zeros(cols_t)
    kept: list[np.ndarray] = []
    view_line_sum = np.zeros(k)
    frames_shown, newest = 0, -1             # shown frame ids never decrease: count the new ones
    limited = 0
    max_age = loop.limits.max_age_ns
    stream = cfg.stream
    stale = black = 0                        # streamed: refreshes past client.max_warp_ms, and shown black
    with no_cyclic_gc():     # the log's records are many and hold no cycles: see latency.records
        for c in loop.chunks():
            if on_chunk is not None:
                on_chunk(loop, c)
            deg = np.degrees(c.error)
            view_ns = c.shown.photon - c.shown.measured
            deg_all = deg
            if stream is not None:
                # the client compositor's own record of each refresh (a held refresh's too)
                ref, code = log.warp_array("refresh"), log.warp_array("stale")
                rows = (ref >= c.shown.refresh[0]) & (ref <= c.shown.refresh[-1])
                stale += int((code[rows] > 0).sum())
                dark = code[c.shown.warp[:, 0]] == 3        # black: no head orientation is shown
                if dark.any():
                    black += int(dark.sum())
                    c = _without(c, ~dark)
                    deg, view_ns = deg[~dark], view_ns[~dark]
                    deg_all = np.where(dark[:, None], np.nan, deg_all)
                    if deg.size == 0:
                        if keep:
                            kept.append(deg_all.astype(np.float32))
                        continue
            for p, j in cols.items():
                err_q[p].add(deg[:, j])
                view_q[p].add(view_ns[:, j])
            err_q["all"].add(deg)
            view_q["all"].add(view_ns)
            view_line_sum += view_ns.sum(axis=0) / 1e6
            b = (c.shown.refresh - cfg.warmup_frames) // per
            np.add.at(heat_sum, b, deg)
            np.add.at(heat_n, b, 1)
            np.add.at(speed_sum, b, ti.angular_speed_deg_s(origin + c.shown.vsync))
            frames_shown += int((c.frames > newest).sum())
            newest = max(newest, int(c.frames[-1]))
            if c.age_first is not None:
                limited += int(((c.age_first > max_age) | (c.age_last > max_age)).sum())
            if keep:
                kept.append(deg_all.astype(np.float32))     # black refreshes: NaN
    if stream is not None and frames - black < 1:
        raise LatencyError(cfg.path, f"every one of the {frames} refreshes was black (client.on_stale = \"black\", "
                                     f"frames older than client.max_warp_ms): no registration error to measure")
    ppd, assumed = px_per_degree(cfg)
    w0 = cfg.warmup_frames
    t0 = (origin - ti.first_ns) / 1e9
    heat_t = clock.times(w0 + per * np.arange(cols_t, dtype=np.int64)) / 1e9 + t0
    refresh_t = None
    if keep:
        refresh_t = clock.times(w0 + np.arange(frames, dtype=np.int64)) / 1e9 + t0
    return Result(
        pipeline=cfg.name, cfg=cfg, trace=ti.path, predictor=predict,
        start_s=start_ns / 1e9, end_s=(start_ns + span_ns) / 1e9, refreshes=frames, frames=frames_shown,
        px_per_deg=ppd, px_assumed=assumed,
        error_deg={p: q.summary() for p, q in err_q.items()},
        error_px={p: q.summary(scale=ppd, digits=3) for p, q in err_q.items()},
        view_latency_ms={p: _summary_ms(q) for p, q in view_q.items()},
        warps_limited=limited, positions=loop.positions,
        heat=heat_sum / np.maximum(heat_n, 1)[:, None], heat_t_s=heat_t, speed_deg_s=speed_sum / np.maximum(heat_n, 1),
        distribution=err_q["all"], view_line_mean_ms=view_line_sum / (frames - black),
        error_deg_lines=np.concatenate(kept) if keep and kept else None, refresh_t_s=refresh_t,
        extra={} if stream is None else {"stream": {
            "server_warp": stream.server_warp, "client_warp": stream.client_warp,
            "max_warp_ms": round(stream.max_warp_ns / 1e6, 4), "on_stale": stream.on_stale,
            "refreshes_past_max_warp": stale, "max_warp_share": round(stale / frames, 6),
            "black_refreshes": black}},
    )


def _without(c: Chunk, keep: np.ndarray) -> Chunk:
    """Chunk ``c`` with only the refreshes ``keep`` (N,) of its per-refresh arrays (heat, speed)."""
    from dataclasses import replace
    sh = replace(c.shown, refresh=c.shown.refresh[keep], vsync=c.shown.vsync[keep])
    return replace(c, shown=sh)
