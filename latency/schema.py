"""Every config key of a pipeline (and of the headset sections it takes in): type, unit, default, doc.

The schema is the single source of truth: :mod:`latency.config` validates against it and
``docs/config.md`` documents exactly these keys (a test keeps the two in step).

Kinds:

* ``float`` / ``int`` / ``bool`` / ``str``: plain values; ``choices`` limits a ``str``.
* ``dist``: a duration distribution in milliseconds, a number (fixed) or a table
  (see :mod:`latency.distributions`); ``positive`` forbids zero.
* ``rate``: a rate in Hz (> 0) or one of ``choices`` (``"ideal"``, ``"none"``).
* ``lead``: a time in ms (> 0) or ``"off"``.
* ``lines``: an odd count (>= 3) or ``"all"``.
* ``fov``: a table ``{left, right, up, down}`` of degrees.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

__all__ = ["Key", "SCHEMA", "HEADSET_SECTIONS", "SCAN_DIRECTIONS", "sections"]

SCAN_DIRECTIONS = ("top-to-bottom", "bottom-to-top", "left-to-right", "right-to-left")
HEADSET_SECTIONS = ("sensor", "scanout", "display")


@dataclass(frozen=True)
class Key:
    """One config key: its kind, default, unit (as written in docs), and what it means."""

    kind: str
    default: Any
    unit: str
    doc: str
    choices: tuple[str, ...] = ()
    minimum: float | None = None      # inclusive lower bound
    positive: bool = False            # strictly greater than zero
    optional: bool = False            # may be absent (default None)
    maximum: float | None = None      # inclusive upper bound (ints); ms and Hz keys share MAX_* below
    why: str = ""                     # why the upper bound is there, said in the error


_K = Key
SCHEMA: dict[str, Key] = {
    "name": _K("str", "", "-", "Shown in reports; defaults to the file name."),
    "headset": _K("str", "", "-", "A headset (name or file) whose sensor, scanout and display sections replace this file's; `--headset` overrides it."),
    "article.diagram": _K("str", "", "-", "The article diagram this config reproduces."),
    "article.top_ms": _K("float", None, "ms", "The article's view latency of the top scanline.", optional=True),
    "article.bottom_ms": _K("float", None, "ms", "The article's view latency of the bottom scanline.", optional=True),
    "article.lowest_ms": _K("float", None, "ms", "The article's lowest latency of any scanline (when it gives one).", optional=True),
    "article.highest_ms": _K("float", None, "ms", "The article's highest latency of any scanline (when it gives one).", optional=True),
    "run.frames": _K("int", 240, "refreshes", "Displayed refreshes measured (after the warm-up); `--frames` overrides it.", minimum=1),
    "run.warmup_frames": _K("int", 12, "refreshes", "Refreshes simulated and discarded before measuring, so the pipeline is full.", minimum=0, maximum=100_000, why="more is no warm-up; the records of every refresh stay in memory"),
    "run.seed": _K("int", 1, "-", "Seed of the run's one random generator; `--seed` overrides it.", minimum=0),
    "report.lines": _K("lines", 129, "scanlines", "Scanlines measured per refresh, evenly spaced from the first to the last (odd, so there is a middle one), or `\"all\"`: every line of the panel.", minimum=3, maximum=32_769, why="both eyes of a 16384-line panel, plus one"),
    # sensor
    "sensor.rate_hz": _K("rate", "ideal", "Hz", "Sensor sample rate, or `\"ideal\"`: sampled exactly when read (the article's diagrams).", choices=("ideal",)),
    "sensor.jitter_ms": _K("float", 0.0, "ms", "Standard deviation of each sample interval: the sensor's clock is not locked to the display's, so the sample phase wanders.", minimum=0),
    "sensor.filter_delay_ms": _K("float", 0.0, "ms", "Internal filter delay: a sample describes the motion this long before it is ready.", minimum=0),
    "sensor.transport_poll_hz": _K("rate", "none", "Hz", "USB HID polling rate (125 Hz: up to 8 ms of sample age; 1000 Hz: up to 1 ms), or `\"none\"` (delivered at once).", choices=("none",)),
    "sensor.os_delay_ms": _K("dist", 0.0, "ms", "Delay from a report's arrival to the application seeing it, drawn per read (for example uniform 0 to 2 ms)."),
    "sensor.noise_deg": _K("float", 0.0, "degrees", "Closed loop (`vr-latency registration`): orientation noise of each sensor sample, standard deviation per axis; a value not from a datasheet should say \"assumed\" in a comment.", minimum=0, maximum=90, why="noise beyond a quarter turn is no head tracker"),
    # cpu
    "cpu.threads": _K("int", 1, "threads", "1: simulation and render on one thread; 2: render on its own thread, one frame behind.", choices=("1", "2")),
    "cpu.pacing": _K("str", "vsync", "-", "`vsync`: the main thread starts each frame at a vsync; `free`: as soon as the previous frame allows.", choices=("vsync", "free")),
    "cpu.input_ms": _K("dist", 1.0, "ms", "I: input sampling and dependent calculation (the sample is taken when it starts)."),
    "cpu.simulation_ms": _K("dist", 4.0, "ms", "S: simulation / game execution.", positive=True),
    "cpu.render_ms": _K("dist", 4.0, "ms", "R: render submission (issuing the drawing commands).", positive=True),
    "cpu.render_start": _K("str", "vsync", "-", "Two threads: the render thread takes a simulated frame at the next vsync (`vsync`) or at once (`immediate`).", choices=("vsync", "immediate")),
    "cpu.render_offset_ms": _K("float", 0.0, "ms", "Late-frame input sampled view bypass: the render thread starts this long into its frame.", minimum=0),
    # input
    "input.view": _K("str", "simulation", "-", "Where the view input is sampled: with the simulation's input, again at render start (`render`: view bypass), or when the GPU starts (`gpu-start`: tiler-optimized view bypass).", choices=("simulation", "render", "gpu-start")),
    "input.late_lead_ms": _K("lead", "off", "ms", "Late frame scheduling: the view input is sampled this long before the frame boundary after the simulation (busy-waiting until then), or `\"off\"`."),
    # gpu
    "gpu.draw_ms": _K("dist", 4.0, "ms", "G: GPU drawing time of one frame (on one GPU).", positive=True),
    "gpu.start": _K("str", "after-submit", "-", "`streaming`: the GPU draws while commands arrive; `after-submit`: only once the whole frame is submitted (tile-based deferral); `vsync`: the driver kicks buffered commands off at the next vsync.", choices=("streaming", "after-submit", "vsync")),
    "gpu.stream_lag_ms": _K("float", 1.0, "ms", "Streaming: the GPU starts this long after the render submission starts.", minimum=0),
    "gpu.buffered_frames": _K("int", 1, "frames", "Frames of commands the driver may queue per GPU before the submitting thread blocks.", minimum=1, maximum=16, why="no driver or display queues more"),
    "gpu.sync_after_swap": _K("bool", False, "-", "Minimal buffering: after each swap the render thread waits until the GPU has finished the frame.", ),
    "gpu.count": _K("int", 1, "GPUs", "Alternate frame rendering: frame k is drawn by GPU k mod count.", minimum=1, maximum=16, why="one simulated process and queue per GPU"),
    # present
    "present.mode": _K("str", "vsync", "-", "`vsync`: frames flip at vsync, in order; `immediate`: unsynchronized, a new frame appears from the current scanout position down (tearing).", choices=("vsync", "immediate")),
    "present.swap_chain": _K("int", 2, "buffers", "Swap-chain depth (front buffer included): the GPU may not draw frame k before frame k - depth + 1 is on screen.", minimum=2, maximum=16, why="no driver or display queues more"),
    # warp
    "warp.mode": _K("str", "none", "-", "`none`; `late`: late-scheduled time warp before each vsync; `continuous`: band by band just before scanout reaches each band.", choices=("none", "late", "continuous")),
    "warp.lead_ms": _K("float", 2.0, "ms", "The warp samples fresh input this long before the vsync (late) or before its band's scanout (continuous).", positive=True),
    "warp.duration_ms": _K("dist", 1.0, "ms", "W: time one warp (or one band) takes; a warp that ends after its deadline is not shown (the previous image repeats).", positive=True),
    "warp.interpolate_scanlines": _K("bool", False, "-", "Per-scanline interpolation between a top and a bottom warp matrix predicted from the same sample; it corrects the shear, not the sample age, so view latency is unchanged.", ),
    "warp.bands": _K("int", 16, "bands", "Continuous warp: bands per refresh, each warped with the newest sensor sample.", minimum=1, maximum=1024, why="one simulated warp per band per refresh"),
    # display (contract keys with warp/: refresh_hz, width_px, height_px, fov_deg)
    "display.refresh_hz": _K("float", 60.0, "Hz", "Refresh rate; sets the frame period.", positive=True),
    "display.width_px": _K("int", 1920, "px", "Width of one eye's image.", minimum=1, maximum=16_384, why="the largest GL framebuffer warp/ allows"),
    "display.height_px": _K("int", 1080, "px", "Height of one eye's image.", minimum=1, maximum=16_384, why="the largest GL framebuffer warp/ allows"),
    "display.fov_deg": _K("fov", None, "degrees", "Per-eye field of view `{left, right, up, down}` (left and down negative); used by warp/, checked here.", optional=True),
    "display.processing_ms": _K("float", 0.0, "ms", "Display processing delay before pixels change.", minimum=0),
    "display.buffered_frames": _K("int", 0, "frames", "Whole frames the display buffers internally (each adds one frame period).", minimum=0, maximum=16, why="no driver or display queues more"),
    "display.switching_ms": _K("float", 0.0, "ms", "Pixel switching time; the photon time is when the transition is half done.", minimum=0),
    "display.persistence": _K("str", "full", "-", "`full`, or `low`: pixels lit for an illumination window, latency measured to its middle.", choices=("full", "low")),
    "display.illumination_ms": _K("float", 2.0, "ms", "Low persistence: how long each line is lit.", positive=True),
    # scanout (contract keys with warp/: direction, eyes)
    "scanout.direction": _K("str", "top-to-bottom", "-", "Scan direction of the panel.", choices=SCAN_DIRECTIONS),
    "scanout.eyes": _K("str", "simultaneous", "-", "`simultaneous`: both eyes' lines go out together; `sequential`: one eye's lines after the other's.", choices=("simultaneous", "sequential")),
    "scanout.vblank_ms": _K("float", 0.0, "ms", "Vertical blank after each vsync, before active scanout; active scanout lasts the rest of the period.", minimum=0),
}


def sections() -> list[str]:
    """The top-level tables a pipeline file may hold, in schema order."""
    out: list[str] = []
    for path in SCHEMA:
        if "." in path:
            head = path.split(".", 1)[0]
            if head not in out:
                out.append(head)
    return out
