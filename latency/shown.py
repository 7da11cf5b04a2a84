"""What each scanline of each measured refresh shows: which frame, through which warp, set by
which sensor sample, at which photon time.

Everything that judges a run (latency budgets, registration error on a head trace) starts from
here. :class:`Showing` prepares the event log once; :meth:`Showing.refreshes` answers for any
range of refreshes, so a long run can be measured chunk by chunk in bounded memory.

Sampled lines are given as scan positions (0 = first scanned line, see :func:`scan_positions`);
all times are int64 ns of the simulation clock. Scanout and photon times come from
:mod:`warp.pacing`, the policy the compositor itself runs.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from latency.config import PipelineConfig
from latency.errors import LatencyError
from latency.records import EventLog
from warp.pacing import VsyncClock, band_edges, band_of
from warp.panel import Completions

__all__ = ["Shown", "Showing", "shown", "scan_positions"]


def scan_positions(cfg: PipelineConfig) -> np.ndarray:
    """(K,) scan position (0 = first scanned) of each sampled line, the lines in image order
    (top to bottom, or left to right): every line, or ``report.lines`` evenly spread."""
    lines = cfg.scan_lines
    idx = np.arange(lines) if cfg.lines == 0 else np.rint(np.linspace(0, lines - 1, cfg.lines)).astype(np.int64)
    if cfg.scanout.direction in ("bottom-to-top", "right-to-left"):
        idx = lines - 1 - idx
    return idx.astype(np.int64)


@dataclass
class Shown:
    """Refreshes ``refresh`` (N,) at sampled scan positions ``positions`` (K,): arrays of int64 ns
    (ids for ``frame`` and ``warp``), (N, K) unless said otherwise.

    ``vsync``/``next_vsync`` (N,): the refresh's bounds; ``scan``/``photon``: each line's scanout
    and photon time; ``segment``: when the image the line shows started being scanned out (the
    scan start, its band's start, or a torn-in frame's end); ``frame``: the frame shown;
    ``warp``: index into ``log.warps`` of the warp that drew the line (-1: no warp);
    ``read``/``measured``: when the sample that set the line's view was read and measured;
    ``band`` (K,): each position's warp band (0 without continuous warp)."""

    refresh: np.ndarray
    vsync: np.ndarray
    next_vsync: np.ndarray
    positions: np.ndarray
    band: np.ndarray
    scan: np.ndarray
    photon: np.ndarray
    segment: np.ndarray
    frame: np.ndarray
    warp: np.ndarray
    read: np.ndarray
    measured: np.ndarray
    #: when set: ``scan[n, k] = vsync[n] + scan_offsets[period_class[n], k]`` (a refresh's scan
    #: depends only on its length, see :meth:`Showing._scan`)
    period_class: np.ndarray | None = None
    scan_offsets: np.ndarray | None = None


