"""``vr-latency sweep SPEC.toml``: budget runs over a grid (or a seeded random sample of it) of
pipelines x headsets x config keys, executed on Dask distributed, results as one Parquet file.

The spec (TOML)::

    pipelines = ["vsync", "timewarp"]        # names or files, as for budget
    headsets = ["cv1", "dk2"]                # optional (default: each pipeline's own)
    frames = 600                             # optional (default: each config's run.frames)
    seed = 1                                 # optional (default 0): the sweep's seed
    sample = 20                              # optional: a seeded random sample of 20 grid points
    [grid]
    "display.refresh_hz" = [60, 72, 90, 120]            # a list of values
    "gpu.draw_ms" = { from = 2.0, to = 8.0, step = 2.0 }  # or a range, both ends included

With ``trace = "FILE"`` (any head trace ``vr-trace`` reads; optional ``predict``, ``start`` and
``seconds`` as for ``vr-latency registration``), each point also runs the closed loop
(:func:`latency.registration.registration`) on that trace, and its row gains the figures of
``vr-latency registration PIPELINE --trace FILE ... --json`` (``registration_error_deg.all.p99``,
``registration_error_px...``, the rest under ``registration.``: ``registration.view_latency_ms...``)
and the inputs ``registration.trace``/``.predict``/``.start_s``/``.seconds``.

A point is one pipeline, one headset and one value of every grid key; it is run exactly as
``vr-latency budget PIPELINE --headset H --set KEY=VALUE ... --frames F --seed S --json`` and its
row holds the grid keys (columns named as in the spec), ``pipeline``, ``headset`` (as the spec
names them; empty: the pipeline's own), ``seed`` (derived from the sweep's seed and the point
alone, so results depend neither on worker count nor on order) and every figure of that JSON
object flattened with dots (``view_latency_ms.all.mean``, ``stages.gpu.mean_ms``, ...).

Every point is loaded and checked before anything runs: a bad spec is one line
``error: SPEC: key: what`` and nothing is written.
"""

from __future__ import annotations

import functools
import hashlib
import json
import math
import os
import random
import tempfile
import tomllib
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from itertools import product
from pathlib import Path
from typing import Any

from devices.atomic import atomic_write
from devices.errors import M2PError
from devices.files import file_problem
from latency.config import load_pipeline
from latency.errors import LatencyConfigError, LatencyError
from configs.schema import unknown_key
from latency.report import best_rows  # re-exported: the sweep's rows, ranked (report imports nothing of sweep)
from latency.schema import SCHEMA

__all__ = ["Spec", "Point", "Registration", "registration_figures", "REGISTRATION_INPUTS", "load_spec", "run_point", "point_row", "run_sweep", "read_results",
           "write_results", "run_metadata", "best_rows", "KEY_COLUMNS", "OWN_HEADSET", "MAX_POINTS"]

#: Columns that name a point, besides its grid keys (``overrides``: the ``--set`` items given to
#: every point, space-separated, "" for none).
KEY_COLUMNS = ("pipeline", "headset", "seed", "overrides")
#: The ``headset`` of a point run on its pipeline's own display (the spec names no headsets).
OWN_HEADSET = "own"
#: The most points one sweep may have (a typo in a range must not queue a billion runs).
MAX_POINTS = 100_000
#: How long to try reaching a ``--scheduler`` before saying it cannot be reached (s).
SCHEDULER_TIMEOUT_S = 10
#: The most points one Dask task runs.
BATCH_MAX = 16
_TOP = ("pipelines", "headsets", "frames", "seed", "sample", "trace", "predict", "start", "seconds", "grid")
#: Columns of a row's registration inputs (None without a trace); they name a point for --resume.
REGISTRATION_INPUTS = ("registration.trace", "registration.predict", "registration.start_s", "registration.seconds")


