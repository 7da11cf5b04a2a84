"""Latency figures computed from the event log, per measured refresh and sampled scanline.

For every measured refresh n and sampled scanline k:

* *photon time* = vsync + vertical blank + the line's share of active scanout, plus the
  display's processing, internal frame buffering, half the pixel switching time, and half the
  illumination window under low persistence;
* *view latency* = photon time - when the sensor measured the sample that set the line's view
  (the frame's view sample; the warp's; the band's);
* *action latency* = photon time - when the input the shown frame's simulation consumed was measured;
* *content age* = photon time - the start of the shown frame's simulation step.

The view latency is split into stages along the path from the sample to the photon (sensor,
input, simulation, render, gpu, warp, wait, scanout, display); for every line the stage values
add up to its view latency exactly, so their means add up to the mean.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from latency.clock import VsyncClock
from latency.config import PipelineConfig
from latency.errors import LatencyError
from latency.records import FRAME_STAGES, EventLog

__all__ = ["Budget", "measure", "STAGES", "POSITIONS", "stats"]

STAGES = ("sensor", "input", "simulation", "render", "gpu", "warp", "wait", "scanout", "display")
POSITIONS = ("top", "middle", "bottom", "all")


def stats(x_ns: np.ndarray) -> dict[str, float]:
    """min, mean, p50, p99, max of an ns array, in ms rounded to 0.1 us."""
    x = np.asarray(x_ns, dtype=np.float64) / 1e6
    return {
        "min": round(float(x.min()), 4),
        "mean": round(float(x.mean()), 4),
        "p50": round(float(np.percentile(x, 50)), 4),
        "p99": round(float(np.percentile(x, 99)), 4),
        "max": round(float(x.max()), 4),
    }


@dataclass
class Budget:
    """The measured figures of one run: (refreshes, lines) int64 ns arrays and counters."""

    cfg: PipelineConfig
    log: EventLog
    vsync: np.ndarray            # (N,) vsync time of each measured refresh
    photon: np.ndarray           # (N, K)
    view: np.ndarray             # (N, K)
    action: np.ndarray           # (N, K)
    age: np.ndarray              # (N, K)
    frame: np.ndarray            # (N, K) id of the frame each line shows
    stages: dict[str, np.ndarray]  # name -> (N, K), summing to ``view``
    frames_dropped: int
    frames_repeated: int
    warps_missed: int
    busy_wait_ns: float          # mean busy-wait per shown frame (late frame scheduling)

    def positions(self, x: np.ndarray) -> dict[str, np.ndarray]:
        """Top, middle and bottom line (image order), and every sampled line."""
        k = x.shape[1]
        return {"top": x[:, 0], "middle": x[:, k // 2], "bottom": x[:, k - 1], "all": x.ravel()}

    def summary(self, x: np.ndarray) -> dict[str, dict[str, float]]:
        return {p: stats(v) for p, v in self.positions(x).items()}


def _line_offsets(cfg: PipelineConfig) -> np.ndarray:
    """Scan position (0 = first scanned) of each sampled line, the lines in image order."""
    lines = cfg.scan_lines
    idx = np.arange(lines) if cfg.lines == 0 else np.rint(np.linspace(0, lines - 1, cfg.lines)).astype(np.int64)
    if cfg.scanout.direction in ("bottom-to-top", "right-to-left"):
        idx = lines - 1 - idx
    return idx


def _frame_stages(log: EventLog) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """Per frame: each stage's part of the path from the view read to the GPU's end, and that end."""
    cursor = log.frame_array("view_read").copy()
    parts = {name: np.zeros_like(cursor) for name in STAGES}
    for name, _lane, _letter, a_name, b_name in FRAME_STAGES:
        a, b = log.frame_array(a_name), log.frame_array(b_name)
        ok = (a >= 0) & (b > cursor)
        parts["wait"] += np.where(ok, np.maximum(a - cursor, 0), 0)
        parts[name] += np.where(ok, b - np.maximum(a, cursor), 0)
        cursor = np.where(ok, b, cursor)
    return parts, cursor


def _no_frame(cfg: PipelineConfig, n: int) -> LatencyError:
    return LatencyError(cfg.path, f"refresh {n} shows no frame yet: raise run.warmup_frames")


def measure(cfg: PipelineConfig, log: EventLog) -> Budget:
    """Compute the :class:`Budget` of a finished run."""
    if not log.frames:
        raise LatencyError(cfg.path, "the model produced no frames")
    clock = VsyncClock(cfg.display.refresh_hz)
    w0, n_ref = cfg.warmup_frames, cfg.frames
    n_idx = np.arange(w0, w0 + n_ref + 1, dtype=np.int64)
    vs = np.array([clock.time(int(n)) for n in n_idx], dtype=np.int64)
    vsync, active = vs[:-1], vs[1:] - vs[:-1] - cfg.scanout.vblank_ns
    lines = cfg.scan_lines
    pos = _line_offsets(cfg)
    scan_start = vsync + cfg.scanout.vblank_ns
    scan = scan_start[:, None] + (pos[None, :] * active[:, None]) // lines
    d = cfg.display
    display_ns = d.processing_ns + int(round(d.buffered_frames * d.period_ns)) + d.switching_ns // 2
    if d.persistence == "low":
        display_ns += d.illumination_ns // 2
    photon = scan + display_ns

    frame_parts, frame_done = _frame_stages(log)
    view_measured = log.frame_array("view_measured")
    view_read = log.frame_array("view_read")
    shape = scan.shape
    warps_missed = 0
    mode = cfg.warp.mode
    if mode == "none":
        if cfg.present.mode == "vsync":
            present = log.frame_array("present")
            shown = np.flatnonzero(present >= 0)
            if shown.size == 0 or present[shown[0]] > vsync[0]:   # a stage longer than the warm-up
                raise _no_frame(cfg, w0)
            pick = np.searchsorted(present[shown], vsync, side="right") - 1
            fid = np.where(pick >= 0, shown[np.maximum(pick, 0)], -1)
            fid = np.broadcast_to(fid[:, None], shape).copy()
            seg = np.broadcast_to(scan_start[:, None], shape)
        else:
            end = log.frame_array("gpu_end")
            done = np.flatnonzero(end >= 0)
            if done.size == 0:
                raise _no_frame(cfg, w0)
            order = done[np.argsort(end[done], kind="stable")]
            newest = np.maximum.accumulate(order)          # newest frame id finished by each end time
            pick = np.searchsorted(end[order], scan, side="right") - 1
            fid = np.where(pick >= 0, newest[np.maximum(pick, 0)], -1)
            seg = np.maximum(end[np.maximum(fid, 0)], scan_start[:, None])
        bad = fid < 0
        f = np.maximum(fid, 0)
        measured = view_measured[f]
        parts = {name: frame_parts[name][f] for name in STAGES}
        parts["sensor"] = view_read[f] - measured
        parts["wait"] = parts["wait"] + (seg - frame_done[f])
    else:
        warp_ref = log.warp_array("refresh")
        if warp_ref.size == 0:
            raise _no_frame(cfg, w0)
        warp_band = log.warp_array("band")
        bands = cfg.warp.bands if mode == "continuous" else 1
        table = -np.ones((int(warp_ref.max()) + 2, bands), dtype=np.int64)
        table[warp_ref, warp_band] = np.arange(len(warp_ref))
        on_time = log.warp_array("on_time").astype(bool)
        # a warp that missed its deadline is not shown: the last image that made it stays up
        flat = table.ravel()
        shown = np.where((flat >= 0) & on_time[np.maximum(flat, 0)], flat, -1)
        idx = np.arange(shown.size)
        last_ok = np.maximum.accumulate(np.where(shown >= 0, idx, -1))
        filled = np.where(last_ok >= 0, flat[np.maximum(last_ok, 0)], -1).reshape(table.shape)
        band = (pos * bands) // lines if bands > 1 else np.zeros_like(pos)
        wid = filled[n_idx[:-1][:, None], band[None, :]]
        valid = (table[n_idx[:-1]] >= 0) & on_time[np.maximum(table[n_idx[:-1]], 0)]
        warps_missed = int((~valid).sum())
        bad = wid < 0
        wi = np.maximum(wid, 0)
        fid = log.warp_array("frame")[wi]
        bad |= fid < 0
        f = np.maximum(fid, 0)
        read, measured = log.warp_array("read")[wi], log.warp_array("measured")[wi]
        w_start, w_end, deadline = log.warp_array("start")[wi], log.warp_array("end")[wi], log.warp_array("deadline")[wi]
        seg = np.maximum(scan_start[:, None] + (band[None, :] * active[:, None]) // bands, deadline) if bands > 1 else scan_start[:, None]
        zero = np.zeros(shape, dtype=np.int64)
        parts = {name: zero for name in STAGES}
        parts["sensor"] = read - measured
        parts["warp"] = w_end - w_start
        parts["wait"] = (w_start - read) + (seg - w_end)
    if bad.any():
        n = int(n_idx[np.argmax(bad.any(axis=1))])
        raise _no_frame(cfg, n)
    parts["scanout"] = scan - seg
    parts["display"] = np.full(shape, display_ns, dtype=np.int64)
    view = photon - measured
    action = photon - log.frame_array("action_measured")[f]
    age = photon - log.frame_array("sim_start")[f]

    ids = np.unique(f)
    dropped = int(ids.max() - ids.min() + 1 - ids.size)
    repeated = int(np.all(f[1:] == f[:-1, -1:], axis=1).sum())
    busy = log.frame_array("busy_wait")[ids]
    stages = {name: np.ascontiguousarray(parts[name]) for name in STAGES if np.any(parts[name])}
    return Budget(cfg, log, vsync, photon, view, action, age, f, stages, dropped, repeated,
                  warps_missed, float(busy.mean()))
