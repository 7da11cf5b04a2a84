"""Duration distributions, parsed from config values (milliseconds) and drawn as integer nanoseconds.

A config value is either a number (a fixed duration) or a table with ``dist``:

* ``{ dist = "fixed", ms = 2.0 }``
* ``{ dist = "uniform", low_ms = 0.0, high_ms = 2.0 }``
* ``{ dist = "normal", mean_ms = 9.0, sd_ms = 0.5 }`` (truncated at zero: negative draws are redrawn)
* ``{ dist = "lognormal", median_ms = 9.0, sigma = 0.1 }`` (sigma of the natural log)
* ``{ dist = "empirical", csv = "frame-times.csv", column = "frame_ms" }``: measured values drawn
  with replacement; the path is relative to the config file. Without ``column``, a ``warpd serve``
  run's per-refresh CSV (``--stats-out RUN.json`` writes ``RUN.csv``) gives its warp times: the
  ``warp_work`` (ns) of the refreshes whose warp drew a client frame (``warped`` >= 0; idle
  clear-only refreshes are not warp times); any other CSV its ``frame_ms`` column.
* ``{ dist = "replay", csv = "RUN-stages.csv", column = "game_ms" }``: the same values in their
  order, from the first row (again from the first when they run out), so the slow stretches of
  a measured run stay together as they happened, which draws with replacement break up.

:class:`DistSpec` is the parsed, validated form; :meth:`DistSpec.bind` ties it to the run's one
generator. Draws come in blocks (one generator call per block), in the order the simulation asks,
so the same seed gives the same run.
"""

from __future__ import annotations

import csv
import io
from dataclasses import dataclass, field, replace
from itertools import chain, cycle, repeat
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from configs.schema import LIMIT_WHY, MAX_DURATION_MS
from devices.files import file_problem
from latency.errors import LatencyConfigError, LatencyError

__all__ = ["DistSpec", "Sampler", "parse_dist", "NS_PER_MS", "MAX_DURATION_MS", "MAX_SIGMA", "LIMIT_WHY"]

NS_PER_MS = 1_000_000
_BLOCK = 512

# MAX_DURATION_MS (one minute) and LIMIT_WHY are every config's limits (configs.schema).
MAX_DURATION_NS = MAX_DURATION_MS * NS_PER_MS
#: The widest lognormal (sigma of the natural log): one draw in 10^4 is already e^(4 * 3.7) ~ 3e6
#: times the median, so a wider one draws durations beyond :data:`MAX_DURATION_MS`.
MAX_SIGMA = 4.0

_PARAMS = {
    "fixed": ("ms",),
    "uniform": ("low_ms", "high_ms"),
    "normal": ("mean_ms", "sd_ms"),
    "lognormal": ("median_ms", "sigma"),
    "empirical": ("csv", "column"),
    "replay": ("csv", "column"),
}


@dataclass(frozen=True)
class DistSpec:
    """A validated distribution: ``kind`` and its parameters (ns, or sigma; ``values_ns`` for empirical)."""

    kind: str
    a: float = 0.0                      # fixed value, low, mean or median (ns)
    b: float = 0.0                      # high, sd (ns) or sigma
    values_ns: tuple[int, ...] = ()
    where: str = field(default="", compare=False)   # ``FILE: key.path`` it came from, for errors

    @property
    def mean_ns(self) -> float:
        """The distribution's mean (ns), ignoring the truncation of a normal."""
        if self.kind == "fixed":
            return self.a
        if self.kind == "uniform":
            return (self.a + self.b) / 2
        if self.kind == "normal":
            return self.a
        if self.kind == "lognormal":
            return self.a * float(np.exp(self.b**2 / 2))
        return float(np.mean(self.values_ns))

    def bind(self, rng: np.random.Generator) -> "Sampler":
        return Sampler(self, rng)


