"""Pipeline configs: load, combine with a headset, apply ``--set`` overrides, validate, convert units.

Order of precedence (last wins): schema defaults, the pipeline file, the headset's ``sensor``,
``scanout`` and ``display`` sections (which replace the pipeline's sections whole), then
``--set key.path=value`` overrides. Every value is checked against :data:`latency.schema.SCHEMA`
and converted once to integer nanoseconds; a bad value raises :class:`LatencyConfigError` whose
``where`` is ``FILE: key.path`` (the file the value came from, or ``--set``).
"""

from __future__ import annotations

import difflib
import math
import tomllib
from dataclasses import dataclass, field
from fractions import Fraction
from pathlib import Path
from typing import Any

import configs
from latency.distributions import LIMIT_WHY, MAX_DURATION_MS, NS_PER_MS, DistSpec, parse_dist
from latency.errors import LatencyConfigError
from latency.schema import HEADSET_SECTIONS, SCHEMA, Key, sections
from warp.pacing import DisplayTiming, photon_delay_ns

__all__ = [
    "PipelineConfig", "SensorConfig", "CpuConfig", "InputConfig", "GpuConfig", "PresentConfig",
    "WarpConfig", "DisplayConfig", "ScanoutConfig", "ArticleRef", "load_pipeline", "parse_set",
    "MAX_FRAMES", "MAX_MEMORY_BYTES", "MAX_RATE_HZ", "MIN_RATE_HZ", "memory_estimate", "CHUNK_CELLS",
]

#: The most measured refreshes of one run: an hour at 277 Hz (the one-hour benchmark is 324,012
#: refreshes at 90 Hz). Memory grows with refreshes and measured lines, see :func:`memory_estimate`.
MAX_FRAMES = 1_000_000
#: The most memory (bytes, estimated up front) one run may ask for.
MAX_MEMORY_BYTES = 16 * 2**30
#: Rates (display refresh, sensor, HID polling) in Hz: at most 10 kHz, faster than any display,
#: IMU or USB poll (8 kHz), so an hour of samples fits in memory; at least one per
#: :data:`MAX_DURATION_MS`, so a period is a legal duration.
MAX_RATE_HZ = 10_000.0
MIN_RATE_HZ = 1000.0 / MAX_DURATION_MS
_RATE_WHY = "faster than any display, IMU or 8 kHz USB poll; an hour of samples must fit in memory"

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
        return 1e9 / float(self.refresh_hz)


@dataclass(frozen=True)
class ScanoutConfig:
    direction: str
    eyes: str
    vblank_ns: int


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

    @property
    def scan_lines(self) -> int:
        """Lines along the scan axis across the panel: rows for vertical scans, columns for
        horizontal ones; both eyes' lines when the eyes are scanned one after the other."""
        vertical = self.scanout.direction in ("top-to-bottom", "bottom-to-top")
        n = self.display.height_px if vertical else self.display.width_px
        return 2 * n if self.scanout.eyes == "sequential" else n

    @property
    def timing(self) -> DisplayTiming:
        """The panel's scanout and photon timing (:mod:`warp.pacing`, shared with the compositor)."""
        d = self.display
        delay = photon_delay_ns(d.processing_ns, d.buffered_frames, d.period_ns, d.switching_ns,
                                d.illumination_ns if d.persistence == "low" else None)
        return DisplayTiming(self.scan_lines, self.scanout.vblank_ns, delay)


def _unknown(key: str, known: tuple[str, ...] | None = None) -> str:
    """``unknown key``, with the nearest known key when one is close (``did you mean gpu.draw_ms?``)."""
    near = difflib.get_close_matches(key, known if known is not None else tuple(SCHEMA), n=1, cutoff=0.75)
    return f"unknown key; did you mean {near[0]}?" if near else "unknown key"


def _flatten(table: dict[str, Any], where: str, allowed_sections: tuple[str, ...], allowed_top: tuple[str, ...]) -> dict[str, Any]:
    """``{"cpu": {"render_ms": 4}}`` -> ``{"cpu.render_ms": 4}``, rejecting unknown keys."""
    flat: dict[str, Any] = {}
    for key, value in table.items():
        if key in allowed_sections:
            if not isinstance(value, dict):
                raise LatencyConfigError(f"{where}: {key}", f"must be a table, got {value!r}")
            for sub, v in value.items():
                full = f"{key}.{sub}"
                if full not in SCHEMA:
                    raise LatencyConfigError(f"{where}: {full}", _unknown(full))
                flat[full] = v
        elif key in allowed_top:
            flat[key] = value
        else:
            raise LatencyConfigError(f"{where}: {key}", _unknown(key, allowed_sections + allowed_top))
    return flat


