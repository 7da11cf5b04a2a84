"""m2p's own trace format (CSV and .npz), the in-memory :class:`Trace`, and timestamp checks.

CSV: optional metadata lines ``# key: value`` (source, units, device, ...), then one header
line, then one row per sample; ``#`` lines after the header are metadata too (a recorder
appends its closing summary there). IMU traces have the columns ``t_ns,gx,gy,gz,ax,ay,az`` and
optionally ``mx,my,mz``; pose traces ``t_ns,qx,qy,qz,qw`` and optionally ``px,py,pz``.
Units: ns, rad/s (body), m/s² (body), µT (body), quaternion world-from-head (x,y,z,w), metres.
``.npz``: the same rows as one structured array ``data`` (IMU_DTYPE or POSE_DTYPE) plus
``kind`` and ``meta`` (JSON) strings.

Every error names the file and line: ``TraceError("FILE:LINE", "what")``.
"""

from __future__ import annotations

import io
import json
import os
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from devices.atomic import atomic_write
from devices.errors import DeviceError
from devices.samples import IMU_DTYPE, POSE_DTYPE, IMUSample, PoseSample

__all__ = [
    "TraceError", "TimeOrderError", "Trace", "TraceKind",
    "IMU_COLUMNS", "IMU_MAG_COLUMNS", "POSE_COLUMNS", "POSE_POS_COLUMNS",
    "read_m2p_csv", "read_npz", "write_trace", "check_time_order",
    "parse_float_rows", "unit_quaternions", "MAX_TIME_NS", "MAX_TIME_S",
]

MAX_TIME_NS = 2**62
"""Largest |timestamp| in ns a reader accepts (~146 years): half the int64 range, so that the
difference of any two timestamps fits an int64 too."""
MAX_TIME_S = 4.6e9
"""The same bound for timestamps in seconds (x-io, Corbillon)."""

TraceKind = Literal["imu", "pose"]

IMU_COLUMNS = ("t_ns", "gx", "gy", "gz", "ax", "ay", "az")
IMU_MAG_COLUMNS = IMU_COLUMNS + ("mx", "my", "mz")
POSE_COLUMNS = ("t_ns", "qx", "qy", "qz", "qw")
POSE_POS_COLUMNS = POSE_COLUMNS + ("px", "py", "pz")


class TraceError(DeviceError):
    """A trace file that cannot be read as it stands (where = "FILE:LINE" or "FILE")."""


class TimeOrderError(TraceError):
    """Timestamps that go backwards or repeat."""


@dataclass
class Trace:
    """A whole trace in memory.

    kind: "imu" (rows of IMU_DTYPE) or "pose" (rows of POSE_DTYPE). data: the structured
    array, time-ordered, NaN in optional columns a trace lacks. meta: free-form metadata
    (source, device, units, format, repairs). lines: the file line number of each row
    (for error messages; None for traces not read from a text file).
    """

    kind: TraceKind
    data: np.ndarray
    meta: dict[str, str] = field(default_factory=dict)
    path: str = "<memory>"
    lines: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.data)

    @property
    def t_ns(self) -> np.ndarray:
        return self.data["t_ns"]

    @property
    def duration_s(self) -> float:
        return float(self.t_ns[-1] - self.t_ns[0]) / 1e9 if len(self) > 1 else 0.0

    @property
    def has_mag(self) -> bool:
        return self.kind == "imu" and bool(np.isfinite(self.data["mx"]).any())

    @property
    def has_position(self) -> bool:
        return self.kind == "pose" and bool(np.isfinite(self.data["px"]).any())

    def columns(self) -> tuple[str, ...]:
        if self.kind == "imu":
            return IMU_MAG_COLUMNS if self.has_mag else IMU_COLUMNS
        return POSE_POS_COLUMNS if self.has_position else POSE_COLUMNS

    def sample(self, i: int, t_ns: int | None = None) -> IMUSample | PoseSample:
        """Row i as a sample dataclass (t_ns overrides the row's time when given)."""
        r = self.data[i]
        t = int(r["t_ns"]) if t_ns is None else int(t_ns)
        if self.kind == "imu":
            mag = (float(r["mx"]), float(r["my"]), float(r["mz"])) if np.isfinite(r["mx"]) else None
            return IMUSample(t, (float(r["gx"]), float(r["gy"]), float(r["gz"])),
                             (float(r["ax"]), float(r["ay"]), float(r["az"])), mag)
        pos = (float(r["px"]), float(r["py"]), float(r["pz"])) if np.isfinite(r["px"]) else None
        return PoseSample(t, (float(r["qx"]), float(r["qy"]), float(r["qz"]), float(r["qw"])), pos)

    def where(self, i: int) -> str:
        """"FILE:LINE" of row i, or "FILE: row I" (0-based) when it has no line numbers (.npz)."""
        if self.lines is not None and 0 <= i < len(self.lines):
            return f"{self.path}:{int(self.lines[i])}"
        return f"{self.path}: row {i}"

    def quaternions(self) -> np.ndarray:
        """(N, 4) x,y,z,w (pose traces only)."""
        d = self.data
        return np.stack([d["qx"], d["qy"], d["qz"], d["qw"]], axis=1)

    def gyro(self) -> np.ndarray:
        d = self.data
        return np.stack([d["gx"], d["gy"], d["gz"]], axis=1)

    def accel(self) -> np.ndarray:
        d = self.data
        return np.stack([d["ax"], d["ay"], d["az"]], axis=1)

    def mag(self) -> np.ndarray:
        d = self.data
        return np.stack([d["mx"], d["my"], d["mz"]], axis=1)


