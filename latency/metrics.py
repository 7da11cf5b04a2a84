"""Latency figures computed from the event log, per measured refresh and sampled scanline.

For every measured refresh n and sampled scanline k:

* *photon time* = vsync + vertical blank + the line's share of active scanout, plus the
  display's processing, internal frame buffering, half the pixel switching time, and half the
  illumination window under low persistence;
* *view latency* = photon time - when the sensor measured the sample that set the line's view
  (the frame's view sample; the warp's; the band's);
* *action latency* = photon time - when the input the shown frame's simulation consumed was measured;
* *content age* = photon time - the start of the shown frame's simulation step (streamed: the
  instant the pose the server's game used left the client, as ``warpd serve --source`` counts it).

The view latency is split into stages along the path from the sample to the photon (sensor,
input, simulation, render, gpu, warp, wait, scanout, display); for every line the stage values
add up to its view latency exactly, so their means add up to the mean.

:func:`measure` gives a :class:`Budget` of whole (refreshes, lines) arrays; :func:`run_budget`
measures while the model runs, a chunk of refreshes at a time, and keeps only :class:`Figures`
(running :class:`Series` per figure), so memory does not grow with refreshes x lines. Both give
the same figures (:meth:`Budget.figures` runs the same :class:`Accumulator`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from collections.abc import Callable

from latency.config import CHUNK_CELLS, PipelineConfig
from latency.pipeline import Model, model_for
from latency.streaming import StreamTap, clamped_view_measured, unwarped_parts
from latency.records import FRAME_STAGES, EventLog
from latency.shown import Showing, Shown, scan_positions

__all__ = ["Budget", "Figures", "Series", "Accumulator", "measure", "run_budget", "STAGES", "POSITIONS", "scan_picks", "stats"]

STAGES = ("sensor", "uplink", "input", "simulation", "render", "gpu", "server_compositor", "encoder", "downlink",
          "decoder", "decoder_queue", "warp", "wait", "scanout", "display")
"""The stages of the path from a sensor sample to the photons, in order; a run reports those it
has (the streamed ones, uplink to decoder_queue, only streamed pipelines: docs/streaming.md)."""
POSITIONS = ("first", "middle", "last", "all")
"""The first, middle and last sampled line along the scan, and every sampled line."""


def scan_picks(cfg: PipelineConfig, lines: int) -> tuple[int, int, int]:
    """Columns (image order) of the first, middle and last sampled line along the scan."""
    if cfg.scanout.direction in ("bottom-to-top", "right-to-left"):
        return lines - 1, lines - 1 - lines // 2, 0
    return 0, lines // 2, lines - 1


#: Bins of a :class:`Series` histogram at most: 2 MB of counts per figure whatever the run's length.
MAX_BINS = 1 << 18


class Series:
    """Streaming figures of an int64 ns series fed chunk by chunk, in memory bounded by
    :data:`MAX_BINS`, whatever the number of values: count, exact sum (so an exact mean), exact
    min and max, and a histogram for the quantiles. The histogram's bins are ``2**shift`` ns wide,
    ``shift`` the smallest that covers the values seen in at most ``MAX_BINS`` bins (growing as
    the range grows, the counts merged, never lost): ``shift`` = 0, exact quantiles, while the
    values span less than 2**18 ns (0.26 ms); otherwise each value counts at its bin's low edge, so
    a quantile is low by less than one bin (64 ns for a 16 ms span, 256 ns for 64 ms).
    The same bins come out whether the values arrive at once or in chunks."""

    __slots__ = ("n", "total", "lo", "hi", "shift", "base", "counts")

    def __init__(self) -> None:
        self.n = 0
        self.total = 0
        self.lo = 0
        self.hi = 0
        self.shift = 0
        self.base = 0
        self.counts: np.ndarray | None = None

    def add(self, x: np.ndarray, repeat: int = 1, known: tuple[int, int, int] | None = None) -> None:
        """Add the values of ``x`` (each ``repeat`` times). ``known``: their (min, max, sum),
        when the caller has them exactly without a pass over ``x``."""
        if isinstance(x, np.ndarray) and x.ndim == 2 and x.shape[1] > 1 and x.strides[1] == 0:
            x, repeat = x[:, 0], repeat * x.shape[1]      # a row broadcast along the lines: add it once
            known = None
        x = np.asarray(x, dtype=np.int64).ravel()
        if x.size == 0:
            return
        xmin, xmax = (int(x.min()), int(x.max())) if known is None else known[:2]
        if self.counts is None:
            lo, hi = xmin, xmax
        else:
            lo, hi = min(self.lo, xmin), max(self.hi, xmax)
        shift = self.shift
        while (hi >> shift) - (lo >> shift) + 1 > MAX_BINS:
            shift += 1
        first, last = lo >> shift, hi >> shift
        counts = self.counts
        if counts is None:
            counts = np.zeros(last - first + 1, dtype=np.int64)
        elif shift != self.shift or first < self.base or last >= self.base + counts.size:
            old = counts                # the range grew: a new array, the old counts merged in
            counts = np.zeros(last - first + 1, dtype=np.int64)
            if shift == self.shift:
                counts[self.base - first:self.base - first + old.size] = old
            else:                       # merge 2**(shift - old shift) old bins into each new one
                bins = ((np.arange(old.size, dtype=np.int64) + self.base) >> (shift - self.shift)) - first
                np.add.at(counts, bins, old)
        else:
            first = self.base
        # count over the chunk's own range only: a short chunk costs little in a wide histogram
        b0 = xmin >> shift
        idx = x >> shift if shift else x - b0
        if shift:
            idx -= b0                   # in place: one array, not two
        span = (xmax >> shift) - b0 + 1
        if x.size * 16 < span:          # few values over many bins: count the bins hit, not the span
            hit, n_hit = np.unique(idx, return_counts=True)
            counts[hit + (b0 - first)] += n_hit * repeat if repeat != 1 else n_hit
        else:
            hits = np.bincount(idx, minlength=span)
            counts[b0 - first:b0 - first + span] += hits * repeat if repeat != 1 else hits
        self.counts, self.base, self.shift, self.lo, self.hi = counts, first, shift, lo, hi
        self.n += x.size * repeat
        self.total += (int(x.sum()) if known is None else known[2]) * repeat

    def order_bins(self, q: float) -> tuple[int, int, float]:
        """The one quantile definition, numpy's default (linear between order statistics): with
        h = (n - 1) q / 100, the bins (indices ``value >> shift``) of order statistics
        floor(h) and floor(h) + 1 (0-based), and the fraction h - floor(h) between them."""
        assert self.counts is not None and self.n
        h = (self.n - 1) * q / 100.0
        i = int(np.floor(h))
        cum = np.cumsum(self.counts)
        a, b = np.searchsorted(cum, [i, min(i + 1, self.n - 1)], side="right")
        return int(a) + self.base, int(b) + self.base, h - i

    def quantile(self, q: float) -> float:
        """The ``q``-th percentile (ns), linear between order statistics as numpy's default
        (:meth:`order_bins`, each value at its bin's low edge: exact while ``shift`` is 0)."""
        a, b, f = self.order_bins(q)
        xa, xb = a << self.shift, b << self.shift
        return float(xa + f * (xb - xa))

    def mean(self) -> float:
        return self.total / self.n

    def stats(self) -> dict[str, float]:
        """min, mean, p50, p99, max in ms rounded to 0.1 us."""
        return {
            "min": round(self.lo / 1e6, 4),
            "mean": round(self.mean() / 1e6, 4),
            "p50": round(self.quantile(50) / 1e6, 4),
            "p99": round(self.quantile(99) / 1e6, 4),
            "max": round(self.hi / 1e6, 4),
        }

    def box(self) -> dict[str, float]:
        """Box-plot figures (ms) for matplotlib's ``bxp``: quartiles, median, whiskers at p1/p99."""
        return {"med": self.quantile(50) / 1e6, "q1": self.quantile(25) / 1e6, "q3": self.quantile(75) / 1e6,
                "whislo": self.quantile(1) / 1e6, "whishi": self.quantile(99) / 1e6, "fliers": []}


def stats(x_ns: np.ndarray) -> dict[str, float]:
    """min, mean, p50, p99, max of an ns array, in ms rounded to 0.1 us (see :class:`Series`)."""
    s = Series()
    s.add(x_ns)
    return s.stats()


@dataclass
class Budget:
    """The measured figures of a run (or of a range of its refreshes): (refreshes, lines) int64
    ns arrays and counters. Frame ids in ``frame`` index ``log``'s frame arrays."""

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
    warp: np.ndarray | None = None   # (N, K) index into ``log``'s warps of each line's warp (-1: none)
    #: (cls (N,), offsets (C, K)) when every line of a refresh shows one image: then ``view``,
    #: ``action``, ``age`` and ``stages["scanout"]`` are each a value per refresh plus the line's
    #: scan offset, ``x[n, k] = x[n, 0] + offsets[cls[n], k] - offsets[cls[n], 0]`` (so their
    #: min, max and sum need no pass over the lines; :class:`Accumulator` uses it)
    lines_from: tuple[np.ndarray, np.ndarray] | None = None

    def positions(self, x: np.ndarray) -> dict[str, np.ndarray]:
        """First, middle and last sampled line along the scan, and every sampled line."""
        a, m, z = scan_picks(self.cfg, x.shape[1])
        return {"first": x[:, a], "middle": x[:, m], "last": x[:, z], "all": x.ravel()}

    def summary(self, x: np.ndarray) -> dict[str, dict[str, float]]:
        return {p: stats(v) for p, v in self.positions(x).items()}

    def figures(self) -> "Figures":
        """This budget's :class:`Figures`, computed as a streamed run computes them."""
        acc = Accumulator(self.cfg, self.view.shape[1])
        acc.add(self, 0)
        acc.warps_missed = self.warps_missed
        return acc.figures(head=self)


@dataclass
class Figures:
    """What a report needs of a run, however long: summaries (ms) instead of arrays.

    ``view``, ``action``, ``age``: position -> :func:`stats` (``first``/``middle``/``last`` are the
    first, middle and last sampled line along the scan, ``all`` every sampled line); ``stages``:
    name -> {``first``, ``middle``, ``last``, ``all``: mean ms, ``p99``: ms over every line};
    ``bands``: box-plot figures of the view latency per group of sampled lines (image order);
    ``head``: the full :class:`Budget` of the first refreshes (timeline, Gantt chart)."""

    cfg: PipelineConfig
    refreshes: int
    lines: int
    view: dict[str, dict[str, float]]
    action: dict[str, dict[str, float]]
    age: dict[str, dict[str, float]]
    stages: dict[str, dict[str, float]]
    bands: list[dict[str, float]]
    frames_dropped: int
    frames_repeated: int
    warps_missed: int
    busy_wait_ns: float
    head: Budget | None = None
    #: a streamed run's ALVR statistics and counts (:meth:`latency.streaming.StreamTap.result`)
    stream: dict | None = None


PLOT_BANDS = 8


class Accumulator:
    """Running figures of a run's refreshes, fed a chunk :class:`Budget` at a time; memory bounded
    by the number of figures (and one bit per frame for the frames shown), not by refreshes."""

    def __init__(self, cfg: PipelineConfig, lines: int, bands: bool = True) -> None:
        self.cfg, self.lines = cfg, lines
        self.series = {m: {p: Series() for p in POSITIONS} for m in ("view", "action", "age")}
        self.stage_sums: dict[str, dict[str, int]] = {}
        self.stage_all: dict[str, Series] = {}
        self.groups = np.array_split(np.arange(lines), min(PLOT_BANDS, lines)) if bands else []
        self.band_series = [Series() for _ in self.groups]
        self.refreshes = 0
        self.shown = np.zeros(1024, dtype=bool)     # frame id -> shown by some measured line
        self.first_id = -1
        self.last_id = -1
        self.busy_total = 0
        self.repeated = 0
        self.prev_last = None                       # the previous chunk's last line's frame
        self.warps_missed = 0

    def add(self, b: Budget, frame_base: int) -> None:
        """Add chunk ``b`` whose frame ids are ``b.frame + frame_base``."""
        pick = scan_picks(self.cfg, self.lines)
        for m, x in (("view", b.view), ("action", b.action), ("age", b.age)):
            ser = self.series[m]
            for p, k in zip(POSITIONS, pick):
                ser[p].add(x[:, k])
            ser["all"].add(x, known=_known(x, b.lines_from))
        for name, x in b.stages.items():
            sums = self.stage_sums.setdefault(name, dict.fromkeys(POSITIONS, 0))
            for p, k in zip(POSITIONS, pick):
                sums[p] += int(x[:, k].sum())
            series = self.stage_all.setdefault(name, Series())
            if x.strides[1] == 0:                   # the same for every line of a refresh
                sums["all"] += int(x[:, 0].sum()) * self.lines
                series.add(x)
            elif name == "scanout" and (per_class := _scanout_rows(x, b.lines_from)) is not None:
                # a refresh's scanout depends only on its length class: each class's row of
                # values, added once per refresh of that class (the same multiset of values)
                for line, count in per_class:
                    sums["all"] += int(line.sum()) * count
                    series.add(line, repeat=count)
            else:
                sums["all"] += int(x.sum())
                series.add(x)
        for g, ser in zip(self.groups, self.band_series):
            ser.add(b.view[:, g])
        n = b.view.shape[0]
        self.refreshes += n
        f = _per_refresh(b.frame)
        lo, hi = int(f.min()) + frame_base, int(f.max()) + frame_base
        if hi >= self.shown.size:
            self.shown = np.concatenate([self.shown, np.zeros(max(hi + 1, 2 * self.shown.size) - self.shown.size, bool)])
        before = self.shown[lo:hi + 1].copy()
        self.shown[f.ravel() + frame_base] = True
        new = np.flatnonzero(self.shown[lo:hi + 1] & ~before) + lo      # ids shown for the first time
        self.busy_total += int(b.log.frame_array("busy_wait")[new - frame_base].sum())
        self.first_id = lo if self.first_id < 0 else min(self.first_id, lo)
        self.last_id = max(self.last_id, hi)
        last = f[:, -1:] + frame_base
        self.repeated += int(np.all(f[1:] + frame_base == last[:-1], axis=1).sum())
        if self.prev_last is not None:
            self.repeated += int(np.all(f[0] + frame_base == self.prev_last))
        self.prev_last = int(last[-1, 0])

    def figures(self, head: Budget | None = None) -> Figures:
        shown = int(self.shown.sum())
        total = self.refreshes * self.lines

        def stage(name: str) -> dict[str, float]:
            sums = self.stage_sums[name]
            out = {p: round(sums[p] / (total if p == "all" else self.refreshes) / 1e6, 4) for p in POSITIONS}
            out["p99"] = self.stage_all[name].stats()["p99"]
            return out

        return Figures(
            cfg=self.cfg, refreshes=self.refreshes, lines=self.lines,
            view={p: s.stats() for p, s in self.series["view"].items()},
            action={p: s.stats() for p, s in self.series["action"].items()},
            age={p: s.stats() for p, s in self.series["age"].items()},
            stages={name: stage(name) for name in STAGES if name in self.stage_sums and self.stage_all[name].hi > 0},
            bands=[s.box() for s in self.band_series],
            frames_dropped=self.last_id - self.first_id + 1 - shown,
            frames_repeated=self.repeated,
            warps_missed=self.warps_missed,
            busy_wait_ns=self.busy_total / shown,
            head=head,
        )


def _known(x: np.ndarray, lines_from: tuple[np.ndarray, np.ndarray] | None) -> tuple[int, int, int] | None:
    """(min, max, sum) of ``x`` (N, K) from its first column and the scan offsets, when
    ``x[n, k] = x[n, 0] + offsets[cls[n], k] - offsets[cls[n], 0]`` (see :attr:`Budget.lines_from`),
    exact, without a pass over the lines; None otherwise."""
    if lines_from is None or x.strides[1] == 0:
        return None
    cls, offsets = lines_from
    rel = offsets - offsets[:, :1]                  # (C, K): each line's offset from the first
    r = x[:, 0]
    lo = hi = None
    total = 0
    for c in range(len(offsets)):
        rows = r[cls == c]
        if rows.size == 0:
            continue
        a, b = int(rows.min()) + int(rel[c].min()), int(rows.max()) + int(rel[c].max())
        lo, hi = (a, b) if lo is None else (min(lo, a), max(hi, b))
        total += int(rows.sum()) * rel.shape[1] + rows.size * int(rel[c].sum())
    return lo, hi, total


def _scanout_rows(x: np.ndarray, lines_from: tuple[np.ndarray, np.ndarray] | None) -> list[tuple[np.ndarray, int]] | None:
    """The scanout stage ``x`` (N, K) as (row of K values, how many refreshes have it) per scan
    length class, when every refresh of a class starts its image at the same offset from its
    vsync (then its row is the class's scan offsets less that start); None otherwise."""
    if lines_from is None:
        return None
    cls, offsets = lines_from
    start = offsets[cls, 0] - x[:, 0]                 # when the image's scanout starts, after the vsync
    out = []
    for c, count in enumerate(np.bincount(cls, minlength=len(offsets)).tolist()):
        if count:
            s = start[cls == c]
            if np.any(s != s[0]):
                return None
            out.append((offsets[c] - s[0], count))
    return out


def _per_refresh(x: np.ndarray) -> np.ndarray:
    """``x`` (N, K), or its (N, 1) first column when it is one value per refresh broadcast along
    the lines (what :class:`latency.shown.Shown` gives where a refresh shows one image): the same
    set of values per row, without K copies."""
    return x[:, :1] if x.ndim == 2 and x.shape[1] > 1 and x.strides[1] == 0 else x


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


def one_image_per_refresh(cfg: PipelineConfig) -> bool:
    """Whether every line of a refresh shows the same image (frame, warp, segment start): vsync
    presentation without warp, or one late warp per refresh (tests/latency/test_report.py checks
    it against what each line shows)."""
    return cfg.warp.mode == "late" or (cfg.warp.mode == "none" and cfg.present.mode == "vsync")


def _budget(cfg: PipelineConfig, log: EventLog, sh: Shown, warps_missed: int) -> Budget:
    """The :class:`Budget` of the refreshes ``sh`` answers for (frame ids: positions in ``log``)."""
    f, shape = sh.frame, sh.scan.shape
    # One image per refresh (no tear, no bands): everything but the scanout is the same for every
    # line of a refresh, so it is computed per refresh and broadcast along the lines (no copies).
    uniform = one_image_per_refresh(cfg)
    if uniform:
        def rows(a: np.ndarray) -> np.ndarray:
            return a[:, :1]

        def lines(a: np.ndarray) -> np.ndarray:
            return np.broadcast_to(a, shape)
    else:
        def rows(a: np.ndarray) -> np.ndarray:
            return a

        def lines(a: np.ndarray) -> np.ndarray:
            return a
    fr, seg, read, measured = rows(f), rows(sh.segment), rows(sh.read), rows(sh.measured)
    if cfg.warp.mode == "none":
        frame_parts, frame_done = _frame_stages(log)
        parts = {name: frame_parts[name][fr] for name in STAGES}
        parts["wait"] = parts["wait"] + (seg - frame_done[fr])
    elif cfg.stream is not None and cfg.stream.client_warp == "none":
        # the view is the frame's: its whole path
        frame_parts, frame_done = _frame_stages(log)
        parts = {name: frame_parts[name][fr] for name in STAGES}
        parts["_cursor"] = frame_done[fr]
        parts = unwarped_parts(log, rows(sh.warp), fr, seg, parts)
    else:
        w = rows(sh.warp)
        if cfg.stream is not None:          # a clamped refresh's view stands for less than its sample
            measured = clamped_view_measured(cfg, log, w, measured)
        w_start, w_end = log.warp_array("start")[w], log.warp_array("end")[w]
        zero = np.zeros(w.shape, dtype=np.int64)
        parts = {name: zero for name in STAGES}
        parts["warp"] = w_end - w_start
        parts["wait"] = (w_start - read) + (seg - w_end)
    parts["sensor"] = read - measured
    parts["display"] = np.full(fr.shape, cfg.timing.delay_ns, dtype=np.int64)
    parts = {name: lines(x) for name, x in parts.items()}
    parts["scanout"] = sh.scan - sh.segment
    photon = sh.photon
    view = photon - measured
    action = photon - log.frame_array("action_measured")[fr]
    age = photon - log.frame_array("game_sent" if cfg.stream is not None else "sim_start")[fr]

    fl = _per_refresh(f)
    f_min = int(fl.min())
    seen = np.zeros(int(fl.max()) - f_min + 1, dtype=bool)      # np.unique(f), without sorting
    seen[fl.ravel() - f_min] = True
    ids = np.flatnonzero(seen) + f_min
    dropped = int(ids.max() - ids.min() + 1 - ids.size)
    repeated = int(np.all(fl[1:] == fl[:-1, -1:], axis=1).sum())
    busy = log.frame_array("busy_wait")[ids]
    # one image per refresh, and the scan's offsets known: view, action, age and scanout are a
    # value per refresh plus the line's scan offset (the Accumulator's min, max and sums use it)
    lines_from = (sh.period_class, sh.scan_offsets) if uniform and sh.scan_offsets is not None else None
    stages = {name: parts[name] for name in STAGES if np.any(parts[name][:, :1] if uniform and name != "scanout" else parts[name])}
    return Budget(cfg, log, sh.vsync, photon, view, action, age, f, stages, dropped, repeated,
                  warps_missed, float(busy.mean()), sh.warp, lines_from)


def measure(cfg: PipelineConfig, log: EventLog) -> Budget:
    """Compute the :class:`Budget` of a finished run (every measured refresh in memory)."""
    showing = Showing(cfg, log)
    w0 = cfg.warmup_frames
    sh = showing.refreshes(w0, cfg.frames, scan_positions(cfg))
    return _budget(cfg, log, sh, showing.missed(w0, cfg.frames))


#: Refreshes kept whole (arrays and records) for the timeline and the Gantt chart.
HEAD = 2048


def _window(log: EventLog) -> EventLog:
    """The records ``log`` still holds as a log of their own whose frame ids count from
    ``log.frame_base`` (what :class:`latency.shown.Showing` indexes by): the warps' frame column
    is rebased to match. Shares the record lists; nothing is copied but the arrays."""
    win = EventLog(frames=log.frames, warps=log.warps, end_ns=log.end_ns)
    if log.frame_base and log.warps:
        wf = win.warp_array("frame")          # the window's own cached column: rebased in place
        wf[wf >= 0] -= log.frame_base
    return win


def run_budget(cfg: PipelineConfig, progress: Callable[[float], None] | None = None,
               chunk: int | None = None, head: int = HEAD,
               on_chunk: Callable[[Budget, int, int], None] | None = None, bands: bool = False) -> Figures:
    """Simulate ``cfg`` and measure it as it runs, ``chunk`` refreshes at a time, dropping the
    records of measured refreshes: memory stays bounded by the chunk and the figures, not by the
    run's length (``chunk`` default: :data:`latency.config.CHUNK_CELLS` cells at a time). The same
    figures as ``measure(cfg, simulate(cfg)).figures()``.
    ``on_chunk(budget, frame_base, first_refresh)`` sees each chunk's arrays before they go;
    ``bands``: also the view latency per group of lines (``Figures.bands``, for ``--plot``)."""
    model = model_for(cfg)
    log, clock = model.log, model.clock
    tap = StreamTap(cfg) if cfg.stream is not None else None
    pos = scan_positions(cfg)
    acc = Accumulator(cfg, pos.size, bands=bands)
    chunk = chunk or max(1, CHUNK_CELLS // pos.size)
    w0, end = cfg.warmup_frames, cfg.warmup_frames + cfg.frames
    first_budget: Budget | None = None
    n = w0
    while n < end:
        m = min(n + chunk, end)
        model.run_until(clock.time(m + 1) + 1)
        win = _window(log)
        showing = Showing(cfg, win)
        sh = showing.refreshes(n, m - n, pos)
        b = _budget(cfg, win, sh, 0)
        acc.warps_missed += showing.missed(n, m - n)
        acc.add(b, log.frame_base)
        if tap is not None:
            tap.chunk(b, log.frame_base, n)
        if on_chunk is not None:
            on_chunk(b, log.frame_base, n)
        if first_budget is None:        # nothing dropped yet: ids are ids, the log is whole so far
            k = min(head, m - n)
            first_budget = Budget(cfg, EventLog(list(log.frames), list(log.warps), log.end_ns), b.vsync[:k],
                                  b.photon[:k], b.view[:k], b.action[:k], b.age[:k], b.frame[:k],
                                  {name: x[:k] for name, x in b.stages.items()}, 0, 0, 0, 0.0, b.warp[:k])
        # keep what later refreshes can still show: frames from the oldest the last refresh shows
        # (shown frames only get newer, tests/latency/test_properties.py), warps from its oldest
        keep_frame = log.frame_base + int(sh.frame[-1].min())
        keep_warp = log.warp_base + int(sh.warp[-1].min()) if cfg.warp.mode != "none" else 0
        log.drop(keep_frame, keep_warp)
        if progress is not None:
            progress((m - w0) / cfg.frames)
        n = m
    figures = acc.figures(head=first_budget)
    if tap is not None:
        figures.stream = tap.result()
    return figures
