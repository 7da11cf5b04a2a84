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

from configs.headsets import HEADSET_SCHEMA, HEADSET_SECTIONS, SCAN_DIRECTIONS
from configs.schema import Key

__all__ = ["Key", "SCHEMA", "HEADSET_SECTIONS", "SCAN_DIRECTIONS", "sections"]


_K = Key
_PIPELINE: dict[str, Key] = {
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
    "run.predict": _K("str", "none", "-", "The predictor the closed loop (`registration`, `movement`, a sweep with a trace) gives each sensor read of this pipeline: `pose-history` is the compositor daemon's own; `--predict` overrides it.", choices=("none", "constant-velocity", "constant-acceleration", "pose-history")),
    "report.lines": _K("lines", 129, "scanlines", "Scanlines measured per refresh, evenly spaced from the first to the last (odd, so there is a middle one), or `\"all\"`: every line of the panel.", minimum=3, maximum=32_769, why="both eyes of a 16384-line panel, plus one"),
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
    "warp.pacer": _K("str", "fixed", "-", "When each warp wakes: `fixed`: `warp.lead_ms` before its deadline; `adaptive`: the compositor daemon's own pacer (`warp.pacing.CompositorPacer`, as `warpd serve` builds it: calibrated on the first warps drawn, then told what each warp took), so the lead follows the warp times drawn and `warp.lead_ms` is not used.", choices=("fixed", "adaptive")),
    "warp.lead_ms": _K("float", 2.0, "ms", "The warp samples fresh input this long before the vsync (late) or before its band's scanout (continuous).", positive=True),
    "warp.duration_ms": _K("dist", 1.0, "ms", "W: time one warp (or one band) takes; a warp that ends after its deadline is not shown at it (the previous image repeats) but from the next deadline it was done by (warp/panel.py).", positive=True),
    "warp.interpolate_scanlines": _K("bool", False, "-", "Per-scanline interpolation between a top and a bottom warp matrix predicted from the same sample; it corrects the shear, not the sample age, so view latency is unchanged.", ),
    "warp.bands": _K("int", 16, "bands", "Continuous warp: bands per refresh, each warped with the newest sensor sample.", minimum=1, maximum=1024, why="one simulated warp per band per refresh"),
    # streaming (latency/streaming.py, docs/streaming.md): a server renders, a network carries, a client warps
    "stream.enabled": _K("bool", False, "-", "A streamed pipeline: the cpu, input and gpu sections are the server's game; the `server`, `encoder`, `network`, `decoder` and `client` sections apply, and the `warp` section must stay `none` (the client's compositor is `client.*`). `false` set explicitly (`--set stream.enabled=false`) plays a streamed file locally, its streaming sections ignored."),
    "server.warp": _K("str", "none", "-", "The server compositor before encoding: `none`; `view-bypass`: the game's view is sampled again at render start (as `input.view = \"render\"`); `timewarp`: the frame is warped to the newest pose the server has when its compositor starts.", choices=("none", "view-bypass", "timewarp")),
    "server.phase_ms": _K("float", 0.0, "ms", "The server's frame clock (its vsync, which paces the game) runs this long after the client's vsync; a server paced so frames reach the client just before its compositor runs cuts the decoder queue (ALVR's `enforce_server_frame_pacing`).", minimum=0),
    "server.pacing": _K("str", "vsync", "-", "What starts each game frame on the server: `vsync` (its own frame clock, `server.phase_ms` after the client's vsync, as SteamVR paces ALVR's server); `pose` (the arrival of a pose from the client, which sends one per refresh when its compositor's warp ends: the server, when free, takes the newest arrived and renders, composites and encodes it before it takes the next, as `warpd stream-server` does; needs `cpu.threads = 1` and `input.late_lead_ms = \"off\"`).", choices=("vsync", "pose")),
    "server.compositor_ms": _K("dist", 1.0, "ms", "Server compositor time of one frame (queued in frame order; ALVR's `server_compositor` adds the queueing).", positive=True),
    "encoder.ms": _K("dist", 5.0, "ms", "Encoder time of one whole frame (queued in frame order).", positive=True),
    "encoder.slices": _K("int", 1, "slices", "1: the whole frame is encoded, sent and decoded as one; N: in N slices, each leaving the encoder (and the link, and the decoder) as soon as it is done, each taking 1/N of the frame's times.", minimum=1, maximum=64, why="no encoder cuts a frame finer"),
    "encoder.bitrate_mbps": _K("float", 100.0, "Mbit/s", "Video bitrate: each frame carries bitrate / refresh rate bits.", positive=True, maximum=100_000.0, why="100 Gbit/s: faster than any link"),
    "network.one_way_ms": _K("dist", 2.0, "ms", "One-way network delay, drawn for each pose going up (each server read) and each frame coming down (all its slices)."),
    "network.bandwidth_mbps": _K("float", 1000.0, "Mbit/s", "Link throughput: each frame or slice takes its bits / bandwidth to serialise, one after the other (frames arrive in order).", positive=True, maximum=100_000.0, why="100 Gbit/s: faster than any link"),
    "network.loss": _K("float", 0.0, "-", "Probability that a slice (a whole frame when `encoder.slices = 1`) is lost on the way down.", minimum=0.0, maximum=0.5, why="a link losing more carries no video"),
    "network.on_loss": _K("str", "retransmit", "-", "A lost slice: `retransmit` (it arrives a round trip plus its serialisation later, and may be lost again) or `skip` (its frame is never decoded: the client re-warps the last one).", choices=("retransmit", "skip")),
    "decoder.ms": _K("dist", 3.0, "ms", "Decoder time of one whole frame (1/N of it per slice; queued in order).", positive=True),
    "client.warp": _K("str", "rotation", "-", "The client compositor: `none` (shows the newest decoded frame as rendered), `rotation` (re-warps it to the newest local head pose), `depth` (positional; for timing and orientation the same as `rotation`).", choices=("none", "rotation", "depth")),
    "client.pose_up": _K("str", "predicted", "-", "The pose the client sends up: `predicted` (to when a frame rendered at it should be shown: the send time plus the lead the client has learned, a running mean of photon time - send time over the frames it showed, as ALVR and `warpd serve --source` predict), so a frame's warp age counts from that display time; `sampled` (the sample as measured: the warp age counts from when it was measured).", choices=("predicted", "sampled")),
    "client.max_warp_ms": _K("float", 35.0, "ms", "The farthest a client warp reaches: a frame whose warp age (the refresh's first photon time - the display time its pose was predicted to, or the instant it was measured: `client.pose_up`) is over this is shown as `client.on_stale` says (the article: \"30 or 40 milliseconds\").", positive=True),
    "client.on_stale": _K("str", "clamp", "-", "A frame older than `client.max_warp_ms` (client warp on): `hold` (shown at the view it was rendered for, not warped), `clamp` (warped no further than the limit, `warp.limits.limit_pose`), or `black`.", choices=("hold", "clamp", "black")),
    "client.compositor_ms": _K("dist", 1.0, "ms", "Client compositor time per refresh (ALVR's `client_compositor`).", positive=True),
    "client.pacer": _K("str", "fixed", "-", "When the client compositor wakes: `fixed`: `client.lead_ms` before each vsync; `adaptive`: the compositor daemon's own pacer (as `warp.pacer`: `warpd serve --source` is such a client), so the lead follows the `client.compositor_ms` drawn.", choices=("fixed", "adaptive")),
    "client.lead_ms": _K("float", 3.0, "ms", "The client compositor starts this long before each vsync (`client.pacer = \"fixed\"`) and takes the newest decoded frame.", positive=True),
}

# The headset sections' keys (configs.headsets, shared with warp/) in their documented places:
# sensor after the run keys, display and scanout last.
_AFTER_SENSOR = "cpu.threads"
SCHEMA: dict[str, Key] = {}
for _k, _v in _PIPELINE.items():
    if _k == _AFTER_SENSOR:
        SCHEMA.update((k, v) for k, v in HEADSET_SCHEMA.items() if k.startswith("sensor."))
    SCHEMA[_k] = _v
SCHEMA.update((k, v) for k, v in HEADSET_SCHEMA.items() if not k.startswith("sensor."))


def sections() -> list[str]:
    """The top-level tables a pipeline file may hold, in schema order."""
    out: list[str] = []
    for path in SCHEMA:
        if "." in path:
            head = path.split(".", 1)[0]
            if head not in out:
                out.append(head)
    return out