class Showing:
    """The event log of a finished run of ``cfg``, prepared to answer :meth:`refreshes`."""

    def __init__(self, cfg: PipelineConfig, log: EventLog) -> None:
        if not log.frames:
            raise LatencyError(cfg.path, "the model produced no frames")
        self.cfg, self.log = cfg, log
        self.clock = VsyncClock(cfg.display.refresh_hz)
        self.timing = cfg.timing
        mode = cfg.warp.mode
        self.bands = cfg.warp.bands if mode == "continuous" else 1
        if mode == "none":
            self._warp_table = None
            if cfg.present.mode == "vsync":
                present = log.frame_array("present")
                self._shown = np.flatnonzero(present >= 0)
                self._present = present[self._shown]
            else:
                end = log.frame_array("gpu_end")
                done = np.flatnonzero(end >= 0)
                order = done[np.argsort(end[done], kind="stable")]
                self._order_end = end[order]
                self._newest = np.maximum.accumulate(order) if order.size else order  # newest id done by each end
        else:
            warp_ref = log.warp_array("refresh")
            if warp_ref.size == 0:
                raise self.no_frame(cfg.warmup_frames)
            # rows from the oldest refresh the log still has warps of (a streamed run drops the
            # rest), so the table's size follows the log, not the run's length
            self._row0 = int(warp_ref.min())
            table = -np.ones((int(warp_ref.max()) - self._row0 + 2, self.bands), dtype=np.int64)
            band = log.warp_array("band")
            table[warp_ref - self._row0, band] = np.arange(len(warp_ref))
            on_time = log.warp_array("on_time").astype(bool)
            flat = table.ravel()
            self._warp_ok = ((flat >= 0) & on_time[np.maximum(flat, 0)]).reshape(table.shape)
            # what a miss shows: the one rule of the daemon and the model (warp.panel): each band
            # shows the newest of its warps complete by its deadline, a late one from the next
            end = log.warp_array("end")
            self._done = []
            for b in range(self.bands):
                idx = np.flatnonzero(band == b)
                self._done.append((idx, Completions(end[idx])))
            self._warp_table = table

    def no_frame(self, n: int) -> LatencyError:
        return LatencyError(self.cfg.path, f"refresh {n} shows no frame yet: raise run.warmup_frames")

    def missed(self, first: int, count: int) -> int:
        """How many (refresh, band) warps of refreshes ``first .. first + count - 1`` were not
        shown (late or never run)."""
        if self._warp_table is None:
            return 0
        n = np.arange(first, first + count) - self._row0
        inside = (n >= 0) & (n < len(self._warp_ok))
        return int((~self._warp_ok[n[inside]]).sum() + self.bands * (~inside).sum())

    def vsyncs(self, first: int, count: int) -> np.ndarray:
        """(count,) int64 vsync times of refreshes ``first .. first + count - 1``
        (:meth:`warp.pacing.VsyncClock.times`)."""
        return self.clock.times(np.arange(first, first + count, dtype=np.int64))

    def refreshes(self, first: int, count: int, positions: np.ndarray) -> Shown:
        """What refreshes ``first .. first + count - 1`` show at scan ``positions``.

        Where every line of a refresh shows the same image (vsync presentation without warp,
        one late warp), the per-refresh arrays (``frame``, ``warp``, ``segment``, ``read``,
        ``measured``) are (N, 1) columns broadcast along the lines (read-only, no copies)."""
        cfg, log, timing = self.cfg, self.log, self.timing
        pos = np.asarray(positions, dtype=np.int64)
        vs = self.vsyncs(first, count + 1)
        vsync, next_vsync = vs[:-1], vs[1:]
        scan, period_class, scan_offsets = self._scan(vsync, next_vsync, pos)
        scan_start = vsync + timing.vblank_ns
        shape = scan.shape
        band = band_of(pos, timing.lines, self.bands) if self.bands > 1 else np.zeros_like(pos)

        def lines(a: np.ndarray) -> np.ndarray:      # a per-refresh value along the lines
            return np.broadcast_to(a[:, None], shape)

        if self._warp_table is None:
            warp = np.broadcast_to(np.int64(-1), shape)
            if cfg.present.mode == "vsync":
                if self._shown.size == 0 or self._present[0] > vsync[0]:   # a stage longer than the warm-up
                    raise self.no_frame(first)
                pick = np.searchsorted(self._present, vsync, side="right") - 1
                fid = np.where(pick >= 0, self._shown[np.maximum(pick, 0)], -1)
                bad = fid < 0
                f = np.maximum(fid, 0)
                read, measured = lines(log.frame_array("view_read")[f]), lines(log.frame_array("view_measured")[f])
                f, bad, segment = lines(f), lines(bad), lines(scan_start)
            else:
                if self._order_end.size == 0:
                    raise self.no_frame(first)
                pick = np.searchsorted(self._order_end, scan, side="right") - 1
                fid = np.where(pick >= 0, self._newest[np.maximum(pick, 0)], -1)
                end = log.frame_array("gpu_end")
                segment = np.maximum(end[np.maximum(fid, 0)], scan_start[:, None])
                bad = fid < 0
                f = np.maximum(fid, 0)
                read, measured = log.frame_array("view_read")[f], log.frame_array("view_measured")[f]
        else:
            n = np.arange(first, first + count) - self._row0
            # per (refresh, band) first, then along the lines: a band's lines share their warp
            used, inv = np.unique(band, return_inverse=True)
            if self.bands > 1:
                deadline = timing.scan_ns(vsync[:, None], next_vsync[:, None], band_edges(timing.lines, self.bands)[None, used])
            else:
                deadline = vsync[:, None]              # a refresh's warp is due at its vsync
            wid = np.empty(deadline.shape, np.int64)
            for j, b in enumerate(used.tolist()):
                idx, done = self._done[b]
                k = done.newest(deadline[:, j])
                wid[:, j] = np.where(k >= 0, idx[np.maximum(k, 0)], -1)
            if n[0] < 0:                              # before the oldest warp: nothing shown
                wid = np.where((n < 0)[:, None], -1, wid)
            bad = wid < 0
            warp = np.maximum(wid, 0)
            fid = log.warp_array("frame")[warp]
            bad |= fid < 0
            f = np.maximum(fid, 0)
            read, measured = log.warp_array("read")[warp], log.warp_array("measured")[warp]
            if self.bands > 1:
                segment = deadline[:, inv]
            else:
                segment = lines(scan_start)
            if used.size == 1:
                warp, f, bad, read, measured = (np.broadcast_to(a, shape) for a in (warp, f, bad, read, measured))
            else:
                warp, f, bad, read, measured = (a[:, inv] for a in (warp, f, bad, read, measured))
        if bad.any():
            raise self.no_frame(first + int(np.argmax(bad.any(axis=1))))
        return Shown(np.arange(first, first + count, dtype=np.int64), vsync, next_vsync, pos, band, scan,
                     scan + timing.delay_ns, segment, f, warp, read, measured, period_class, scan_offsets)

    def _scan(self, vsync: np.ndarray, next_vsync: np.ndarray,
              pos: np.ndarray) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
        """(N, K) scanout times, and (N,) the class of each refresh's length and (C, K) each
        class's offsets from its vsync (None, None: computed directly).
        :meth:`warp.pacing.ScanTiming.scan_ns` depends on a refresh only through its start and
        its length, and a clock's periods take one or two values (floor or ceiling of 1e9 /
        rate), so each length's offsets along the lines are computed once."""
        lengths, cls = np.unique(next_vsync - vsync, return_inverse=True)
        if lengths.size > 4:
            return self.timing.scan_ns(vsync[:, None], next_vsync[:, None], pos[None, :]), None, None
        offsets = self.timing.scan_ns(np.int64(0), lengths[:, None], pos[None, :])     # (lengths, K)
        cls = cls.ravel()
        return vsync[:, None] + offsets[cls], cls, offsets

def shown(cfg: PipelineConfig, log: EventLog, first_refresh: int, count: int, positions: np.ndarray) -> Shown:
    """What refreshes ``first_refresh .. first_refresh + count - 1`` of a run show at scan
    ``positions`` (one-off; prepare a :class:`Showing` to ask for many ranges)."""
    return Showing(cfg, log).refreshes(first_refresh, count, positions)
