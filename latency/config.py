"""Pipeline configs: load, combine with a headset, apply ``--set`` overrides, validate, convert units.

Order of precedence (last wins): schema defaults, the pipeline file, the headset's ``sensor``,
``scanout`` and ``display`` sections (which replace the pipeline's sections whole), then
``--set key.path=value`` overrides. Every value is checked against :data:`latency.schema.SCHEMA`
and converted once to integer nanoseconds; a bad value raises :class:`LatencyConfigError` whose
``where`` is ``FILE: key.path`` (the file the value came from, or ``--set``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from fractions import Fraction
from pathlib import Path
from typing import Any

import configs
from configs.headsets import Headset, load_headset
from configs.schema import MAX_RATE_HZ, MIN_RATE_HZ, Key, check_value, flatten, parse_override
from latency.distributions import NS_PER_MS, DistSpec, parse_dist
from latency.errors import LatencyConfigError
from latency.schema import HEADSET_SECTIONS, SCHEMA, sections
from warp.scan import panel_lines
from warp.pacing import DisplayTiming, panel_timing, period_ns

__all__ = [
    "PipelineConfig", "SensorConfig", "CpuConfig", "InputConfig", "GpuConfig", "PresentConfig",
    "WarpConfig", "DisplayConfig", "ScanoutConfig", "StreamConfig", "ArticleRef", "load_pipeline", "parse_set",
    "MAX_FRAMES", "MAX_MEMORY_BYTES", "MAX_RATE_HZ", "MIN_RATE_HZ", "memory_estimate", "CHUNK_CELLS",
]

#: The most measured refreshes of one run: an hour at 277 Hz (the one-hour benchmark is 324,012
#: refreshes at 90 Hz). Memory grows with refreshes and measured lines, see :func:`memory_estimate`.
MAX_FRAMES = 1_000_000
#: The most memory (bytes, estimated up front) one run may ask for.
MAX_MEMORY_BYTES = 16 * 2**30
# MAX_RATE_HZ and MIN_RATE_HZ (rates in Hz) are every config's limits: see configs.schema.

# Budgets are measured as the run goes (latency.metrics.run_budget): CHUNK_CELLS (refresh, line)
# cells at a time, the records of measured refreshes dropped. Measured with /usr/bin/time on
# timewarp + cv1 at 90 Hz, 129 lines: ~190 MB at 100,000 refreshes and ~330 MB at 1,000,000, of
# which 8 B per jittered sensor sample (one int64 array) and ~40 B per refresh (the shown-frame
# bitmap, allocator slack); a chunk's arrays take ~160 B per cell.
CHUNK_CELLS = 2048 * 129
_BASE_BYTES = 120 * 2**20
_BYTES_PER_REFRESH = 40
_BYTES_PER_CELL = 160
_BYTES_PER_SAMPLE = 8       # a jittered sensor's sample times: one int64 array


def memory_estimate(refreshes: int, lines: int, sensor_samples: int = 0) -> int:
    """Approximate peak memory (bytes) of a run of ``refreshes`` simulated refreshes measuring ``lines``
    lines each (``CHUNK_CELLS // lines`` refreshes at a time), with ``sensor_samples`` jittered
    sensor sample times drawn up front."""
    at_once = min(refreshes, max(1, CHUNK_CELLS // max(1, lines)))
    return (_BASE_BYTES + refreshes * _BYTES_PER_REFRESH + at_once * lines * _BYTES_PER_CELL
            + sensor_samples * _BYTES_PER_SAMPLE)


def _gb(n_bytes: float) -> str:
    return f"{n_bytes / 2**30:.3g} GiB"


@dataclass(frozen=True)
class ArticleRef:
    """The article's figures for this diagram (ms), when the config reproduces one."""

    diagram: str
    top_ms: float | None
    bottom_ms: float | None
    lowest_ms: float | None
    highest_ms: float | None


@dataclass(frozen=True)
class SensorConfig:
    """Sensor sampling (``rate_hz`` None: ideal; ``jitter_ns``: sd of each interval), filter delay, HID polling (None: none), OS delay."""

    rate_hz: float | None
    jitter_ns: int
    filter_delay_ns: int
    poll_hz: float | None
    os_delay: DistSpec


@dataclass(frozen=True)
class CpuConfig:
    threads: int
    pacing: str
    input: DistSpec
    simulation: DistSpec
    render: DistSpec
    render_start: str
    render_offset_ns: int


@dataclass(frozen=True)
class InputConfig:
    view: str
    late_lead_ns: int | None


@dataclass(frozen=True)
class GpuConfig:
    draw: DistSpec
    start: str
    stream_lag_ns: int
    buffered_frames: int
    sync_after_swap: bool
    count: int


@dataclass(frozen=True)
class PresentConfig:
    mode: str
    swap_chain: int


@dataclass(frozen=True)
class WarpConfig:
    mode: str
    lead_ns: int
    duration: DistSpec
    interpolate_scanlines: bool
    bands: int
    pacer: str = "fixed"        # fixed: lead_ns before each deadline; adaptive: warp.pacing's CompositorPacer


@dataclass(frozen=True)
class DisplayConfig:
    refresh_hz: Fraction
    width_px: int
    height_px: int
    fov_deg: dict[str, float] | None
    processing_ns: int
    buffered_frames: int
    switching_ns: int
    persistence: str
    illumination_ns: int

    @property
    def period_ns(self) -> float:
        """One refresh period, ns (:func:`warp.pacing.period_ns`)."""
        return period_ns(self.refresh_hz)


@dataclass(frozen=True)
class ScanoutConfig:
    direction: str
    eyes: str
    vblank_ns: int


@dataclass(frozen=True)
class StreamConfig:
    """A streamed pipeline's server, encoder, network, decoder and client (latency/streaming.py):
    durations as distributions of ns, bitrates in bit/s. The client compositor's timing is in
    :attr:`PipelineConfig.warp` (a late warp once per refresh: ``client.lead_ms``,
    ``client.compositor_ms``); what it does to the pose is ``client_warp``."""

    server_warp: str
    phase_ns: int
    server_compositor: DistSpec
    encoder: DistSpec
    slices: int
    bitrate_bps: float
    one_way: DistSpec
    bandwidth_bps: float
    loss: float
    on_loss: str
    decoder: DistSpec
    client_warp: str
    max_warp_ns: int
    on_stale: str
    pacing: str = "vsync"            # server.pacing
    pose_up: str = "predicted"       # client.pose_up

    def frame_bits(self, refresh_hz: Fraction) -> float:
        """Bits one frame carries: the bitrate over the frame rate."""
        return self.bitrate_bps / float(refresh_hz)

    def serialise_ns(self, refresh_hz: Fraction) -> int:
        """Time (ns) one slice takes on the link: its share of a frame's bits over the bandwidth."""
        return int(round(self.frame_bits(refresh_hz) / self.slices / self.bandwidth_bps * 1e9))


@dataclass(frozen=True)
class PipelineConfig:
    """A validated pipeline, every time in integer ns; ``values`` holds the merged config (human units)."""

    name: str
    path: str
    headset: str
    article: ArticleRef
    frames: int
    warmup_frames: int
    seed: int
    lines: int                  # scanlines measured per refresh; 0: every line
    sensor: SensorConfig
    cpu: CpuConfig
    input: InputConfig
    gpu: GpuConfig
    present: PresentConfig
    warp: WarpConfig
    display: DisplayConfig
    scanout: ScanoutConfig
    values: dict[str, Any] = field(repr=False, default_factory=dict)
    stream: StreamConfig | None = None      # a streamed pipeline (stream.enabled); None: local

    @property
    def scan_lines(self) -> int:
        """Lines along the scan axis across the panel: rows for vertical scans, columns for
        horizontal ones; both eyes' lines when the eyes are scanned one after the other."""
        return panel_lines(self.display.width_px, self.display.height_px, self.scanout.direction, self.scanout.eyes)

    @property
    def timing(self) -> DisplayTiming:
        """The panel's scanout and photon timing (:mod:`warp.pacing`, shared with the compositor)."""
        d = self.display
        return panel_timing(self.scan_lines, self.scanout.vblank_ns, d.refresh_hz, d.processing_ns, d.buffered_frames,
                            d.switching_ns, d.persistence, d.illumination_ns)


def _as_latency_error(err: configs.ConfigError) -> LatencyConfigError:
    """configs' error about a pipeline or headset value, as latency's own type (same where, what)."""
    return LatencyConfigError(err.where, err.what)


def _flatten(table: dict[str, Any], where: str, allowed_sections: tuple[str, ...], allowed_top: tuple[str, ...]) -> dict[str, Any]:
    """``{"cpu": {"render_ms": 4}}`` -> ``{"cpu.render_ms": 4}``, rejecting unknown keys."""
    try:
        return flatten(table, where, allowed_sections, allowed_top, SCHEMA)
    except configs.ConfigError as err:
        raise _as_latency_error(err) from None


def parse_set(item: str) -> tuple[str, Any]:
    """Parse one ``--set key.path=value``: the value is read as TOML, or else taken as a bare string
    (:func:`configs.schema.parse_override` against the pipeline schema). ``--set DURATION.csv=FILE``
    (e.g. ``warp.duration_ms.csv=RUN.csv``) sets a duration to the empirical distribution of FILE."""
    key, sep, raw = item.partition("=")
    base = key.strip().removesuffix(".csv")
    if sep and key.strip().endswith(".csv") and SCHEMA.get(base) is not None and SCHEMA[base].kind == "dist":
        # --set warp.duration_ms.csv=RUN.csv: the empirical distribution of that CSV (a warpd run's
        # per-refresh records give their client-frame warp times, latency.distributions)
        return base, {"dist": "empirical", "csv": raw.strip()}
    try:
        return parse_override(item, SCHEMA)
    except configs.ConfigError as err:
        raise _as_latency_error(err) from None


def _check(path: str, key: Key, value: Any, where: str, base: Path | None) -> Any:
    """Validate one value against its schema key (:func:`configs.schema.check_value`, with
    latency's distribution parser); return it typed."""
    try:
        return check_value(path, key, value, where, base, parse_dist)
    except configs.ConfigError as err:
        raise _as_latency_error(err) from None


def _load_headset(name: str) -> Headset:
    """:func:`configs.headsets.load_headset` (the loader warp/ uses too), latency's error type."""
    try:
        return load_headset(name, parse_dist)
    except configs.ConfigError as err:
        raise _as_latency_error(err) from None


def _load(kind: str, name: str) -> tuple[Path, dict[str, Any]]:
    """:func:`configs.load`, its errors raised as latency's own type."""
    try:
        return configs.load(kind, name)
    except configs.ConfigError as err:        # the same error, as latency's own type
        raise LatencyConfigError(err.where, err.what) from None


# the later source wins (see the module docstring), and an error about two keys blames the later one
_RANK = {"--set": 3, "--frames": 4, "--seed": 4}


def _ns(ms: float) -> int:
    return int(round(ms * NS_PER_MS))


@dataclass
class _Sources:
    """Where each merged value came from: the pipeline file, the headset, ``--set``, the command line."""

    path: Path                          # the pipeline file
    flat: dict[str, Any]                # key.path -> value as written
    origin: dict[str, str]              # key.path -> file name, "--set", "--frames" or "--seed"
    bases: dict[str, Path]              # key.path -> folder relative file names are read from
    checked: dict[str, Any]             # key.path -> value the headset loader already checked
    headset_label: str = ""

    @property
    def where(self) -> str:
        return str(self.path)

    def at(self, k: str) -> str:
        """``FILE: key`` (or ``--set: key``) for an error about ``k``."""
        return f"{self.origin.get(k, self.where)}: {k}"

    def rank(self, k: str) -> int:
        """How late ``k``'s source comes (0: a default); an error about two keys blames the later."""
        o = self.origin.get(k)
        return 0 if o is None else _RANK.get(o, 2 if o != self.where else 1)


def _merge_sources(name: str, headset: str | None, sets: list[str] | tuple[str, ...],
                   frames: int | None, seed: int | None) -> _Sources:
    """Step 1: the pipeline file, then the headset's sections (replacing the pipeline's whole),
    then ``--set``, ``--frames`` and ``--seed``; the later source wins."""
    path, table = _load("pipelines", name)
    where = str(path)
    flat = _flatten(table, where, tuple(sections()), ("name", "headset"))
    src = _Sources(path, flat, {k: where for k in flat}, {k: path.parent for k in flat}, {})
    headset_name = headset or flat.get("headset") or ""
    if not isinstance(headset_name, str):
        raise LatencyConfigError(f"{where}: headset", f"must be a string, got {headset_name!r}")
    if headset_name:
        hs = _load_headset(headset_name)
        src.headset_label = hs.label
        for k in [k for k in flat if k.split(".", 1)[0] in HEADSET_SECTIONS]:
            del flat[k]
        for k, v in hs.values.items():
            flat[k], src.origin[k], src.bases[k] = v, str(hs.path), hs.path.parent
        src.checked = dict(hs.values)
    for item in sets:
        k, v = parse_set(item)
        flat[k], src.origin[k], src.bases[k] = v, "--set", Path.cwd()
        src.checked.pop(k, None)
    if frames is not None:
        flat["run.frames"], src.origin["run.frames"] = frames, "--frames"
    if seed is not None:
        flat["run.seed"], src.origin["run.seed"] = seed, "--seed"
    return src


def _check_values(src: _Sources) -> dict[str, Any]:
    """Step 2: every schema key's value, checked and typed (a default where no source gives it)."""
    values: dict[str, Any] = {}
    for key_path, key in SCHEMA.items():
        if key_path in src.checked:
            values[key_path] = src.checked[key_path]
        elif key_path in src.flat:
            values[key_path] = _check(key_path, key, src.flat[key_path], src.origin[key_path], src.bases.get(key_path))
        elif key.kind == "dist":
            values[key_path] = parse_dist(key.default, key_path, key.positive)
        else:
            values[key_path] = key.default
    return values


STREAM_SECTIONS = ("stream", "server", "encoder", "network", "decoder", "client")
"""The sections of a streamed pipeline's keys (docs/streaming.md)."""


def _check_pairs(v: dict[str, Any], src: _Sources, period_ns: float) -> None:
    """Step 3: values that must agree with each other (durations shorter than the frame period,
    options that need another), blaming whichever of the pair came from the later source."""

    def shorter_than_period(k: str, ns: int) -> None:
        if ns < period_ns:
            return
        if src.rank("display.refresh_hz") > src.rank(k):     # the refresh rate came later: it broke the pair
            raise LatencyConfigError(src.at("display.refresh_hz"), f"a frame period of {period_ns / 1e6:.3f} ms is not longer "
                                     f"than {k} = {ns / 1e6:g} ms (from {src.origin.get(k, 'the defaults')})")
        raise LatencyConfigError(src.at(k), f"must be shorter than the frame period ({period_ns / 1e6:.3f} ms)")

    shorter_than_period("scanout.vblank_ms", _ns(v["scanout.vblank_ms"]))
    if v["input.late_lead_ms"] != "off":
        shorter_than_period("input.late_lead_ms", _ns(v["input.late_lead_ms"]))
    if v["warp.mode"] != "none" and v["warp.pacer"] == "fixed":   # without a warp, or paced, the lead is never used
        shorter_than_period("warp.lead_ms", _ns(v["warp.lead_ms"]))
    if v["cpu.render_offset_ms"] > 0 and v["cpu.threads"] != 2:
        raise LatencyConfigError(src.at("cpu.render_offset_ms"), "the render thread's offset needs cpu.threads = 2")
    stream_keys = [k for k in src.flat if k.split(".", 1)[0] in STREAM_SECTIONS and k != "stream.enabled"]
    if stream_keys and "stream.enabled" not in src.flat:     # (an explicit false plays a streamed file locally)
        raise LatencyConfigError(src.at(stream_keys[0]), "is a streamed pipeline's key: add stream.enabled = true")
    if v["stream.enabled"]:
        if v["warp.mode"] != "none":
            raise LatencyConfigError(src.at("warp.mode"), "a streamed pipeline's compositors are server.warp and "
                                     "client.warp: leave warp.mode = \"none\"")
        if v["client.pacer"] == "fixed":
            shorter_than_period("client.lead_ms", _ns(v["client.lead_ms"]))
        shorter_than_period("server.phase_ms", _ns(v["server.phase_ms"]))
        if v["server.pacing"] == "pose":
            for k, ok, why in (("cpu.threads", v["cpu.threads"] == 1, "1 (the server renders and encodes each pose in turn)"),
                               ("input.late_lead_ms", v["input.late_lead_ms"] == "off", "\"off\" (the pose's arrival starts the frame)")):
                if not ok:
                    raise LatencyConfigError(src.at(k), f"server.pacing = \"pose\" needs {k} = {why}")
        if v["encoder.bitrate_mbps"] >= v["network.bandwidth_mbps"]:
            late = "encoder.bitrate_mbps" if src.rank("encoder.bitrate_mbps") >= src.rank("network.bandwidth_mbps") else "network.bandwidth_mbps"
            raise LatencyConfigError(src.at(late), f"the video ({v['encoder.bitrate_mbps']:g} Mbit/s) must take less than the "
                                     f"link's bandwidth ({v['network.bandwidth_mbps']:g} Mbit/s), or frames queue without end")
    if v["warp.mode"] == "none" and v["present.mode"] == "immediate" and v["gpu.count"] > 1:
        raise LatencyConfigError(src.at("gpu.count"), "alternate frame rendering needs present.mode = \"vsync\"")


def _check_memory(v: dict[str, Any], src: _Sources, n_scan_lines: int, period_ns: float) -> None:
    """Step 4: refuse a run whose estimated memory (:func:`memory_estimate`) is over the limits."""
    lines = n_scan_lines if v["report.lines"] == "all" else v["report.lines"]
    n_frames = v["run.frames"]
    refreshes = n_frames + v["run.warmup_frames"]
    jittered = v["sensor.rate_hz"] != "ideal" and v["sensor.jitter_ms"] > 0
    samples = int((refreshes + 1) * period_ns / 1e9 * v["sensor.rate_hz"]) if jittered else 0
    need = memory_estimate(refreshes, lines, samples)
    frames_at = "--frames" if src.origin.get("run.frames") == "--frames" else src.at("run.frames")
    if n_frames > MAX_FRAMES:
        raise LatencyConfigError(frames_at, f"{n_frames} refreshes would need ~{_gb(need)} of memory at {lines} lines each; "
                                 f"at most {MAX_FRAMES} (an hour at 277 Hz)")
    if need > MAX_MEMORY_BYTES:
        sensor = f" and {samples} jittered sensor samples" if samples else ""
        raise LatencyConfigError(frames_at, f"{n_frames} refreshes at {lines} measured lines each{sensor} would need "
                                 f"~{_gb(need)} of memory, more than the {_gb(MAX_MEMORY_BYTES)} limit: measure fewer "
                                 "refreshes or fewer lines (report.lines)" + (", or a slower sensor" if samples else ""))


def _build(v: dict[str, Any], src: _Sources, refresh: Fraction) -> PipelineConfig:
    """Step 5: the typed, integer-ns :class:`PipelineConfig` of checked values."""
    rate = v["sensor.rate_hz"]
    poll = v["sensor.transport_poll_hz"]
    lead = v["input.late_lead_ms"]
    view = v["input.view"]
    warp = WarpConfig(v["warp.mode"], _ns(v["warp.lead_ms"]), v["warp.duration_ms"], v["warp.interpolate_scanlines"], v["warp.bands"], v["warp.pacer"])
    stream = None
    if v["stream.enabled"]:
        stream = StreamConfig(v["server.warp"], _ns(v["server.phase_ms"]), v["server.compositor_ms"], v["encoder.ms"], v["encoder.slices"],
                              v["encoder.bitrate_mbps"] * 1e6, v["network.one_way_ms"], v["network.bandwidth_mbps"] * 1e6,
                              v["network.loss"], v["network.on_loss"], v["decoder.ms"], v["client.warp"],
                              _ns(v["client.max_warp_ms"]), v["client.on_stale"], v["server.pacing"], v["client.pose_up"])
        # the client compositor runs once per refresh like a late warp (latency/streaming.py)
        warp = WarpConfig("late", _ns(v["client.lead_ms"]), v["client.compositor_ms"], False, 1, v["client.pacer"])
        if v["server.warp"] == "view-bypass" and view == "simulation":
            view = "render"
    return PipelineConfig(
        name=v["name"] or src.path.stem,
        path=src.where,
        headset=src.headset_label,
        article=ArticleRef(v["article.diagram"], v["article.top_ms"], v["article.bottom_ms"], v["article.lowest_ms"], v["article.highest_ms"]),
        frames=v["run.frames"],
        warmup_frames=v["run.warmup_frames"],
        seed=v["run.seed"],
        lines=0 if v["report.lines"] == "all" else v["report.lines"],
        sensor=SensorConfig(None if rate == "ideal" else rate, _ns(v["sensor.jitter_ms"]), _ns(v["sensor.filter_delay_ms"]), None if poll == "none" else poll, v["sensor.os_delay_ms"]),
        cpu=CpuConfig(v["cpu.threads"], v["cpu.pacing"], v["cpu.input_ms"], v["cpu.simulation_ms"], v["cpu.render_ms"], v["cpu.render_start"], _ns(v["cpu.render_offset_ms"])),
        input=InputConfig(view, None if lead == "off" else _ns(lead)),
        gpu=GpuConfig(v["gpu.draw_ms"], v["gpu.start"], _ns(v["gpu.stream_lag_ms"]), v["gpu.buffered_frames"], v["gpu.sync_after_swap"], v["gpu.count"]),
        present=PresentConfig(v["present.mode"], v["present.swap_chain"]),
        warp=warp,
        display=DisplayConfig(refresh, v["display.width_px"], v["display.height_px"], v["display.fov_deg"], _ns(v["display.processing_ms"]),
                              v["display.buffered_frames"], _ns(v["display.switching_ms"]), v["display.persistence"], _ns(v["display.illumination_ms"])),
        scanout=ScanoutConfig(v["scanout.direction"], v["scanout.eyes"], _ns(v["scanout.vblank_ms"])),
        values={k: (x.kind if isinstance(x, DistSpec) else x) for k, x in v.items()},
        stream=stream,
    )


def load_pipeline(
    name: str,
    headset: str | None = None,
    sets: list[str] | tuple[str, ...] = (),
    frames: int | None = None,
    seed: int | None = None,
) -> PipelineConfig:
    """Load pipeline ``name`` (a shipped name or a file), combined with ``headset`` and overrides:
    merge the sources, check each value, check the pairs, check the memory, build."""
    src = _merge_sources(name, headset, sets, frames, seed)
    values = _check_values(src)
    refresh = Fraction(values["display.refresh_hz"]).limit_denominator(1_000_000)
    period = period_ns(refresh)
    _check_pairs(values, src, period)
    cfg = _build(values, src, refresh)
    _check_memory(values, src, cfg.scan_lines, period)
    return cfg
