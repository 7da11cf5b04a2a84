"""Pipeline configs: load, combine with a headset, apply ``--set`` overrides, validate, convert units.

Order of precedence (last wins): schema defaults, the pipeline file, the headset's ``sensor``,
``scanout`` and ``display`` sections (which replace the pipeline's sections whole), then
``--set key.path=value`` overrides. Every value is checked against :data:`latency.schema.SCHEMA`
and converted once to integer nanoseconds; a bad value raises :class:`LatencyConfigError` whose
``where`` is ``FILE: key.path`` (the file the value came from, or ``--set``).
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from fractions import Fraction
from pathlib import Path
from typing import Any

import configs
from latency.distributions import NS_PER_MS, DistSpec, parse_dist
from latency.errors import LatencyConfigError
from latency.schema import HEADSET_SECTIONS, SCHEMA, Key, sections

__all__ = [
    "PipelineConfig", "SensorConfig", "CpuConfig", "InputConfig", "GpuConfig", "PresentConfig",
    "WarpConfig", "DisplayConfig", "ScanoutConfig", "ArticleRef", "load_pipeline", "parse_set",
]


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
                    raise LatencyConfigError(f"{where}: {full}", "unknown key")
                flat[full] = v
        elif key in allowed_top:
            flat[key] = value
        else:
            raise LatencyConfigError(f"{where}: {key}", "unknown key")
    return flat


def parse_set(item: str) -> tuple[str, Any]:
    """Parse one ``--set key.path=value``: the value is read as TOML, or else taken as a bare string."""
    key, sep, raw = item.partition("=")
    key = key.strip()
    if not sep or not key:
        raise LatencyConfigError(f"--set: {item}", "expected key.path=value")
    if key not in SCHEMA:
        raise LatencyConfigError(f"--set: {key}", "unknown key")
    try:
        value = tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw.strip()
    return key, value


def _is_num(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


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
        return float(value)
    if k == "lines":
        if value == "all":
            return value
        if not isinstance(value, int) or isinstance(value, bool) or value < 3 or value % 2 == 0:
            raise LatencyConfigError(at, f"must be an odd number of lines >= 3 (so there is a middle one) or \"all\", got {value!r}")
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
        raise LatencyConfigError(at, f"must be > 0 {key.unit}, got {value!r}")
    if key.minimum is not None and value < key.minimum:
        raise LatencyConfigError(at, f"must be >= {key.minimum:g} {key.unit}, got {value!r}")
    return value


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
    path, table = configs.load("pipelines", name)
    where = str(path)
    flat = _flatten(table, where, tuple(sections()), ("name", "headset"))
    origin = {k: where for k in flat}
    bases = {k: path.parent for k in flat}

    headset_name = headset or flat.get("headset") or ""
    if not isinstance(headset_name, str):
        raise LatencyConfigError(f"{where}: headset", f"must be a string, got {headset_name!r}")
    headset_label = ""
    if headset_name:
        hpath, htable = configs.load("headsets", headset_name)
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

    v = values
    refresh = Fraction(v["display.refresh_hz"]).limit_denominator(1_000_000)
    period_ns = 1e9 / float(refresh)
    vblank_ns = _ns(v["scanout.vblank_ms"])
    if vblank_ns >= period_ns:
        raise LatencyConfigError(at("scanout.vblank_ms"), f"must be shorter than the frame period ({period_ns / 1e6:.3f} ms)")
    lead = v["input.late_lead_ms"]
    late_lead_ns = None if lead == "off" else _ns(lead)
    if late_lead_ns is not None and late_lead_ns >= period_ns:
        raise LatencyConfigError(at("input.late_lead_ms"), f"must be shorter than the frame period ({period_ns / 1e6:.3f} ms)")
    warp_lead_ns = _ns(v["warp.lead_ms"])
    if warp_lead_ns >= period_ns:
        raise LatencyConfigError(at("warp.lead_ms"), f"must be shorter than the frame period ({period_ns / 1e6:.3f} ms)")
    if v["cpu.render_offset_ms"] > 0 and v["cpu.threads"] != 2:
        raise LatencyConfigError(at("cpu.render_offset_ms"), "the render thread's offset needs cpu.threads = 2")
    if v["warp.mode"] == "none" and v["present.mode"] == "immediate" and v["gpu.count"] > 1:
        raise LatencyConfigError(at("gpu.count"), "alternate frame rendering needs present.mode = \"vsync\"")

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
