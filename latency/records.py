"""The simulation's event log as flat typed records (one per rendered frame, one per warp).

Every time is an integer of simulated nanoseconds; -1 means "did not happen". Metrics,
timelines and plots are computed from these records only.
"""

from __future__ import annotations

import gc
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field, fields
from operator import attrgetter

import numpy as np

__all__ = ["FrameRecord", "WarpRecord", "EventLog", "FRAME_STAGES", "STREAM_STAGES", "FRAME_FIELDS", "WARP_FIELDS", "no_cyclic_gc"]

# each stage a frame goes through, in order: its name, lane, diagram letter, start and end fields
FRAME_STAGES: tuple[tuple[str, str, str, str, str], ...] = (  # (stage, lane, letter, start, end)
    ("input", "cpu1", "I", "input_start", "input_end"),
    ("simulation", "cpu1", "S", "sim_start", "sim_end"),
    ("input", "cpu1", "I", "late_start", "late_end"),
    ("input", "render", "I", "rinput_start", "rinput_end"),
    ("render", "render", "R", "render_start", "render_end"),
    ("input", "gpu", "I", "ginput_start", "ginput_end"),
    ("gpu", "gpu", "G", "gpu_start", "gpu_end"),
)

# a streamed frame's stages outside the server's CPU and GPU, in pipeline order, same columns:
# the pose that set its view going up, then the server compositor, encoder, link down, decoder
STREAM_STAGES: tuple[tuple[str, str, str, str, str], ...] = (  # (stage, lane, letter, start, end)
    ("uplink", "up", "U", "view_sent", "view_read"),
    ("server_compositor", "srv", "C", "sc_start", "sc_end"),
    ("encoder", "enc", "E", "enc_start", "enc_end"),
    ("downlink", "net", "N", "net_start", "net_end"),
    ("decoder", "dec", "D", "dec_start", "dec_end"),
)


@dataclass(slots=True)
class FrameRecord:
    """One frame through CPU and GPU. ``action_*``: the input the simulation consumed;
    ``view_*``: the input that set the rendered view (read time, and when it was measured)."""

    id: int
    cpu_start: int = -1
    input_start: int = -1
    input_end: int = -1
    sim_start: int = -1
    sim_end: int = -1
    late_start: int = -1
    late_end: int = -1
    busy_wait: int = 0
    rinput_start: int = -1
    rinput_end: int = -1
    render_start: int = -1
    render_end: int = -1
    ginput_start: int = -1
    ginput_end: int = -1
    gpu: int = 0
    gpu_start: int = -1
    gpu_end: int = -1
    present: int = -1
    action_read: int = -1
    action_measured: int = -1
    view_read: int = -1
    view_measured: int = -1
    # streamed pipelines only (latency/streaming.py): the client time the view's pose left the
    # client, and the display time it was predicted to (-1: sent as sampled); the game's own view
    # sample (before a server time warp replaced it); the server compositor, encoder, link (first
    # slice sent, last slice in), decoder; lost: 1 when skipped
    view_sent: int = -1
    view_target: int = -1
    game_read: int = -1
    game_sent: int = -1
    game_measured: int = -1
    sc_start: int = -1
    sc_end: int = -1
    enc_start: int = -1
    enc_end: int = -1
    net_start: int = -1
    net_end: int = -1
    dec_start: int = -1
    dec_end: int = -1
    lost: int = 0
    retransmits: int = 0


@dataclass(slots=True)
class WarpRecord:
    """One warp (late: one per refresh; continuous: one per band): when it read the sensor,
    what that sample measured, when it ran, which frame it warped (-1: none yet), and whether
    it met its deadline (the vsync, or its band's scanout)."""

    refresh: int
    band: int
    read: int
    measured: int
    start: int
    end: int
    deadline: int
    frame: int
    on_time: bool
    #: a streamed client's warp of a frame older than client.max_warp_ms: 0 no, 1 held, 2 clamped, 3 black
    stale: int = 0


FRAME_FIELDS = tuple(f.name for f in fields(FrameRecord))
WARP_FIELDS = tuple(f.name for f in fields(WarpRecord))
_FRAME_SET, _WARP_SET = frozenset(FRAME_FIELDS), frozenset(WARP_FIELDS)


@contextmanager
def no_cyclic_gc() -> Iterator[None]:
    """Pause the cyclic garbage collector: records hold no reference cycles, but with hundreds of
    thousands of them alive every collection rescans them all (a third of a long run's time)."""
    enabled = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if enabled:
            gc.enable()


def _column(records: list, name: str) -> np.ndarray:
    """One field of every record as an int64 array (booleans as 0/1)."""
    with no_cyclic_gc():
        return np.fromiter(map(attrgetter(name), records), dtype=np.int64, count=len(records))


@dataclass
class EventLog:
    """Everything the model logged: frames by id, warps in time order, and the run's bounds.
    ``frame_array``/``warp_array`` give one field of every record as an int64 column, each field
    built when first asked for (a measurement reads a few of the frame fields) and cached until
    the log grows."""

    frames: list[FrameRecord] = field(default_factory=list)
    warps: list[WarpRecord] = field(default_factory=list)
    end_ns: int = 0
    #: ids of the records dropped from the front (streamed measuring, :meth:`drop`): frame id i is
    #: ``frames[i - frame_base]``, warp number j is ``warps[j - warp_base]``
    frame_base: int = 0
    warp_base: int = 0
    _cache: dict = field(default_factory=dict, repr=False, compare=False)

    def _column(self, kind: str, records: list, name: str) -> np.ndarray:
        hit = self._cache.get((kind, name))
        if hit is None or hit[0] != len(records):
            hit = self._cache[kind, name] = (len(records), _column(records, name))
        return hit[1]

    def drop(self, frames_before: int, warps_before: int) -> None:
        """Forget frames with id < ``frames_before`` and warps numbered < ``warps_before`` (already
        measured: memory stays bounded over a long run). The arrays then cover the records left,
        indexed by id - ``frame_base`` (warps: number - ``warp_base``)."""
        nf = max(0, frames_before - self.frame_base)
        nw = max(0, warps_before - self.warp_base)
        if nf:
            del self.frames[:nf]
            self.frame_base += nf
        if nw:
            del self.warps[:nw]
            self.warp_base += nw
        if nf or nw:
            self._cache.clear()

    def frame_array(self, name: str) -> np.ndarray:
        """One field of every frame as an int64 array indexed by frame id (less ``frame_base``)."""
        if name not in _FRAME_SET:
            raise KeyError(name)
        return self._column("frames", self.frames, name)

    def warp_array(self, name: str) -> np.ndarray:
        if name not in _WARP_SET:
            raise KeyError(name)
        return self._column("warps", self.warps, name)
