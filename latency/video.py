"""High-speed video of a head (or a moving marker) and the display it drives, read frame by frame
(PyAV) into two signals for :func:`latency.onsets.align` (``vr-latency measure-video``).

Two regions of the frame, ``X,Y,W,H`` in pixels (X, Y the top-left corner, row 0 the top):

* ``--motion``: a bright marker on the moving head; its position is the centroid of the
  region's pixels brighter than ``level``, weighted by how much brighter, along ``x`` or ``y``
  (pixels, from the region's left or top edge);
* ``--display``: the same for a marker the display draws (``marker``), or the region's mean
  luma (``brightness``, for a pattern whose brightness follows the head).

Pixels are the decoder's luma plane (Y of YUV, 0-255), read in place. A frame's time is its
presentation timestamp; a rolling shutter reads row ``y`` ``readout * y / height`` later than row
0, so each region is timed at its own middle row (``readout_ns``, 0: a global shutter).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from latency.errors import LatencyError

__all__ = ["DEFAULT_LEVEL", "DISPLAY_KINDS", "Region", "VideoSignals", "parse_region", "read_video"]

DISPLAY_KINDS = ("marker", "brightness")
DEFAULT_LEVEL = 128
"""Luma above which a pixel belongs to a marker (0-255)."""


@dataclass(frozen=True)
class Region:
    x: int
    y: int
    w: int
    h: int
    name: str

    @property
    def middle_row(self) -> float:
        return self.y + (self.h - 1) / 2


def parse_region(text: str, name: str) -> Region:
    """``X,Y,W,H`` (non-negative integers, W and H at least 1) → Region (LatencyError naming ``name``)."""
    parts = text.split(",")
    try:
        x, y, w, h = (int(p) for p in parts)
    except ValueError:
        raise LatencyError(name, f"expected X,Y,W,H in pixels (e.g. 100,40,200,80), got {text!r}") from None
    if x < 0 or y < 0 or w < 1 or h < 1:
        raise LatencyError(name, f"need X, Y >= 0 and W, H >= 1, got {text!r}")
    return Region(x, y, w, h, name)


@dataclass(frozen=True)
class VideoSignals:
    """Per decoded frame: ``t_ns`` (presentation time), ``motion`` (px), ``display`` (px or
    luma), the axes read, the frame rate and size, and each region's rolling-shutter offset (ns)."""

    t_ns: np.ndarray
    motion: np.ndarray
    display: np.ndarray
    motion_axis: str
    display_axis: str | None
    fps: float
    size: tuple[int, int]
    motion_offset_ns: int
    display_offset_ns: int

    @property
    def frames(self) -> int:
        return int(self.t_ns.size)


def _centroids(block: np.ndarray, level: int) -> tuple[float, float]:
    """(x, y) centroid of ``block``'s pixels above ``level``, weighted by luma - level; NaN when none.
    Only the bounding box of the pixels above the level is summed (its rows' and columns' maxima
    find it: two cheap passes; every pixel outside it weighs 0, so the centroid is the same), and
    in it one pass in uint8 clamps to the level; the sums subtract it back:
    ``sum(max(v, l)) - n l``."""
    lv = np.uint8(level)
    rows_lit = np.flatnonzero(block.max(axis=1) > lv)
    if rows_lit.size == 0:
        return np.nan, np.nan
    cols_lit = np.flatnonzero(block.max(axis=0) > lv)
    r0, r1, c0, c1 = int(rows_lit[0]), int(rows_lit[-1]) + 1, int(cols_lit[0]), int(cols_lit[-1]) + 1
    clamped = np.maximum(block[r0:r1, c0:c1], lv)
    h, w = clamped.shape
    cols = clamped.sum(axis=0, dtype=np.int64) - level * h
    total = int(cols.sum())
    rows = clamped.sum(axis=1, dtype=np.int64) - level * w
    return c0 + float(cols @ np.arange(w)) / total, r0 + float(rows @ np.arange(h)) / total