class Sampler:
    """Draws integer nanoseconds from one :class:`DistSpec` with a shared generator.

    ``draw()`` gives one duration in ns (never negative). It is the ``__next__`` of an iterator
    over the draws (a C call, no Python frame: the model calls it several times a refresh): a
    fixed duration repeated, or the blocks of :meth:`_block` one after the other, each block
    drawn from the generator when the draw that needs it is asked for (the first at the first
    draw), so the generator is called at the same points of the run as one block at a time."""

    __slots__ = ("spec", "_rng", "draw")

    def __init__(self, spec: DistSpec, rng: np.random.Generator) -> None:
        self.spec = spec
        self._rng = rng
        if spec.kind == "fixed":
            self.draw: Callable[[], int] = repeat(int(round(spec.a))).__next__
        elif spec.kind == "replay":
            self.draw = cycle(spec.values_ns).__next__
        else:
            self.draw = chain.from_iterable(iter(self._block, None)).__next__

    def _block(self) -> list[int]:
        s, rng = self.spec, self._rng
        if s.kind == "uniform":
            x = rng.uniform(s.a, s.b, _BLOCK)
        elif s.kind == "normal":
            x = rng.normal(s.a, s.b, _BLOCK)
            bad = x < 0
            while bad.any():
                x[bad] = rng.normal(s.a, s.b, int(bad.sum()))
                bad = x < 0
        elif s.kind == "lognormal":
            x = s.a * np.exp(rng.normal(0.0, s.b, _BLOCK))
        else:
            x = rng.choice(np.asarray(s.values_ns, dtype=np.float64), _BLOCK)
        # a legal normal or lognormal can still draw past the limit; never let it wrap int64
        top = float(np.max(x))
        if not top <= MAX_DURATION_NS:
            raise LatencyError(s.where or s.kind, f"a {s.kind} draw of {top / NS_PER_MS:.4g} ms exceeds the "
                               f"{MAX_DURATION_MS} ms limit of one duration ({LIMIT_WHY}): narrow the distribution")
        return np.rint(x).astype(np.int64).tolist()