def parse_set(item: str) -> tuple[str, Any]:
    """Parse one ``--set key.path=value``: the value is read as TOML, or else taken as a bare string."""
    key, sep, raw = item.partition("=")
    key = key.strip()
    if not sep or not key:
        raise LatencyConfigError(f"--set: {item}", "expected key.path=value")
    if key not in SCHEMA:
        raise LatencyConfigError(f"--set: {key}", _unknown(key))
    try:
        value = tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw.strip()
    return key, value


def _is_num(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _unit(key: Key) -> str:
    """`` ms`` for a key in ms; nothing for a unitless key (written ``-`` in the schema)."""
    return "" if key.unit in ("-", "") else f" {key.unit}"


def _check_rate(at: str, value: float) -> float:
    if not MIN_RATE_HZ <= value <= MAX_RATE_HZ:
        raise LatencyConfigError(at, f"must be between {MIN_RATE_HZ:.3g} Hz (a period of {MAX_DURATION_MS} ms) "
                                 f"and {MAX_RATE_HZ:g} Hz ({_RATE_WHY}), got {value!r}")
    return value


def _check(path: str, key: Key, value: Any, where: str, base: Path | None) -> Any:
    """Validate one value against its schema key; return it typed (dists parsed)."""
    at = f"{where}: {path}"
    k = key.kind
    if k == "dist":
        return parse_dist(value, at, key.positive, base)
    if k == "fov":
        if not isinstance(value, dict) or set(value) != {"left", "right", "up", "down"} or not all(_is_num(v) for v in value.values()):
            raise LatencyConfigError(at, "must be a table {left, right, up, down} of degrees")
        if not (-90 < value["left"] < value["right"] < 90 and -90 < value["down"] < value["up"] < 90):
            raise LatencyConfigError(at, "need -90 < left < right < 90 and -90 < down < up < 90 degrees")
        return {n: float(v) for n, v in value.items()}
    if k in ("rate", "lead"):
        words = key.choices if k == "rate" else ("off",)
        if isinstance(value, str):
            if value not in words:
                raise LatencyConfigError(at, f"must be a number of {key.unit} or {' or '.join(repr(w) for w in words)}, got {value!r}")
            return value
        if not _is_num(value) or value <= 0:
            raise LatencyConfigError(at, f"must be > 0 {key.unit} (or {' or '.join(repr(w) for w in words)}), got {value!r}")
        if k == "rate":
            return _check_rate(at, float(value))
        if value > MAX_DURATION_MS:
            raise LatencyConfigError(at, f"must be <= {MAX_DURATION_MS} ms ({LIMIT_WHY}), got {value!r}")
        return float(value)
    if k == "lines":
        if value == "all":
            return value
        if not isinstance(value, int) or isinstance(value, bool) or value < 3 or value % 2 == 0:
            raise LatencyConfigError(at, f"must be an odd number of lines >= 3 (so there is a middle one) or \"all\", got {value!r}")
        if key.maximum is not None and value > key.maximum:
            raise LatencyConfigError(at, f"must be <= {key.maximum:g} lines ({key.why}), got {value!r}")
        return value
    if k == "bool":
        if not isinstance(value, bool):
            raise LatencyConfigError(at, f"must be true or false, got {value!r}")
        return value
    if k == "str":
        if not isinstance(value, str):
            raise LatencyConfigError(at, f"must be a string, got {value!r}")
        if key.choices and value not in key.choices:
            raise LatencyConfigError(at, f"must be one of {', '.join(key.choices)}, got {value!r}")
        return value
    if k == "int":
        if not isinstance(value, int) or isinstance(value, bool):
            raise LatencyConfigError(at, f"must be an integer, got {value!r}")
        if key.choices and str(value) not in key.choices:
            raise LatencyConfigError(at, f"must be one of {', '.join(key.choices)}, got {value!r}")
    elif k == "float":
        if not _is_num(value):
            raise LatencyConfigError(at, f"must be a number ({key.unit}), got {value!r}")
        value = float(value)
    if key.positive and value <= 0:
        raise LatencyConfigError(at, f"must be > 0{_unit(key)}, got {value!r}")
    if key.minimum is not None and value < key.minimum:
        raise LatencyConfigError(at, f"must be >= {key.minimum:g}{_unit(key)}, got {value!r}")
    if key.maximum is not None and value > key.maximum:
        raise LatencyConfigError(at, f"must be <= {key.maximum:g}{_unit(key)} ({key.why}), got {value!r}")
    if k == "float" and key.unit == "ms" and value > MAX_DURATION_MS:
        raise LatencyConfigError(at, f"must be <= {MAX_DURATION_MS} ms ({LIMIT_WHY}), got {value!r}")
    if k == "float" and key.unit == "Hz":
        return _check_rate(at, value)
    return value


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


def load_pipeline(
    name: str,
    headset: str | None = None,
    sets: list[str] | tuple[str, ...] = (),
    frames: int | None = None,
    seed: int | None = None,
) -> PipelineConfig:
    """Load pipeline ``name`` (a shipped name or a file), combined with ``headset`` and overrides."""
    path, table = _load("pipelines", name)
    where = str(path)
    flat = _flatten(table, where, tuple(sections()), ("name", "headset"))
    origin = {k: where for k in flat}
    bases = {k: path.parent for k in flat}

    headset_name = headset or flat.get("headset") or ""
    if not isinstance(headset_name, str):
        raise LatencyConfigError(f"{where}: headset", f"must be a string, got {headset_name!r}")
    headset_label = ""
    if headset_name:
        hpath, htable = _load("headsets", headset_name)
        hflat = _flatten(htable, str(hpath), HEADSET_SECTIONS, ("name",))
        label = hflat.pop("name", hpath.stem)
        headset_label = label if isinstance(label, str) else hpath.stem
        for k in [k for k in flat if k.split(".", 1)[0] in HEADSET_SECTIONS]:
            del flat[k]
        for k, v in hflat.items():
            flat[k] = v
            origin[k] = str(hpath)
            bases[k] = hpath.parent

    for item in sets:
        k, v = parse_set(item)
        flat[k] = v
        origin[k] = "--set"
        bases[k] = Path.cwd()
    if frames is not None:
        flat["run.frames"], origin["run.frames"] = frames, "--frames"
    if seed is not None:
        flat["run.seed"], origin["run.seed"] = seed, "--seed"

    values: dict[str, Any] = {}
    for key_path, key in SCHEMA.items():
        if key_path in flat:
            values[key_path] = _check(key_path, key, flat[key_path], origin[key_path], bases.get(key_path))
        elif key.kind == "dist":
            values[key_path] = parse_dist(key.default, key_path, key.positive)
        else:
            values[key_path] = key.default

    def at(k: str) -> str:
        return f"{origin.get(k, where)}: {k}"

    def rank(k: str) -> int:
        o = origin.get(k)
        return 0 if o is None else _RANK.get(o, 2 if o != where else 1)

    v = values
    refresh = Fraction(v["display.refresh_hz"]).limit_denominator(1_000_000)
    period_ns = 1e9 / float(refresh)

    def shorter_than_period(k: str, ns: int) -> None:
        if ns < period_ns:
            return
        if rank("display.refresh_hz") > rank(k):     # the refresh rate came later: it broke the pair
            raise LatencyConfigError(at("display.refresh_hz"), f"a frame period of {period_ns / 1e6:.3f} ms is not longer "
                                     f"than {k} = {ns / 1e6:g} ms (from {origin.get(k, 'the defaults')})")
        raise LatencyConfigError(at(k), f"must be shorter than the frame period ({period_ns / 1e6:.3f} ms)")

    vblank_ns = _ns(v["scanout.vblank_ms"])
    shorter_than_period("scanout.vblank_ms", vblank_ns)
    lead = v["input.late_lead_ms"]
    late_lead_ns = None if lead == "off" else _ns(lead)
    if late_lead_ns is not None:
        shorter_than_period("input.late_lead_ms", late_lead_ns)
    warp_lead_ns = _ns(v["warp.lead_ms"])
    if v["warp.mode"] != "none":        # without a warp the lead is never used
        shorter_than_period("warp.lead_ms", warp_lead_ns)
    if v["cpu.render_offset_ms"] > 0 and v["cpu.threads"] != 2:
        raise LatencyConfigError(at("cpu.render_offset_ms"), "the render thread's offset needs cpu.threads = 2")
    if v["warp.mode"] == "none" and v["present.mode"] == "immediate" and v["gpu.count"] > 1:
        raise LatencyConfigError(at("gpu.count"), "alternate frame rendering needs present.mode = \"vsync\"")

    vertical = v["scanout.direction"] in ("top-to-bottom", "bottom-to-top")
    scan_lines = (v["display.height_px"] if vertical else v["display.width_px"]) * (2 if v["scanout.eyes"] == "sequential" else 1)
    lines = scan_lines if v["report.lines"] == "all" else v["report.lines"]
    n_frames = v["run.frames"]
    refreshes = n_frames + v["run.warmup_frames"]
    jittered = v["sensor.rate_hz"] != "ideal" and v["sensor.jitter_ms"] > 0
    samples = int((refreshes + 1) * period_ns / 1e9 * v["sensor.rate_hz"]) if jittered else 0
    need = memory_estimate(refreshes, lines, samples)
    frames_at = "--frames" if origin.get("run.frames") == "--frames" else at("run.frames")
    if n_frames > MAX_FRAMES:
        raise LatencyConfigError(frames_at, f"{n_frames} refreshes would need ~{_gb(need)} of memory at {lines} lines each; "
                                 f"at most {MAX_FRAMES} (an hour at 277 Hz)")
    if need > MAX_MEMORY_BYTES:
        sensor = f" and {samples} jittered sensor samples" if samples else ""
        raise LatencyConfigError(frames_at, f"{n_frames} refreshes at {lines} measured lines each{sensor} would need "
                                 f"~{_gb(need)} of memory, more than the {_gb(MAX_MEMORY_BYTES)} limit: measure fewer "
                                 "refreshes or fewer lines (report.lines)" + (", or a slower sensor" if samples else ""))

    rate = v["sensor.rate_hz"]
    poll = v["sensor.transport_poll_hz"]
    name_value = v["name"] or path.stem
    return PipelineConfig(
        name=name_value,
        path=where,
        headset=headset_label,
        article=ArticleRef(v["article.diagram"], v["article.top_ms"], v["article.bottom_ms"], v["article.lowest_ms"], v["article.highest_ms"]),
        frames=v["run.frames"],
        warmup_frames=v["run.warmup_frames"],
        seed=v["run.seed"],
        lines=0 if v["report.lines"] == "all" else v["report.lines"],
        sensor=SensorConfig(None if rate == "ideal" else rate, _ns(v["sensor.jitter_ms"]), _ns(v["sensor.filter_delay_ms"]), None if poll == "none" else poll, v["sensor.os_delay_ms"]),
        cpu=CpuConfig(v["cpu.threads"], v["cpu.pacing"], v["cpu.input_ms"], v["cpu.simulation_ms"], v["cpu.render_ms"], v["cpu.render_start"], _ns(v["cpu.render_offset_ms"])),
        input=InputConfig(v["input.view"], late_lead_ns),
        gpu=GpuConfig(v["gpu.draw_ms"], v["gpu.start"], _ns(v["gpu.stream_lag_ms"]), v["gpu.buffered_frames"], v["gpu.sync_after_swap"], v["gpu.count"]),
        present=PresentConfig(v["present.mode"], v["present.swap_chain"]),
        warp=WarpConfig(v["warp.mode"], warp_lead_ns, v["warp.duration_ms"], v["warp.interpolate_scanlines"], v["warp.bands"]),
        display=DisplayConfig(refresh, v["display.width_px"], v["display.height_px"], v["display.fov_deg"], _ns(v["display.processing_ms"]),
                              v["display.buffered_frames"], _ns(v["display.switching_ms"]), v["display.persistence"], _ns(v["display.illumination_ms"])),
        scanout=ScanoutConfig(v["scanout.direction"], v["scanout.eyes"], vblank_ns),
        values={k: (x.kind if isinstance(x, DistSpec) else x) for k, x in values.items()},
    )