@dataclass(frozen=True)
class Registration:
    """A sweep's closed-loop run, the same for every point: the trace as the spec names it, the
    file it resolves to (absolute, so a worker elsewhere on the machine finds it), the predictor,
    and the stretch replayed (s from the trace's first sample; ``seconds`` None: to its end)."""

    trace: str
    path: str
    predict: str | None               # None: each pipeline's own run.predict
    start_s: float
    seconds: float | None
    span_s: float                     # the stretch's length (seconds, or to the trace's end)

    def inputs(self) -> dict[str, Any]:
        return dict(zip(REGISTRATION_INPUTS, (self.trace, self.predict, self.start_s, self.seconds)))


@dataclass(frozen=True)
class Point:
    """One run of a sweep: its index in the grid, inputs and derived seed."""

    index: int
    pipeline: str
    headset: str                      # "" for the pipeline's own
    values: tuple[tuple[str, Any], ...]   # (grid key, value), in the spec's key order
    frames: int | None
    seed: int
    registration: Registration | None = None
    overrides: tuple[str, ...] = ()       # the command line's --set KEY=VALUE items, for every point

    def sets(self) -> list[str]:
        """The ``--set KEY=VALUE`` items of this point: the grid's values, then ``overrides``."""
        return [f"{k}={_toml(v)}" for k, v in self.values] + list(self.overrides)

    @property
    def headset_name(self) -> str:
        """The row's ``headset``: the spec's name for it, or :data:`OWN_HEADSET`."""
        return self.headset or OWN_HEADSET

    def command(self) -> str:
        """The ``vr-latency budget`` command line whose ``--json`` this point's row holds."""
        parts = ["vr-latency budget", self.pipeline]
        if self.headset:
            parts += ["--headset", self.headset]
        for s in self.sets():
            parts += ["--set", f"'{s}'"]
        if self.frames is not None:
            parts += ["--frames", str(self.frames)]
        return " ".join(parts + ["--seed", str(self.seed), "--json"])

    def registration_command(self) -> str | None:
        """The ``vr-latency registration`` command line whose ``--json`` gives this point's
        registration figures (None without a trace)."""
        r = self.registration
        if r is None:
            return None
        parts = ["vr-latency registration", self.pipeline, "--trace", r.trace]
        if r.predict is not None:
            parts += ["--predict", r.predict]
        if self.headset:
            parts += ["--headset", self.headset]
        for s in self.sets():
            parts += ["--set", f"'{s}'"]
        if r.start_s:
            parts += ["--start", repr(r.start_s)]
        if r.seconds is not None:
            parts += ["--seconds", repr(r.seconds)]
        return " ".join(parts + ["--seed", str(self.seed), "--json"])


@dataclass(frozen=True)
class Spec:
    path: str
    keys: tuple[str, ...]             # grid keys, in the spec's order
    points: tuple[Point, ...]


