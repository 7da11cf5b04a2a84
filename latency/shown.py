"""TEMPORARY stand-in for main's latency/shown.py (the lead's "pacing:" commits replace it at merge).

The API of /work/wt/notes/FOUNDATION.md, computed as latency/metrics.py computes its budget.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from latency.config import PipelineConfig
from latency.errors import LatencyError
from latency.records import EventLog
from warp.pacing import VsyncClock, band_of

__all__ = ["Shown", "shown", "scan_positions"]


def scan_positions(cfg: PipelineConfig) -> np.ndarray:
    lines = cfg.scan_lines
    idx = np.arange(lines) if cfg.lines == 0 else np.rint(np.linspace(0, lines - 1, cfg.lines)).astype(np.int64)
    if cfg.scanout.direction in ("bottom-to-top", "right-to-left"):
        idx = lines - 1 - idx
    return idx


@dataclass
class Shown:
    refresh: np.ndarray
    vsync: np.ndarray
    scan: np.ndarray
    photon: np.ndarray
    segment: np.ndarray
    frame: np.ndarray
    warp: np.ndarray
    read: np.ndarray
    measured: np.ndarray


def _no_frame(cfg, n):
    return LatencyError(cfg.path, f"refresh {n} shows no frame yet: raise run.warmup_frames")


def shown(cfg: PipelineConfig, log: EventLog, first_refresh: int, count: int, positions: np.ndarray) -> Shown:
    clock = VsyncClock(cfg.display.refresh_hz)
    timing = cfg.timing
    n_idx = np.arange(first_refresh, first_refresh + count + 1, dtype=np.int64)
    vs = np.array([clock.time(int(n)) for n in n_idx], dtype=np.int64)
    vsync, nxt = vs[:-1], vs[1:]
    pos = np.asarray(positions, dtype=np.int64)
    scan = timing.scan_ns(vsync[:, None], nxt[:, None], pos[None, :])
    photon = scan + timing.delay_ns
    scan_start = vsync + cfg.scanout.vblank_ns
    shape = scan.shape
    lines = cfg.scan_lines
    mode = cfg.warp.mode
    wid = np.full(shape, -1, dtype=np.int64)
    if mode == "none":
        if cfg.present.mode == "vsync":
            present = log.frame_array("present")
            ok = np.flatnonzero(present >= 0)
            if ok.size == 0 or present[ok[0]] > vsync[0]:
                raise _no_frame(cfg, first_refresh)
            pick = np.searchsorted(present[ok], vsync, side="right") - 1
            fid = np.where(pick >= 0, ok[np.maximum(pick, 0)], -1)
            fid = np.broadcast_to(fid[:, None], shape).copy()
            seg = np.broadcast_to(scan_start[:, None], shape).copy()
        else:
            end = log.frame_array("gpu_end")
            done = np.flatnonzero(end >= 0)
            if done.size == 0:
                raise _no_frame(cfg, first_refresh)
            order = done[np.argsort(end[done], kind="stable")]
            newest = np.maximum.accumulate(order)
            pick = np.searchsorted(end[order], scan, side="right") - 1
            fid = np.where(pick >= 0, newest[np.maximum(pick, 0)], -1)
            seg = np.maximum(end[np.maximum(fid, 0)], scan_start[:, None])
        bad = fid < 0
        f = np.maximum(fid, 0)
        read = log.frame_array("view_read")[f]
        measured = log.frame_array("view_measured")[f]
    else:
        warp_ref = log.warp_array("refresh")
        if warp_ref.size == 0:
            raise _no_frame(cfg, first_refresh)
        warp_band = log.warp_array("band")
        bands = cfg.warp.bands if mode == "continuous" else 1
        table = -np.ones((int(warp_ref.max()) + 2, bands), dtype=np.int64)
        table[warp_ref, warp_band] = np.arange(len(warp_ref))
        on_time = log.warp_array("on_time").astype(bool)
        flat = table.ravel()
        ok = np.where((flat >= 0) & on_time[np.maximum(flat, 0)], flat, -1)
        idx = np.arange(ok.size)
        last_ok = np.maximum.accumulate(np.where(ok >= 0, idx, -1))
        filled = np.where(last_ok >= 0, flat[np.maximum(last_ok, 0)], -1).reshape(table.shape)
        band = band_of(pos, lines, bands) if bands > 1 else np.zeros_like(pos)
        if n_idx[-2] >= filled.shape[0]:
            raise _no_frame(cfg, int(n_idx[-2]))
        wid = filled[n_idx[:-1][:, None], band[None, :]]
        bad = wid < 0
        wi = np.maximum(wid, 0)
        fid = log.warp_array("frame")[wi]
        bad |= fid < 0
        f = np.maximum(fid, 0)
        read, measured = log.warp_array("read")[wi], log.warp_array("measured")[wi]
        deadline = log.warp_array("deadline")[wi]
        seg = np.maximum(scan_start[:, None] + (band[None, :] * (nxt - vsync - cfg.scanout.vblank_ns)[:, None]) // bands, deadline) if bands > 1 else np.broadcast_to(scan_start[:, None], shape).copy()
    if bad.any():
        raise _no_frame(cfg, int(n_idx[np.argmax(bad.any(axis=1))]))
    return Shown(n_idx[:-1], vsync, scan, photon, seg, f, wid, read, measured)
