"""The simulation's event log as flat typed records (one per rendered frame, one per warp).

Every time is an integer of simulated nanoseconds; -1 means "did not happen". Metrics,
timelines and plots are computed from these records only.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields

import numpy as np

__all__ = ["FrameRecord", "WarpRecord", "EventLog", "FRAME_STAGES"]

# (lane key, letter, start field, end field) of each stage a frame goes through, in order
FRAME_STAGES: tuple[tuple[str, str, str, str, str], ...] = (
    ("input", "cpu1", "I", "input_start", "input_end"),
    ("simulation", "cpu1", "S", "sim_start", "sim_end"),
    ("input", "cpu1", "I", "late_start", "late_end"),
    ("input", "render", "I", "rinput_start", "rinput_end"),
    ("render", "render", "R", "render_start", "render_end"),
    ("input", "gpu", "I", "ginput_start", "ginput_end"),
    ("gpu", "gpu", "G", "gpu_start", "gpu_end"),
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


@dataclass
class EventLog:
    """Everything the model logged: frames by id, warps in time order, and the run's bounds."""

    frames: list[FrameRecord] = field(default_factory=list)
    warps: list[WarpRecord] = field(default_factory=list)
    end_ns: int = 0

    def frame_array(self, name: str) -> np.ndarray:
        """One field of every frame as an int64 array indexed by frame id."""
        return np.fromiter((getattr(f, name) for f in self.frames), dtype=np.int64, count=len(self.frames))

    def warp_array(self, name: str) -> np.ndarray:
        return np.fromiter((getattr(w, name) for w in self.warps), dtype=np.int64, count=len(self.warps))


FRAME_FIELDS = tuple(f.name for f in fields(FrameRecord))
