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

from latency.config import PipelineConfig
from latency.records import FRAME_STAGES, EventLog
from latency.shown import Showing, scan_positions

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


def measure(cfg: PipelineConfig, log: EventLog) -> Budget:
    """Compute the :class:`Budget` of a finished run."""
    showing = Showing(cfg, log)
    w0 = cfg.warmup_frames
    sh = showing.refreshes(w0, cfg.frames, scan_positions(cfg))
    frame_parts, frame_done = _frame_stages(log)
    f, shape = sh.frame, sh.scan.shape
    if cfg.warp.mode == "none":
        parts = {name: frame_parts[name][f] for name in STAGES}
        parts["wait"] = parts["wait"] + (sh.segment - frame_done[f])
    else:
        w = sh.warp
        w_start, w_end = log.warp_array("start")[w], log.warp_array("end")[w]
        zero = np.zeros(shape, dtype=np.int64)
        parts = {name: zero for name in STAGES}
        parts["warp"] = w_end - w_start
        parts["wait"] = (w_start - sh.read) + (sh.segment - w_end)
    parts["sensor"] = sh.read - sh.measured
    parts["scanout"] = sh.scan - sh.segment
    parts["display"] = np.full(shape, cfg.timing.delay_ns, dtype=np.int64)
    photon = sh.photon
    view = photon - sh.measured
    action = photon - log.frame_array("action_measured")[f]
    age = photon - log.frame_array("sim_start")[f]

    ids = np.unique(f)
    dropped = int(ids.max() - ids.min() + 1 - ids.size)
    repeated = int(np.all(f[1:] == f[:-1, -1:], axis=1).sum())
    busy = log.frame_array("busy_wait")[ids]
    stages = {name: np.ascontiguousarray(parts[name]) for name in STAGES if np.any(parts[name])}
    return Budget(cfg, log, sh.vsync, photon, view, action, age, f, stages, dropped, repeated,
                  showing.missed(w0, cfg.frames), float(busy.mean()))
