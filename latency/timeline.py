"""ASCII pipeline diagrams in the article's style, drawn from the event log.

Lanes ``CPU1``, ``CPU2``, ``GPU`` (``GPU1``, ``GPU2``... with alternate frame rendering),
``WARP`` and ``VID``; letters I (input), S (simulation), R (render), G (GPU), W (warp),
V (scanout); one character per millisecond, ``|`` at each vsync (each refresh period takes
``ceil(period_ms)`` characters plus its ``|``), ``-`` where a lane waits inside a period in which
it works. A character shows a stage when the stage covers its middle, or lies wholly inside it.
Under the lanes, dots span from the sensor sample that set the first scanline's view to that
scanline's photon time; the figure after them (under them when the line would pass ``width``)
is that frame's, not the run's.

A streamed pipeline (latency/streaming.py) draws its lanes in pipeline order: ``UP`` (U: the
pose that set the frame's view, from leaving the client, ``view_sent``, to the server's read,
``view_read``; with ``server.warp = "timewarp"`` the pose its server compositor sampled), the
server's game in ``CPU1``/``CPU2``/``GPU``, ``SRV`` (C: server compositor), ``ENC`` (E:
encoder), ``NET`` (N: the link down, from the first slice sent to the last slice in, so with
``encoder.slices`` > 1 it starts before ``ENC`` ends), ``DEC`` (D: first slice's decode start to
the frame decoded), then the client compositor in ``WARP`` and ``VID``. Columns follow the
client's vsync clock; each direction of the link has its own lane because one frame's pose going
up and the previous frame's image coming down overlap in time. The diagram starts at the vsync
at or before the earliest time it draws (a CPU start, a pose sent, the sensor sample).
"""

from __future__ import annotations

import math

import numpy as np

from warp.pacing import VsyncClock
from latency.metrics import Budget
from latency.records import FRAME_STAGES, STREAM_STAGES
from latency.textable import wrap

__all__ = ["render_timeline", "frames_shown", "MAX_TIMELINE_FRAMES"]

_MS = 1_000_000
#: The most frames one diagram draws: at 60 Hz, a line of about 17,000 characters.
MAX_TIMELINE_FRAMES = 1000
#: a streamed pipeline's lanes of :data:`~latency.records.STREAM_STAGES`, by lane key
_STREAM_LANES = {"up": "UP  ", "srv": "SRV ", "enc": "ENC ", "net": "NET ", "dec": "DEC "}