def _toml(v: Any) -> str:
    """A TOML literal of a grid value (what ``--set KEY=...`` parses back to the same value)."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, dict):
        return "{" + ", ".join(f"{k} = {_toml(x)}" for k, x in v.items()) + "}"
    if isinstance(v, list):
        return "[" + ", ".join(_toml(x) for x in v) + "]"
    raise TypeError(v)


def _cell(v: Any) -> Any:
    """A grid value as a Parquet cell: scalars as they are, tables (distributions) as TOML text."""
    return _toml(v) if isinstance(v, (dict, list)) else v


def _num(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _range(where: str, r: dict[str, Any]) -> list[Any]:
    if set(r) != {"from", "to", "step"}:
        extra = sorted(set(r) - {"from", "to", "step"})
        raise LatencyError(where, f"unknown range key {extra[0]!r} (a range is {{from, to, step}})" if extra
                           else "a range needs from, to and step")
    lo, hi, step = r["from"], r["to"], r["step"]
    if not all(_num(x) for x in (lo, hi, step)):
        raise LatencyError(where, "from, to and step must be numbers")
    if step <= 0:
        raise LatencyError(where, f"step must be > 0, got {step!r}")
    if hi < lo:
        raise LatencyError(where, f"empty range: to ({hi!r}) is below from ({lo!r})")
    n = math.floor((hi - lo) / step + 1e-9) + 1
    if n > MAX_POINTS:
        raise LatencyError(where, f"{n} values; at most {MAX_POINTS} points in a sweep")
    ints = all(isinstance(x, int) for x in (lo, hi, step))
    return [lo + i * step if ints else round(lo + i * step, 12) for i in range(n)]


def _point_seed(seed: int, pipeline: str, headset: str, values: Sequence[tuple[str, Any]],
                overrides: Sequence[str] = ()) -> int:
    """A seed in [0, 2**31) from the sweep's seed and the point's inputs only."""
    inputs = [seed, pipeline, headset, [[k, _cell(v)] for k, v in values]] + ([list(overrides)] if overrides else [])
    text = json.dumps(inputs, sort_keys=True)
    return int.from_bytes(hashlib.sha256(text.encode()).digest()[:4], "big") >> 1


def _names(where: str, value: Any) -> list[str]:
    if not isinstance(value, list) or not value:
        raise LatencyError(where, "must be a non-empty list of names or files")
    if not all(isinstance(x, str) and x for x in value):
        raise LatencyError(where, f"must be names or files (strings), got {value!r}")
    return value


def load_spec(path: str, sets: Sequence[str] = ()) -> Spec:
    """Read and check a sweep spec; every point is loaded once, so a bad value is found now.
    ``sets``: ``KEY.PATH=VALUE`` overrides applied to every point (``--set``); a key the grid
    sweeps cannot be one of them."""
    if (problem := file_problem(path, "sweep spec")):
        raise LatencyError(path, problem)
    try:
        table = tomllib.loads(Path(path).read_text(encoding="utf-8"))
    except UnicodeDecodeError:
        raise LatencyError(path, "not UTF-8 text: a sweep spec must be a TOML text file") from None
    except tomllib.TOMLDecodeError as err:
        raise LatencyError(path, f"not valid TOML: {err}") from None
    except OSError as err:
        raise LatencyError(path, err.strerror or str(err)) from None
    for k in table:
        if k not in _TOP:
            raise LatencyError(f"{path}: {k}", f"unknown key (a spec has {', '.join(_TOP)})")
    if "pipelines" not in table:
        raise LatencyError(f"{path}: pipelines", "missing: name at least one pipeline")
    pipelines = _names(f"{path}: pipelines", table["pipelines"])
    headsets = _names(f"{path}: headsets", table["headsets"]) if "headsets" in table else [""]
    frames = table.get("frames")
    if frames is not None and (not isinstance(frames, int) or isinstance(frames, bool) or frames < 1):
        raise LatencyError(f"{path}: frames", f"must be an integer >= 1, got {frames!r}")
    seed = table.get("seed", 0)
    if not isinstance(seed, int) or isinstance(seed, bool) or seed < 0:
        raise LatencyError(f"{path}: seed", f"must be an integer >= 0, got {seed!r}")
    reg = _registration(path, table)
    grid = table.get("grid", {})
    if not isinstance(grid, dict):
        raise LatencyError(f"{path}: grid", "must be a table of KEY = [values] or {from, to, step}")
    axes: list[tuple[str, list[Any]]] = []
    for key, spec in grid.items():
        where = f"{path}: grid.{key}"
        if key not in SCHEMA:
            raise LatencyError(where, unknown_key(key, SCHEMA))     # the same suggestion as --set gives
        if key in ("run.frames", "run.seed"):
            raise LatencyError(where, "set by the spec's frames and seed, not swept")
        # a table with from/to/step is a range; any other table (a distribution) is one value
        is_range = isinstance(spec, dict) and bool({"from", "to", "step"} & set(spec))
        values = _range(where, spec) if is_range else spec
        if not isinstance(values, list):
            values = [values]
        if not values:
            raise LatencyError(where, "empty range: give at least one value")
        axes.append((key, values))
    n_points = len(pipelines) * len(headsets) * math.prod(len(v) for _, v in axes)
    if n_points > MAX_POINTS:
        raise LatencyError(f"{path}: grid", f"{n_points} points; at most {MAX_POINTS} in one sweep")
    combos = list(product(pipelines, headsets, *[v for _, v in axes]))
    sample = table.get("sample")
    if sample is not None:
        if not isinstance(sample, int) or isinstance(sample, bool) or sample < 1:
            raise LatencyError(f"{path}: sample", f"must be an integer >= 1, got {sample!r}")
        keep = sorted(random.Random(seed).sample(range(len(combos)), min(sample, len(combos))))
        combos = [combos[i] for i in keep]
    keys = tuple(k for k, _ in axes)
    overrides = tuple(sets)
    for item in overrides:
        key = item.split("=", 1)[0].strip()
        if key in keys:
            raise LatencyError(f"--set: {key}", f"is swept by {path}'s grid; --set applies one value to every point")
    points = []
    checked: set[tuple[str, str]] = set()
    for i, (pipeline, headset, *vals) in enumerate(combos):
        values = tuple(zip(keys, vals))
        p = Point(i, pipeline, headset, values, frames, _point_seed(seed, pipeline, headset, values, overrides), reg,
                  overrides)
        _check_point(path, p, checked)
        points.append(p)
    return Spec(path, keys, tuple(points))


def _registration(path: str, table: dict[str, Any]) -> Registration | None:
    """The spec's ``trace``/``predict``/``start``/``seconds``, checked against the trace itself
    (read once here: a bad file is an error naming ``trace`` before anything runs)."""
    from latency.registration import run_span
    from latency.trace_input import PREDICTORS, load_input

    if "trace" not in table:
        for k in ("predict", "start", "seconds"):
            if k in table:
                raise LatencyError(f"{path}: {k}", "is for the registration runs: give trace = \"FILE\" too")
        return None
    trace = table["trace"]
    if not isinstance(trace, str) or not trace:
        raise LatencyError(f"{path}: trace", f"must be a head trace file name (a string), got {trace!r}")
    predict = table.get("predict")
    if predict is not None and predict not in PREDICTORS:
        raise LatencyError(f"{path}: predict", f"unknown predictor {predict!r}; choose one of {', '.join(PREDICTORS)}")
    start = table.get("start", 0.0)
    if not _num(start) or start < 0:
        raise LatencyError(f"{path}: start", f"must be a number >= 0 (s from the trace's first sample), got {start!r}")
    seconds = table.get("seconds")
    if seconds is not None and (not _num(seconds) or seconds <= 0):
        raise LatencyError(f"{path}: seconds", f"must be a number > 0 (s of the trace replayed), got {seconds!r}")
    try:
        ti = load_input(_trace(os.path.abspath(trace)))
    except M2PError as err:
        raise LatencyError(f"{path}: trace", err.line()) from None
    dur = ti.duration_s
    if start >= dur:
        raise LatencyError(f"{path}: start", f"{start:g} s is past the end of the trace ({dur:.3f} s long)")
    if seconds is not None and start + seconds > dur + 1e-9:
        raise LatencyError(f"{path}: seconds", f"start {start:g} s + {seconds:g} s goes past the end of the trace "
                                               f"({dur:.3f} s long)")
    run_span(ti, float(start), None if seconds is None else float(seconds))      # the loop's own check, passed
    return Registration(trace, os.path.abspath(trace), predict, float(start), None if seconds is None else float(seconds),
                        float(seconds) if seconds is not None else dur - start)


@functools.lru_cache(maxsize=4)
def _trace(path: str):
    """A trace file read once per process (every point of a sweep replays the same one)."""
    from devices.readers import load_trace

    return load_trace(path)


def registration_figures(obj: dict[str, Any]) -> dict[str, Any]:
    """A pipeline's object of ``vr-latency registration --json`` (``pipelines[i]``) as row
    columns: ``registration_error_deg.all.p99``, ...; its other figures under ``registration.``
    (``registration.view_latency_ms.all.mean``: not the budget's own view latency); its ``scan``
    is the budget's (``scan.direction``, ``scan.first_edge``...), not repeated."""
    out = {k if k.startswith("registration_") else f"registration.{k}": v
           for k, v in obj.items() if k not in ("pipeline", "headset", "scan")}
    return flatten(out)


def _check_point(path: str, p: Point, checked: set[tuple[str, str]]) -> None:
    """Load the point's config (no run): a bad name or value is an error naming the spec's key
    (``pipelines``, ``headsets``, ``frames`` or ``grid.KEY``)."""
    def load(where: str, **kw: Any) -> Any:
        try:
            return load_pipeline(p.pipeline, **kw)
        except LatencyConfigError as err:
            at = err.where or ""
            if at.startswith("--set: "):
                key = at.removeprefix("--set: ")
                if key not in dict(p.values):           # one of the command line's --set items
                    raise LatencyError(at, err.what) from None
                value = dict(p.values).get(key)
                shown = f" (value {_toml(value)})" if value is not None else ""
                raise LatencyError(f"{path}: grid.{key}", err.what + shown) from None
            if at == "--frames":
                raise LatencyError(f"{path}: frames", err.what) from None
            raise LatencyError(f"{path}: {where}", err.line()) from None

    if (p.pipeline, "") not in checked:           # the name alone, once: "pipelines: x: unknown pipeline"
        load("pipelines")
        checked.add((p.pipeline, ""))
    if p.headset and ("", p.headset) not in checked:
        load("headsets", headset=p.headset)
        checked.add(("", p.headset))
    cfg = load(f"grid (point {p.index}: {p.pipeline}{' on ' + p.headset if p.headset else ''})",
               headset=p.headset or None, sets=p.sets(), frames=p.frames, seed=p.seed)
    r = p.registration
    if r is not None:       # the stretch replayed must hold one refresh and its photons
        span_s = r.span_s
        need_s = 1 / float(cfg.display.refresh_hz) + cfg.timing.delay_ns / 1e9
        if span_s < need_s:
            raise LatencyError(f"{path}: seconds", f"{span_s:g} s replayed is shorter than one refresh of point {p.index} "
                                                   f"plus its display delay ({need_s * 1e3:.3f} ms)")


def flatten(obj: Any, prefix: str = "") -> dict[str, Any]:
    """A ``budget --json`` object as ``{"view_latency_ms.all.mean": ...}``; the stage list becomes
    ``stages.NAME.mean_ms`` / ``stages.NAME.p99_ms``."""
    out: dict[str, Any] = {}
    if isinstance(obj, dict):
        for k, v in obj.items():
            out.update(flatten(v, f"{prefix}{k}."))
    elif isinstance(obj, list) and all(isinstance(x, dict) and "name" in x for x in obj):
        for x in obj:
            out.update(flatten({k: v for k, v in x.items() if k != "name"}, f"{prefix}{x['name']}."))
    else:
        out[prefix[:-1]] = obj
    return out


def run_point(p: Point) -> dict[str, Any]:
    """Run one point (on a Dask worker): its row of inputs and figures."""
    from latency.metrics import run_budget
    from latency.report import budget_json

    cfg = load_pipeline(p.pipeline, headset=p.headset or None, sets=p.sets(), frames=p.frames, seed=p.seed)
    obj = budget_json(run_budget(cfg))          # exactly what vr-latency budget --json runs
    row = point_row(p, obj)
    r = p.registration
    if r is not None:                           # exactly what vr-latency registration --json runs
        from latency.registration import registration
        from latency.trace_input import load_input

        noise = float(cfg.values.get("sensor.noise_deg", 0.0) or 0.0)
        ti = load_input(_trace(r.path), noise_deg=noise, seed=cfg.seed)
        res = registration(p.pipeline, ti, headset=p.headset or None, predict=r.predict, start_s=r.start_s,
                           seconds=r.seconds, sets=p.sets(), seed=p.seed)
        row.update(r.inputs())
        row.update(registration_figures(res.to_json()))
    return row


def run_points(points: list[Point]) -> list[dict[str, Any]]:
    """Run a batch of points on one worker: their rows, in order. The cyclic garbage collector
    is paused meanwhile (latency.records.no_cyclic_gc): a point allocates no cycles, but a Dask
    worker holds many objects that each collection would scan again."""
    from latency.records import no_cyclic_gc

    with no_cyclic_gc():
        return [run_point(p) for p in points]


def point_row(p: Point, obj: dict[str, Any]) -> dict[str, Any]:
    """A point's row from its ``budget --json`` object (the object's own pipeline, headset and
    seed are the point's inputs, already columns)."""
    row: dict[str, Any] = {k: _cell(v) for k, v in p.values}
    row.update(pipeline=p.pipeline, headset=p.headset_name, seed=p.seed, overrides=" ".join(p.overrides))
    figures = flatten({k: v for k, v in obj.items() if k not in KEY_COLUMNS})
    row.update(figures)
    return row


def _key(row: dict[str, Any], keys: Sequence[str]) -> str:
    return json.dumps([row.get(k) for k in (*keys, *KEY_COLUMNS, *REGISTRATION_INPUTS)], sort_keys=True)


def read_results(path: str) -> list[dict[str, Any]]:
    """The rows of a results file (for ``--resume``)."""
    import pyarrow.parquet as pq

    try:
        return pq.read_table(path).to_pylist()
    except Exception as err:                  # pyarrow raises several types for a bad file
        raise LatencyError(path, f"cannot read as Parquet results ({type(err).__name__}: {err})") from None


def run_metadata(spec_path: str, command: str | None = None) -> dict[str, str]:
    """What a results file records of how it was made (Parquet key-value metadata): the m2p
    version, the git commit of the source tree when it is a git checkout, the spec's text and
    the command line."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        m2p_version = version("m2p")
    except PackageNotFoundError:
        m2p_version = "unknown"
    out = {"m2p.version": m2p_version}
    commit = _git_commit()
    if commit:
        out["m2p.git_commit"] = commit
    try:
        out["m2p.spec"] = Path(spec_path).read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError):
        pass
    out["m2p.spec_path"] = spec_path
    if command:
        out["m2p.command"] = command
    return out


def _git_commit() -> str | None:
    """The commit of the checkout m2p runs from (with ``-dirty`` when it has changes), or None."""
    import subprocess

    here = Path(__file__).resolve().parent
    try:
        head = subprocess.run(["git", "-C", str(here), "rev-parse", "HEAD"], capture_output=True, text=True, timeout=10)
        if head.returncode != 0:
            return None
        dirty = subprocess.run(["git", "-C", str(here), "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.TimeoutExpired):
        return None
    return head.stdout.strip() + ("-dirty" if dirty.returncode == 0 and dirty.stdout.strip() else "")


def write_results(path: str, rows: list[dict[str, Any]], keys: Sequence[str],
                  metadata: dict[str, str] | None = None) -> None:
    """Write ``rows`` as one Parquet table, columns: grid keys, pipeline, headset, seed,
    overrides, figures (in order of first appearance; a figure null in every row is left out),
    ``metadata`` as the file's key-value metadata; written atomically."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    names: dict[str, None] = {k: None for k in (*keys, *KEY_COLUMNS)}
    for r in rows:
        for k in r:
            names.setdefault(k, None)
    fixed = set(keys) | set(KEY_COLUMNS)
    columns = {}
    for name in names:
        values = [r.get(name) for r in rows]
        if name not in fixed and all(v is None for v in values):
            continue
        try:
            columns[name] = pa.array(values)
        except (pa.ArrowInvalid, pa.ArrowTypeError):      # a key swept over numbers and words
            columns[name] = pa.array([None if v is None else _toml(v) if not isinstance(v, str) else v for v in values])
    table = pa.table(columns)
    if metadata:
        table = table.replace_schema_metadata({**(table.schema.metadata or {}), **metadata})
    atomic_write(path, lambda f: pq.write_table(table, f, compression="zstd"), binary=True, error=LatencyError)


def run_sweep(spec: Spec, out: str, *, scheduler: str | None = None, workers: int | None = None,
              resume: bool = False, progress: Callable[[int, int], None] | None = None,
              command: str | None = None) -> list[dict[str, Any]]:
    """Run the spec's points not yet in ``out`` (with ``resume``) on Dask and write every row to
    ``out``; returns the rows in point order. ``progress(done, total)`` after each point;
    ``command``: the command line, recorded in the file (:func:`run_metadata`)."""
    keys = spec.keys
    done: dict[str, dict[str, Any]] = {}
    if resume and os.path.exists(out):
        for r in read_results(out):
            done[_key(r, keys)] = r
    todo = [p for p in spec.points if _key(_inputs(p), keys) not in done]
    rows: dict[int, dict[str, Any]] = {}
    for p in spec.points:
        k = _key(_inputs(p), keys)
        if k in done:
            rows[p.index] = done[k]
    if todo:
        for p, row in _execute(todo, scheduler, workers, progress, len(spec.points) - len(todo), len(spec.points)):
            rows[p.index] = row
    elif progress is not None:
        progress(len(spec.points), len(spec.points))
    ordered = [rows[p.index] for p in spec.points]
    write_results(out, ordered, keys, run_metadata(spec.path, command))
    return ordered


def _inputs(p: Point) -> dict[str, Any]:
    row: dict[str, Any] = {k: _cell(v) for k, v in p.values}
    row.update(pipeline=p.pipeline, headset=p.headset_name, seed=p.seed, overrides=" ".join(p.overrides))
    if p.registration is not None:
        row.update(p.registration.inputs())
    return row


def _execute(points: list[Point], scheduler: str | None, workers: int | None,
             progress: Callable[[int, int], None] | None, done0: int, total: int) -> Iterable[tuple[Point, dict[str, Any]]]:
    """Run ``points`` on a Dask cluster: the one at ``scheduler``, or an embedded local cluster of
    ``workers`` processes (default: one per core), closed afterwards."""
    import logging

    from distributed import Client, LocalCluster, as_completed

    logging.getLogger("distributed").setLevel(logging.ERROR)
    cluster = None
    # the embedded cluster's scratch space (spilled data, worker files) in a folder removed after
    scratch = tempfile.TemporaryDirectory(prefix="m2p-dask-", ignore_cleanup_errors=True)
    try:
        if scheduler:
            try:
                client = Client(scheduler, timeout=f"{SCHEDULER_TIMEOUT_S}s")
            except (OSError, TimeoutError) as err:
                raise LatencyError("--scheduler", f"cannot reach a Dask scheduler at {scheduler} ({err})") from None
        else:
            import dask

            n = workers or os.cpu_count() or 1
            # Dask starts workers with MALLOC_TRIM_THRESHOLD_=64 KiB, which hands every freed chunk
            # array back to the OS: a budget point then runs ~1.7x slower than in process (measured,
            # bench/latency_sweep.py); 64 MiB keeps a point's arrays in the allocator.
            with dask.config.set({"distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_": 64 * 2**20,
                                  "temporary-directory": scratch.name}):
                cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address="127.0.0.1:0",
                                       host="127.0.0.1", silence_logs=logging.CRITICAL, local_directory=scratch.name)   # a point's error: one line, below
            client = Client(cluster)
        try:
            # points go in batches, a few per worker: one task per point spent more on scheduling
            # than a short point costs (bench/latency_sweep.py); results do not depend on batching
            n_workers = max(1, len(client.scheduler_info().get("workers", {})))
            size = max(1, min(BATCH_MAX, len(points) // (4 * n_workers)))
            batches = [points[i:i + size] for i in range(0, len(points), size)]
            futures = client.map(run_points, batches, key=[f"sweep-points-{b[0].index}-{b[0].seed}-{len(b)}" for b in batches],
                                 pure=False)
            index = {f.key: b for f, b in zip(futures, batches)}
            done = done0
            results = []
            for fut in as_completed(futures):
                rows = fut.result()
                batch = index[fut.key]
                done += len(batch)
                results.extend(zip(batch, rows))
                if progress is not None:
                    progress(done, total)
            return results
        finally:
            client.close()
    finally:
        if cluster is not None:
            cluster.close()
        scratch.cleanup()
