"""The building blocks of m2p's config schemas: what a key is (:class:`Key`), the limits every
config shares (durations, rates), and the one check of a value against its key.

Pipelines (latency/) and headsets (:mod:`configs.headsets`, read by latency/ and warp/ alike)
are validated with :func:`check_value`, so a headset file means the same to every layer.
"""

from __future__ import annotations

import difflib
import math
import tomllib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from configs import ConfigError

__all__ = ["Key", "check_value", "check_rate", "flatten", "parse_override", "DistParser", "MAX_DURATION_MS", "LIMIT_WHY",
           "MAX_RATE_HZ", "MIN_RATE_HZ", "RATE_WHY", "DIST_KINDS"]

#: The longest duration (ms) any one config value or draw may take: one minute. A stage or delay
#: longer than that is no part of a frame pipeline, and the bound keeps every simulated time
#: (hours of refreshes plus a few such durations) far inside the int64 nanosecond range (292 years).
MAX_DURATION_MS = 60_000
LIMIT_WHY = "one minute: longer is no stage of a frame pipeline, and simulated int64 ns times must not overflow"
#: Rates (display refresh, sensor, HID polling) in Hz: at most 10 kHz, faster than any display,
#: IMU or USB poll (8 kHz), so an hour of samples fits in memory; at least one per
#: :data:`MAX_DURATION_MS`, so a period is a legal duration.
MAX_RATE_HZ = 10_000.0
MIN_RATE_HZ = 1000.0 / MAX_DURATION_MS
RATE_WHY = "faster than any display, IMU or 8 kHz USB poll; an hour of samples must fit in memory"

DIST_KINDS = ("fixed", "uniform", "normal", "lognormal", "empirical", "replay")
"""The kinds of duration distribution a ``dist`` table may name (latency.distributions)."""

DistParser = Callable[[Any, str, bool, "Path | None"], Any]
"""``parse_dist(value, where, positive, base)``: latency's parser of duration distributions."""


@dataclass(frozen=True)
class Key:
    """One config key: its kind, default, unit (as written in docs), and what it means.

    Kinds: ``float`` / ``int`` / ``bool`` / ``str`` (``choices`` limits a ``str``); ``dist``: a
    duration distribution in ms, a number (fixed) or a table (``positive`` forbids zero);
    ``rate``: Hz (> 0) or one of ``choices``; ``lead``: ms (> 0) or ``"off"``; ``lines``: an odd
    count (>= 3) or ``"all"``; ``fov``: a table ``{left, right, up, down}`` of degrees.
    """

    kind: str
    default: Any
    unit: str
    doc: str
    choices: tuple[str, ...] = ()
    minimum: float | None = None      # inclusive lower bound
    positive: bool = False            # strictly greater than zero
    optional: bool = False            # may be absent (default None)
    maximum: float | None = None      # inclusive upper bound (ints); ms and Hz keys share the limits above
    why: str = ""                     # why the upper bound is there, said in the error