def empty_rows(kind: TraceKind, n: int) -> np.ndarray:
    """n rows of the kind's dtype, optional columns NaN."""
    a = np.zeros(n, dtype=IMU_DTYPE if kind == "imu" else POSE_DTYPE)
    for name in ("mx", "my", "mz") if kind == "imu" else ("px", "py", "pz"):
        a[name] = np.nan
    return a


def parse_float_rows(path: str, body: list[tuple[int, str]], ncols: int, sep: str | None,
                     time_col: int = 0, int_time: bool = False,
                     nan_from: int | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Parse text rows into (times, values (N, ncols-1), line numbers); bad rows name FILE:LINE.

    sep None splits on whitespace. int_time parses the time column as an integer (ns, within
    |t| <= MAX_TIME_NS); otherwise it is seconds and must lie within ±MAX_TIME_S.
    nan_from: value columns from this index on may be NaN (optional data missing in that row).
    """
    req = ncols - 1 if nan_from is None else nan_from
    fast = _parse_rows_at_once(body, ncols, sep, time_col, int_time, req)
    if fast is not None:
        return fast
    times = np.empty(len(body), dtype=np.int64 if int_time else np.float64)
    vals = np.empty((len(body), ncols - 1), dtype=np.float64)
    lines = np.empty(len(body), dtype=np.int64)
    for k, (lineno, text) in enumerate(body):
        parts = text.split(sep) if sep else text.split()
        if len(parts) != ncols:
            raise TraceError(f"{path}:{lineno}", f"expected {ncols} fields, found {len(parts)}")
        try:
            tv = parts[time_col].strip()
            times[k] = int(tv) if int_time else float(tv)
        except OverflowError:  # an integer beyond int64
            raise TraceError(f"{path}:{lineno}", f"timestamp out of range: {tv[:30]!r}") from None
        except ValueError:
            raise TraceError(f"{path}:{lineno}", f"timestamp is not a number: {parts[time_col].strip()!r}") from None
        rest = parts[:time_col] + parts[time_col + 1:]
        for j, p in enumerate(rest):
            try:
                vals[k, j] = float(p)
            except ValueError:
                raise TraceError(f"{path}:{lineno}", f"field {j + 2} is not a number: {p.strip()!r}") from None
        if (not np.isfinite(vals[k, :req]).all() or np.isinf(vals[k, req:]).any()
                or (not int_time and not np.isfinite(times[k]))):
            raise TraceError(f"{path}:{lineno}", "non-finite value (nan or inf)")
        if abs(int(times[k]) if int_time else times[k]) > (MAX_TIME_NS if int_time else MAX_TIME_S):
            unit = f"{MAX_TIME_NS} ns" if int_time else f"{MAX_TIME_S:g} s"
            raise TraceError(f"{path}:{lineno}", f"timestamp out of range: {tv[:30]!r} (|t| at most {unit})")
        lines[k] = lineno
    return times, vals, lines


def _parse_rows_at_once(body: list[tuple[int, str]], ncols: int, sep: str | None, time_col: int, int_time: bool,
                        req: int) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """:func:`parse_float_rows` in one numpy conversion, for input every row of which is good;
    None where any row is not (the row-by-row parse then names it) or when a field is written in
    a form only Python's own int/float read."""
    if not body:
        return None
    text = "\n".join(t for _, t in body)
    try:                      # numpy's C reader; any row it cannot read falls back
        cells = np.loadtxt(io.StringIO(text), delimiter=sep, comments=None, dtype=np.float64, ndmin=2)
        if cells.shape != (len(body), ncols):
            return None
        times = (np.loadtxt(io.StringIO(text), delimiter=sep, comments=None, dtype=np.int64, usecols=time_col, ndmin=1)
                 if int_time else cells[:, time_col].copy())
    except (ValueError, OverflowError):
        return None
    vals = np.delete(cells, time_col, axis=1)
    if not np.isfinite(vals[:, :req]).all() or np.isinf(vals[:, req:]).any():
        return None
    if int_time:
        if times.min() < -MAX_TIME_NS or times.max() > MAX_TIME_NS:   # (abs of int64's least overflows)
            return None
    elif not np.isfinite(times).all() or np.abs(times).max() > MAX_TIME_S:
        return None
    return times, vals, np.fromiter((n for n, _ in body), dtype=np.int64, count=len(body))


def _body_lines(text: str, skip: int) -> list[tuple[int, str]]:
    """(line number, text) of the non-empty lines after the first `skip` lines."""
    out = []
    for i, line in enumerate(text.splitlines()[skip:], start=skip + 1):
        if line.strip():
            out.append((i, line))
    return out


def read_m2p_csv(path: str, text: str) -> Trace:
    """Parse m2p's CSV trace format (see the module docstring)."""
    meta: dict[str, str] = {}
    lines = text.splitlines()
    header_at = None
    for i, line in enumerate(lines):
        if line.startswith("#"):
            key, sep, value = line[1:].partition(":")
            if sep:
                meta[key.strip()] = value.strip()
            continue
        if line.strip():
            header_at = i
            break
    if header_at is None:
        raise TraceError(path, "no header line (expected t_ns,... )")
    cols = tuple(c.strip() for c in lines[header_at].split(","))
    if cols in (IMU_COLUMNS, IMU_MAG_COLUMNS):
        kind: TraceKind = "imu"
    elif cols in (POSE_COLUMNS, POSE_POS_COLUMNS):
        kind = "pose"
    else:
        raise TraceError(f"{path}:{header_at + 1}",
                         f"unknown header {','.join(cols)!r}; expected {','.join(IMU_COLUMNS)}[,mx,my,mz] "
                         f"or {','.join(POSE_COLUMNS)}[,px,py,pz]")
    body = []
    for n, s in _body_lines(text, header_at + 1):
        if s.startswith("#"):  # trailing metadata (a recorder's closing summary)
            key, sep, value = s[1:].partition(":")
            if sep:
                meta[key.strip()] = value.strip()
            continue
        body.append((n, s))
    t, v, ln = parse_float_rows(path, body, len(cols), ",", int_time=True,
                                nan_from=6 if kind == "imu" else 4)  # mag / position may be nan
    rows = empty_rows(kind, len(t))
    rows["t_ns"] = t
    for j, c in enumerate(cols[1:]):
        rows[c] = v[:, j]
    if kind == "pose":
        _normalise_quaternions(path, rows, ln)
    return Trace(kind, rows, meta, path, ln)


def unit_quaternions(path: str, q: np.ndarray, lines: np.ndarray) -> np.ndarray:
    """(N, 4) finite quaternions scaled to unit length; a zero-length one (norm < 1e-6) is a
    TraceError naming its line. Rows are divided by their largest component first, so huge
    components (1e300) do not overflow the norm."""
    m = np.max(np.abs(q), axis=1) if len(q) else np.zeros(0)
    scaled = q / np.where(m > 0, m, 1.0)[:, None]
    n = np.linalg.norm(scaled, axis=1)  # in [1, 2], or 0 for a zero quaternion
    with np.errstate(over="ignore"):
        bad = np.flatnonzero(n * m < 1e-6)  # the true norm; inf for huge rows is fine here
    if len(bad):
        raise TraceError(f"{path}:{int(lines[bad[0]])}", "quaternion has zero length")
    return scaled / np.where(n > 0, n, 1.0)[:, None]


def _normalise_quaternions(path: str, rows: np.ndarray, lines: np.ndarray) -> None:
    q = unit_quaternions(path, np.stack([rows["qx"], rows["qy"], rows["qz"], rows["qw"]], axis=1), lines)
    for j, c in enumerate(("qx", "qy", "qz", "qw")):
        rows[c] = q[:, j]


def read_npz(path: str) -> Trace:
    """Read m2p's .npz trace (arrays data, kind, meta)."""
    try:
        with open(path, "rb") as f:
            magic = f.read(4)
    except OSError as err:
        raise TraceError(path, err.strerror or str(err)) from None
    if magic not in (b"PK\x03\x04", b"PK\x05\x06"):  # zip local header / empty archive
        raise TraceError(path, "not an .npz file (no zip signature)")
    try:
        with np.load(path, allow_pickle=False) as z:
            kind = str(z["kind"])
            data = z["data"]
            meta = json.loads(str(z["meta"])) if "meta" in z.files else {}
    except Exception as err:  # noqa: BLE001 - np.load raises many kinds (BadZipFile, EOFError, ...)
        raise TraceError(path, f"not an m2p .npz trace ({type(err).__name__}: {err})") from None
    if not isinstance(meta, dict):
        raise TraceError(path, f"not an m2p .npz trace (meta is a JSON {type(meta).__name__}, not an object)")
    want = IMU_DTYPE if kind == "imu" else POSE_DTYPE if kind == "pose" else None
    if want is None or data.dtype != want:
        raise TraceError(path, f"not an m2p .npz trace (kind {kind!r}, dtype {data.dtype})")
    required = ("gx", "gy", "gz", "ax", "ay", "az") if kind == "imu" else ("qx", "qy", "qz", "qw")
    finite = np.ones(len(data), dtype=bool)
    for c in required:
        finite &= np.isfinite(data[c])
    if not finite.all():
        raise TraceError(path, f"row {int(np.flatnonzero(~finite)[0])}: non-finite value (nan or inf)")
    out = (data["t_ns"] > MAX_TIME_NS) | (data["t_ns"] < -MAX_TIME_NS)
    if out.any():
        raise TraceError(path, f"row {int(np.flatnonzero(out)[0])}: timestamp out of range (|t| at most {MAX_TIME_NS} ns)")
    if kind == "pose":
        data = data.copy()
        _normalise_quaternions(path, data, np.arange(len(data)))
    return Trace(kind, data, {str(k): str(v) for k, v in meta.items()}, path, None)  # type: ignore[arg-type]


def check_time_order(trace: Trace, repair: bool = False) -> Trace:
    """Raise TimeOrderError at the first timestamp that repeats or goes backwards.

    With repair=True instead drop every sample whose time is not later than the last kept
    one, record what was dropped in ``meta["repaired"]`` and return the repaired trace.
    """
    t = trace.t_ns
    if len(t) < 2 or bool(np.all(np.diff(t) > 0)):
        return trace
    if not repair:
        i = int(np.flatnonzero(np.diff(t) <= 0)[0]) + 1
        how = "repeats" if t[i] == t[i - 1] else "goes backwards"
        raise TimeOrderError(trace.where(i),
                             f"timestamp {how} ({int(t[i])} ns after {int(t[i - 1])} ns); "
                             "use --repair-time to drop such samples")
    keep = t > np.concatenate([[np.iinfo(np.int64).min], np.maximum.accumulate(t)[:-1]])
    dropped = np.flatnonzero(~keep)
    where = [trace.where(int(i)) for i in dropped[:5]]
    note = f"dropped {len(dropped)} samples whose timestamp repeated or went backwards (first: {', '.join(where)})"
    meta = dict(trace.meta)
    meta["repaired"] = note if "repaired" not in meta else meta["repaired"] + "; " + note
    lines = trace.lines[keep] if trace.lines is not None else None
    return Trace(trace.kind, trace.data[keep], meta, trace.path, lines)


def format_row(kind: TraceKind, cols: tuple[str, ...], row) -> str:
    """One CSV line (no newline) for a row; floats as repr (round-trips exactly)."""
    return ",".join([str(int(row["t_ns"]))] + [repr(float(row[c])) for c in cols[1:]])


def csv_preamble(kind: TraceKind, cols: tuple[str, ...], meta: dict[str, str]) -> str:
    """The metadata lines and header line of an m2p CSV trace."""
    units = ("t_ns ns; gyro rad/s body; accel m/s^2 body; mag uT body" if kind == "imu"
             else "t_ns ns; quaternion x,y,z,w world-from-head (OpenXR, +Y up); position m")
    lines = [f"# format: m2p-trace-1 {kind}", f"# units: {units}"]
    lines += [f"# {k}: {v}" for k, v in meta.items() if k not in ("format", "units") and "\n" not in str(v)]
    return "\n".join(lines) + "\n" + ",".join(cols) + "\n"


def write_trace(trace: Trace, path: str | os.PathLike[str]) -> None:
    """Write a trace atomically as m2p CSV, or .npz when path ends in .npz."""
    p = str(path)
    if p.endswith(".npz"):
        def write_npz(f) -> None:
            np.savez(f, data=trace.data, kind=np.array(trace.kind), meta=np.array(json.dumps(trace.meta)))
        atomic_write(p, write_npz, binary=True)
        return
    cols = trace.columns()

    def write_csv(f) -> None:
        f.write(csv_preamble(trace.kind, cols, trace.meta))
        for row in trace.data:
            f.write(format_row(trace.kind, cols, row) + "\n")
    atomic_write(p, write_csv)