def _num(value: Any, where: str, name: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise LatencyConfigError(where, f"{name} must be a number of milliseconds, got {value!r}")
    return float(value)


def _read_text(path: Path) -> str:
    """The file's text, which must be UTF-8; bad bytes are a one-line error naming their line."""
    try:
        data = path.read_bytes()
    except OSError as err:
        raise LatencyConfigError(str(path), err.strerror or str(err)) from None
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as err:
        line = data.count(b"\n", 0, err.start) + 1
        raise LatencyConfigError(f"{path}:{line}", f"not UTF-8 text (byte 0x{data[err.start]:02x} at offset {err.start})") from None


def _read_csv(path: Path, column: str, where: str, positive: bool) -> tuple[int, ...]:
    if (problem := file_problem(path, "CSV file")):
        raise LatencyConfigError(where, f"empirical csv {str(path)!r}: {problem}")
    values: list[int] = []
    reader = csv.DictReader(io.StringIO(_read_text(path), newline=""))
    try:
        if reader.fieldnames is None or column not in reader.fieldnames:
            raise LatencyConfigError(where, f"{path}: no column {column!r} (columns: {reader.fieldnames})")
        for row in reader:
            line = reader.line_num
            try:
                ms = float(row[column])
            except (TypeError, ValueError):
                raise LatencyConfigError(f"{path}:{line}", f"{column}: not a number: {row[column]!r}") from None
            if ms < 0 or (positive and ms == 0) or not np.isfinite(ms):
                raise LatencyConfigError(f"{path}:{line}", f"{column}: must be {'> 0' if positive else '>= 0'} ms, got {ms}")
            if ms > MAX_DURATION_MS:
                raise LatencyConfigError(f"{path}:{line}", f"{column}: must be <= {MAX_DURATION_MS} ms ({LIMIT_WHY}), got {ms:g}")
            values.append(int(round(ms * NS_PER_MS)))
    except csv.Error as err:
        raise LatencyConfigError(f"{path}:{reader.line_num}", f"not a CSV file: {err}") from None
    if not values:
        raise LatencyConfigError(where, f"{path}: no rows")
    return tuple(values)


def parse_dist(value: Any, where: str, positive: bool, base: Path | None = None) -> DistSpec:
    """Parse a config value (ms) into a :class:`DistSpec`; ``where`` is ``FILE: key.path`` for errors.

    ``positive`` forbids a zero duration (a stage that does work); delays may be zero.
    """
    bound = "> 0" if positive else ">= 0"

    def check(ms: float, name: str) -> float:
        if not np.isfinite(ms) or ms < 0 or (positive and ms == 0):
            raise LatencyConfigError(where, f"{name} must be {bound} ms, got {ms:g}")
        if ms > MAX_DURATION_MS:
            raise LatencyConfigError(where, f"{name} must be <= {MAX_DURATION_MS} ms ({LIMIT_WHY}), got {ms:g}")
        return ms * NS_PER_MS

    return replace(_parse(value, where, positive, base, check), where=where)


def _parse(value: Any, where: str, positive: bool, base: Path | None,
           check: Callable[[float, str], float]) -> DistSpec:
    """The body of :func:`parse_dist`; ``check(ms, name)`` bounds one duration and returns it in ns."""
    if not isinstance(value, dict):
        return DistSpec("fixed", check(_num(value, where, "duration"), "duration"))
    kind = value.get("dist")
    if kind not in _PARAMS:
        raise LatencyConfigError(where, f"dist must be one of {', '.join(_PARAMS)}, got {kind!r}")
    params = _PARAMS[kind]
    extra = sorted(set(value) - {"dist", *params})
    if extra:
        raise LatencyConfigError(where, f"unknown key {extra[0]!r} for a {kind} distribution (keys: {', '.join(params)})")
    missing = [p for p in params if p not in value and not (kind in ("empirical", "replay") and p == "column")]
    if missing:
        raise LatencyConfigError(where, f"a {kind} distribution needs {', '.join(missing)}")
    if kind == "fixed":
        return DistSpec("fixed", check(_num(value["ms"], where, "ms"), "ms"))
    if kind == "uniform":
        lo = _num(value["low_ms"], where, "low_ms") * NS_PER_MS
        if not lo >= 0:
            raise LatencyConfigError(where, f"low_ms must be >= 0 ms, got {lo / NS_PER_MS:g}")
        hi = check(_num(value["high_ms"], where, "high_ms"), "high_ms")
        if hi <= lo:
            raise LatencyConfigError(where, f"high_ms must be greater than low_ms ({hi / NS_PER_MS:g} <= {lo / NS_PER_MS:g})")
        return DistSpec("uniform", lo, hi)
    if kind == "normal":
        mean = check(_num(value["mean_ms"], where, "mean_ms"), "mean_ms")
        sd = _num(value["sd_ms"], where, "sd_ms")
        if sd < 0:
            raise LatencyConfigError(where, f"sd_ms must be >= 0 ms, got {sd:g}")
        if not sd <= MAX_DURATION_MS:
            raise LatencyConfigError(where, f"sd_ms must be <= {MAX_DURATION_MS} ms ({LIMIT_WHY}), got {sd:g}")
        if positive and mean == 0:
            raise LatencyConfigError(where, "mean_ms must be > 0 ms, got 0")
        return DistSpec("normal", mean, sd * NS_PER_MS)
    if kind == "lognormal":
        median = _num(value["median_ms"], where, "median_ms")
        if median <= 0:
            raise LatencyConfigError(where, f"median_ms must be > 0 ms, got {median:g}")
        check(median, "median_ms")
        sigma = _num(value["sigma"], where, "sigma")
        if sigma < 0:
            raise LatencyConfigError(where, f"sigma must be >= 0, got {sigma:g}")
        if not sigma <= MAX_SIGMA:
            raise LatencyConfigError(where, f"sigma must be <= {MAX_SIGMA:g} (a wider lognormal draws durations "
                                     f"beyond the {MAX_DURATION_MS} ms limit), got {sigma:g}")
        return DistSpec("lognormal", median * NS_PER_MS, sigma)
    name = value["csv"]
    column = value.get("column")
    if not isinstance(name, str) or not isinstance(column, (str, type(None))):
        raise LatencyConfigError(where, "csv and column must be strings")
    path = Path(name)
    if not path.is_absolute() and base is not None:
        path = base / path
    if column is None:
        warpd = _read_warpd_run(path, where, positive)
        if warpd is not None:
            return DistSpec(kind, values_ns=warpd)
        column = "frame_ms"
    return DistSpec(kind, values_ns=_read_csv(path, column, where, positive))


WARPD_RUN_COLUMNS = ("warp_work", "warped")
"""The columns that make a CSV a ``warpd serve`` run's per-refresh records (warp.daemon.records)."""


def _read_warpd_run(path: Path, where: str, positive: bool) -> tuple[int, ...] | None:
    """The warp times (ns) of a ``warpd serve`` run's per-refresh CSV: ``warp_work`` of the rows
    whose warp drew a client frame (``warped`` >= 0); None when the CSV is not one."""
    if (problem := file_problem(path, "CSV file")):
        raise LatencyConfigError(where, f"empirical csv {str(path)!r}: {problem}")
    reader = csv.DictReader(io.StringIO(_read_text(path), newline=""))
    try:
        if reader.fieldnames is None or not set(WARPD_RUN_COLUMNS) <= set(reader.fieldnames):
            return None
        values = []
        for row in reader:
            try:
                work, warped = int(row["warp_work"]), int(row["warped"])
            except (TypeError, ValueError):
                raise LatencyConfigError(f"{path}:{reader.line_num}", f"warp_work, warped: not integers: {row['warp_work']!r}, {row['warped']!r}") from None
            if warped < 0:
                continue                   # an idle clear, or a vsync without a warp
            if work < 0 or (positive and work == 0) or work > MAX_DURATION_NS:
                raise LatencyConfigError(f"{path}:{reader.line_num}", f"warp_work: must be within 0..{MAX_DURATION_MS} ms, got {work} ns")
            values.append(work)
    except csv.Error as err:
        raise LatencyConfigError(f"{path}:{reader.line_num}", f"not a CSV file: {err}") from None
    if not values:
        raise LatencyConfigError(where, f"{path}: no refresh of this warpd run warped a client frame (all idle)")
    return tuple(values)