class _Grid:
    """Maps simulated ns to character columns, refresh by refresh, from vsync ``n0``."""

    def __init__(self, clock: VsyncClock, n0: int) -> None:
        self.clock, self.n0 = clock, n0
        self.cells = math.ceil(clock.period_ns / _MS - 1e-9)

    def refresh_of(self, t: int) -> int:
        n = self.clock.index_at_or_after(t)
        return n if self.clock.time(n) == t else n - 1

    def cell(self, n: int, i: int) -> int:
        return (n - self.n0) * (self.cells + 1) + i

    def bar(self, n: int) -> int:
        """Column of the ``|`` that ends refresh ``n``."""
        return (n - self.n0) * (self.cells + 1) + self.cells

    def col(self, t: int) -> int:
        n = self.refresh_of(t)
        return self.cell(n, min(self.cells - 1, (t - self.clock.time(n)) // _MS))

    def spans(self, a: int, b: int):
        """(refresh, cell) pairs whose interval a stage [a, b) shows in."""
        n = self.refresh_of(a)
        while self.clock.time(n) < max(b, a + 1):
            v, v1 = self.clock.time(n), self.clock.time(n + 1)
            for i in range(self.cells):
                lo = v + i * _MS
                hi = min(v + (i + 1) * _MS, v1)
                if lo >= v1:
                    break
                mid = (lo + hi) // 2
                if a <= mid < b or (lo <= a and (b <= hi or b == a) and a < hi):
                    yield n, i
            n += 1


class _Lane:
    def __init__(self, name: str) -> None:
        self.name = name
        self.marks: dict[tuple[int, int], str] = {}

    def add(self, grid: _Grid, letter: str, a: int, b: int) -> None:
        if a < 0 or b < a:
            return
        for key in grid.spans(a, b):
            self.marks[key] = letter

    def text(self, grid: _Grid) -> str:
        if not self.marks:
            return ""
        active = sorted({n for n, _ in self.marks})
        last = active[-1]
        out = []
        for n in range(grid.n0, last + 1):
            on = n in active
            out.extend(self.marks.get((n, i), "-" if on else " ") for i in range(grid.cells))
            out.append("|")
        return "".join(out)


def _first(b: Budget) -> int:
    """The first frame drawn: the first whose whole display lies in the measured window."""
    immediate = b.cfg.present.mode == "immediate" and b.cfg.warp.mode == "none"
    return int(b.frame[0, 0]) + (1 if immediate else 0)


def frames_shown(b: Budget) -> int:
    """How many consecutive frames, from the first one drawn, the measured window shows."""
    return max(0, int(b.frame.max()) - _first(b) + 1)


def render_timeline(b: Budget, frames: int = 1, width: int | None = None) -> str:
    """The diagram of ``frames`` consecutive frames, from the first one shown in the measured
    window; its caption wraps at ``width`` columns (None: one line)."""
    cfg, log = b.cfg, b.log
    clock = VsyncClock(cfg.display.refresh_hz)
    immediate = cfg.present.mode == "immediate" and cfg.warp.mode == "none"
    first = _first(b)
    ids = [i for i in range(first, first + frames) if i < len(log.frames)]
    fr = [log.frames[i] for i in ids]
    # the first line that shows it: its sample and photon time
    where = np.argwhere(b.frame == first)
    n0, k0 = (int(x) for x in where[np.argmin(b.photon[b.frame == first])])
    photon0 = int(b.photon[n0, k0])
    sample0 = photon0 - int(b.view[n0, k0])
    lat = b.view[b.frame == first] if immediate else b.view[n0][b.frame[n0] == first]
    streamed = cfg.stream is not None
    sent = [f.view_sent for f in fr if f.view_sent >= 0] if streamed else []
    start = min([f.cpu_start for f in fr] + [sample0] + sent)
    grid = _Grid(clock, max(0, clock.index_at_or_after(start + 1) - 1))
    two = cfg.cpu.threads == 2
    lanes = {"cpu1": _Lane("CPU1"), "render": _Lane("CPU2" if two else "CPU1")}
    gpus = [_Lane("GPU " if cfg.gpu.count == 1 else f"GPU{i + 1}") for i in range(cfg.gpu.count)]
    warp, vid = _Lane("WARP"), _Lane("VID ")
    link = {key: _Lane(name) for key, name in _STREAM_LANES.items()} if streamed else {}
    for f in fr:
        for _stage, lane, letter, a_name, b_name in FRAME_STAGES:
            a, e = getattr(f, a_name), getattr(f, b_name)
            target = gpus[f.gpu] if lane == "gpu" else (lanes["cpu1"] if lane == "render" and not two else lanes[lane])
            target.add(grid, letter, a, e)
        if streamed:
            for _stage, lane, letter, a_name, b_name in STREAM_STAGES:
                link[lane].add(grid, letter, getattr(f, a_name), getattr(f, b_name))
    scan = b.photon - (b.stages["display"] if "display" in b.stages else 0)
    first_refs = set()
    for i in ids:
        hit = np.argwhere(b.frame == i)
        if hit.size == 0:
            continue
        n = int(hit[0, 0])
        first_refs.add(cfg.warmup_frames + n)
        # the frame's first scanout (immediate: every line it is the newest image on)
        times = scan[b.frame == i] if immediate else scan[n][b.frame[n] == i]
        vid.add(grid, "V", int(times.min()), int(times.max()) + 1)
    for w in log.warps:
        if w.refresh in first_refs:
            warp.add(grid, "W", w.start, w.end)
    out = []
    up = [link["up"]] if streamed else []
    server = [link[k] for k in ("srv", "enc", "net", "dec")] if streamed else []
    for lane in up + [lanes["cpu1"]] + ([lanes["render"]] if two else []) + gpus + server + [warp, vid]:
        text = lane.text(grid)
        if text:
            out.append(f"{lane.name}:{text}".rstrip())
    a, z = grid.col(sample0), grid.col(photon0)
    top, bottom = lat.min() / 1e6, lat.max() / 1e6
    which = "this frame" if frames == 1 else f"frame {first}, the first drawn"
    dots = " " * (5 + a) + "." * max(1, z - a + 1)
    caption = (f"view latency {top:.1f} – {bottom:.1f} ms ({which}, first to last line showing it; the run's "
               "figures: vr-latency budget)")
    if width is None or len(dots) + 1 + len(caption) <= width:
        out.append(f"{dots} {caption}")
    else:                                   # the caption under the dots, wrapped at the terminal's width
        out.append(dots)
        out += wrap(caption, width, indent="     ")
    return "\n".join(out) + "\n"