def _is_num(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _unit(key: Key) -> str:
    """`` ms`` for a key in ms; nothing for a unitless key (written ``-`` in the schema)."""
    return "" if key.unit in ("-", "") else f" {key.unit}"


def check_rate(at: str, value: float) -> float:
    """``value`` (Hz) if it is within MIN_RATE_HZ .. MAX_RATE_HZ, else ConfigError at ``at``."""
    if not MIN_RATE_HZ <= value <= MAX_RATE_HZ:
        raise ConfigError(at, f"must be between {MIN_RATE_HZ:.3g} Hz (a period of {MAX_DURATION_MS} ms) "
                          f"and {MAX_RATE_HZ:g} Hz ({RATE_WHY}), got {value!r}")
    return value


def _dist_shape(value: Any, at: str, positive: bool) -> Any:
    """Without latency's parser: a number of ms bounded as latency bounds it (the same messages),
    or a table naming a known ``dist`` (its parameters are latency's to check)."""
    if isinstance(value, dict):
        if value.get("dist") not in DIST_KINDS:
            raise ConfigError(at, f"dist must be one of {', '.join(DIST_KINDS)}, got {value.get('dist')!r}")
        return value
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(at, f"duration must be a number of milliseconds, got {value!r}")
    ms = float(value)
    if not math.isfinite(ms) or ms < 0 or (positive and ms == 0):
        raise ConfigError(at, f"duration must be {'> 0' if positive else '>= 0'} ms, got {ms:g}")
    if ms > MAX_DURATION_MS:
        raise ConfigError(at, f"duration must be <= {MAX_DURATION_MS} ms ({LIMIT_WHY}), got {ms:g}")
    return ms


def check_value(path: str, key: Key, value: Any, where: str, base: Path | None = None,
                parse_dist: DistParser | None = None) -> Any:
    """Validate one value against its schema key; return it typed. ``where`` names the file the
    value came from (errors say ``where: path``). Raises :class:`configs.ConfigError`.

    ``dist`` keys (duration distributions) are parsed by ``parse_dist(value, "where: path",
    positive, base)`` (latency passes its parser); without one, a dist must be a number of ms,
    bounded and worded as latency's parser does, or a table naming one of :data:`DIST_KINDS`,
    and is returned as given.
    """
    at = f"{where}: {path}"
    k = key.kind
    if k == "dist":
        if parse_dist is not None:
            return parse_dist(value, at, key.positive, base)
        return _dist_shape(value, at, key.positive)
    if k == "fov":
        if not isinstance(value, dict) or set(value) != {"left", "right", "up", "down"} or not all(_is_num(v) for v in value.values()):
            raise ConfigError(at, "must be a table {left, right, up, down} of degrees")
        if not (-90 < value["left"] < value["right"] < 90 and -90 < value["down"] < value["up"] < 90):
            raise ConfigError(at, "need -90 < left < right < 90 and -90 < down < up < 90 degrees")
        return {n: float(v) for n, v in value.items()}
    if k in ("rate", "lead"):
        words = key.choices if k == "rate" else ("off",)
        if isinstance(value, str):
            if value not in words:
                raise ConfigError(at, f"must be a number of {key.unit} or {' or '.join(repr(w) for w in words)}, got {value!r}")
            return value
        if not _is_num(value) or value <= 0:
            raise ConfigError(at, f"must be > 0 {key.unit} (or {' or '.join(repr(w) for w in words)}), got {value!r}")
        if k == "rate":
            return check_rate(at, float(value))
        if value > MAX_DURATION_MS:
            raise ConfigError(at, f"must be <= {MAX_DURATION_MS} ms ({LIMIT_WHY}), got {value!r}")
        return float(value)
    if k == "lines":
        if value == "all":
            return value
        if not isinstance(value, int) or isinstance(value, bool) or value < 3 or value % 2 == 0:
            raise ConfigError(at, f"must be an odd number of lines >= 3 (so there is a middle one) or \"all\", got {value!r}")
        if key.maximum is not None and value > key.maximum:
            raise ConfigError(at, f"must be <= {key.maximum:g} lines ({key.why}), got {value!r}")
        return value
    if k == "bool":
        if not isinstance(value, bool):
            raise ConfigError(at, f"must be true or false, got {value!r}")
        return value
    if k == "str":
        if not isinstance(value, str):
            raise ConfigError(at, f"must be a string, got {value!r}")
        if key.choices and value not in key.choices:
            raise ConfigError(at, f"must be one of {', '.join(key.choices)}, got {value!r}")
        return value
    if k == "int":
        if not isinstance(value, int) or isinstance(value, bool):
            raise ConfigError(at, f"must be an integer, got {value!r}")
        if key.choices and str(value) not in key.choices:
            raise ConfigError(at, f"must be one of {', '.join(key.choices)}, got {value!r}")
    elif k == "float":
        if not _is_num(value):
            raise ConfigError(at, f"must be a number ({key.unit}), got {value!r}")
        value = float(value)
    if key.positive and value <= 0:
        raise ConfigError(at, f"must be > 0{_unit(key)}, got {value!r}")
    if key.minimum is not None and value < key.minimum:
        raise ConfigError(at, f"must be >= {key.minimum:g}{_unit(key)}, got {value!r}")
    if key.maximum is not None and value > key.maximum:
        raise ConfigError(at, f"must be <= {key.maximum:g}{_unit(key)} ({key.why}), got {value!r}")
    if k == "float" and key.unit == "ms" and value > MAX_DURATION_MS:
        raise ConfigError(at, f"must be <= {MAX_DURATION_MS} ms ({LIMIT_WHY}), got {value!r}")
    if k == "float" and key.unit == "Hz":
        return check_rate(at, value)
    return value


def unknown_key(key: str, known) -> str:
    """``unknown key``, with the nearest of ``known`` when one is close (``did you mean gpu.draw_ms?``)."""
    near = difflib.get_close_matches(key, list(known), n=1, cutoff=0.75)
    return f"unknown key; did you mean {near[0]}?" if near else "unknown key"


def flatten(table: dict[str, Any], where: str, allowed_sections: tuple[str, ...], allowed_top: tuple[str, ...],
            schema: dict[str, Key]) -> dict[str, Any]:
    """``{"cpu": {"render_ms": 4}}`` -> ``{"cpu.render_ms": 4}``, rejecting unknown keys."""
    flat: dict[str, Any] = {}
    for key, value in table.items():
        if key in allowed_sections:
            if not isinstance(value, dict):
                raise ConfigError(f"{where}: {key}", f"must be a table, got {value!r}")
            for sub, v in value.items():
                full = f"{key}.{sub}"
                if full not in schema:
                    raise ConfigError(f"{where}: {full}", unknown_key(full, schema))
                flat[full] = v
        elif key in allowed_top:
            flat[key] = value
        else:
            raise ConfigError(f"{where}: {key}", unknown_key(key, allowed_sections + allowed_top))
    return flat


def parse_override(item: str, schema: dict[str, Key]) -> tuple[str, Any]:
    """One ``--set key.path=value`` for a key of ``schema``: the value is read as TOML, or else
    taken as a bare string (checked later, with the key's own rule). ConfigError at ``--set``."""
    key, sep, raw = item.partition("=")
    key = key.strip()
    if not sep or not key:
        raise ConfigError(f"--set: {item}", "expected key.path=value")
    if key not in schema:
        raise ConfigError(f"--set: {key}", unknown_key(key, schema))
    try:
        value = tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw.strip()
    return key, value