def _fill(x: np.ndarray, name: str) -> np.ndarray:
    """Frames without a marker take the neighbouring frames' values (linear); none at all: error."""
    bad = np.isnan(x)
    if bad.all():
        raise LatencyError(name, "no marker brighter than the level in any frame (move the region, or lower --level)")
    if bad.any():
        i = np.arange(x.size)
        x = x.copy()
        x[bad] = np.interp(i[bad], i[~bad], x[~bad])
    return x


def read_video(path: str, motion: Region, display: Region, *, axis: str | None = None, display_kind: str = "marker",
               level: int = DEFAULT_LEVEL, readout_ns: int = 0,
               progress: Callable[[float], None] | None = None) -> VideoSignals:
    """Decode ``path`` and read both regions in every frame. LatencyError (one line, naming the
    file or the region) for a file that is not a video, a region outside the frame, too few frames."""
    import av

    from devices.files import file_problem

    if display_kind not in DISPLAY_KINDS:
        raise LatencyError("--display-kind", f"must be marker or brightness, got {display_kind!r}")
    if axis not in (None, "x", "y"):
        raise LatencyError("--axis", f"must be x or y, got {axis!r}")
    if (problem := file_problem(Path(path), "video")):
        raise LatencyError(path, problem)
    try:
        container = av.open(path)
    except (av.error.FFmpegError, OSError, UnicodeDecodeError, ValueError) as err:
        raise LatencyError(path, f"not a video PyAV can read ({type(err).__name__})") from None
    try:
        if not container.streams.video:
            raise LatencyError(path, "has no video stream")
        stream = container.streams.video[0]
        stream.thread_type = "AUTO"
        rate = stream.average_rate or stream.guessed_rate
        if not rate:
            raise LatencyError(path, "the video stream has no frame rate")
        fps = float(rate)
        width, height = stream.codec_context.width, stream.codec_context.height
        for r in (motion, display):
            if r.x + r.w > width or r.y + r.h > height:
                raise LatencyError(r.name, f"{r.x},{r.y},{r.w},{r.h} is outside the {width}x{height} frame")
        total = stream.frames or (int(float(stream.duration * stream.time_base) * fps) if stream.duration else 0)
        times, mx, my, dx, dy, db = [], [], [], [], [], []
        brightness = display_kind == "brightness"
        n = 0
        try:
            for frame in container.decode(stream):
                plane = frame.planes[0]
                y = np.frombuffer(plane, np.uint8).reshape(-1, plane.line_size)
                m = y[motion.y:motion.y + motion.h, motion.x:motion.x + motion.w]
                d = y[display.y:display.y + display.h, display.x:display.x + display.w]
                a, b = _centroids(m, level)
                mx.append(a)
                my.append(b)
                if brightness:
                    db.append(float(d.mean()))
                else:
                    a, b = _centroids(d, level)
                    dx.append(a)
                    dy.append(b)
                times.append(frame.time if frame.time is not None else n / fps)
                n += 1
                if progress is not None and total and n % 64 == 0:
                    progress(min(1.0, n / total))
        except av.error.FFmpegError as err:
            if n == 0:
                raise LatencyError(path, f"not a video PyAV can decode ({type(err).__name__})") from None
            # a file cut short: measure the frames decoded
    finally:
        container.close()
    if n < 8:
        raise LatencyError(path, f"too few frames to measure: {n}")
    t_ns = np.rint(np.asarray(times, dtype=np.float64) * 1e9).astype(np.int64)
    mx, my = np.asarray(mx), np.asarray(my)
    mx, my = _fill(mx, motion.name), _fill(my, motion.name)
    m_axis = axis or ("x" if np.nanstd(mx) >= np.nanstd(my) else "y")
    msig = mx if m_axis == "x" else my
    if brightness:
        dsig, d_axis = np.asarray(db), None
    else:
        dx, dy = _fill(np.asarray(dx), display.name), _fill(np.asarray(dy), display.name)
        d_axis = axis or ("x" if dx.std() >= dy.std() else "y")
        dsig = dx if d_axis == "x" else dy
    def offset(r: Region) -> int:
        return round(readout_ns * r.middle_row / height)

    return VideoSignals(t_ns, msig, dsig, m_axis, d_axis, fps, (width, height), offset(motion), offset(display))
