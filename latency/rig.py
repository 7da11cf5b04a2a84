"""A photodiode + IMU latency rig: its CSV stream, read from a serial port or a recorded file,
and its measurement (``vr-latency measure-rig``).

The rig sends one line per sample, ASCII, ``\\n``-terminated (``\\r\\n`` accepted)::

    micros,gx,gy,gz,brightness

``micros``: the rig's clock in microseconds, a 32-bit unsigned counter that may wrap (Arduino's
``micros()``: every 71.6 minutes); ``gx, gy, gz``: the gyro's rates about the rig's own x, y and
z axes, deg/s; ``brightness``: the photodiode's ADC count, 0 to 1023. A line starting with ``#``
is a comment (kept in a recording, ignored by the analysis). Format, wiring and a reference
firmware: docs/measure.md.

The measurement: the gyro's rate about one axis, its bias (the mean rate while still) removed,
integrated into an angle (degrees, trapezoid rule) is the motion; the brightness is the display;
:func:`latency.onsets.align` compares them like with like.
"""

from __future__ import annotations

import os
import re
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from latency.errors import LatencyError
from latency.onsets import Alignment, align

__all__ = [
    "ADC_MAX",
    "AXES",
    "WRAP_US",
    "Recorder",
    "RigRecording",
    "measure",
    "motion_deg",
    "parse_bytes",
    "parse_lines",
    "pick_axis",
    "read_file",
    "read_serial",
]

AXES = ("x", "y", "z")
ADC_MAX = 1023
WRAP_US = 1 << 32
"""The rig's microsecond counter wraps at 2^32 (unsigned 32-bit)."""

_FIELDS = 5


@dataclass(frozen=True)
class RigRecording:
    """Samples of a rig: ``t_ns`` (int64, the rig's clock, unwrapped, from 0 at the first
    sample), ``gyro_dps`` (N, 3) deg/s about x, y, z, ``brightness`` (N,) ADC counts."""

    t_ns: np.ndarray
    gyro_dps: np.ndarray
    brightness: np.ndarray

    @property
    def samples(self) -> int:
        return int(self.t_ns.size)

    @property
    def rate_hz(self) -> float:
        if self.t_ns.size < 2:
            return 0.0
        return (self.t_ns.size - 1) / ((self.t_ns[-1] - self.t_ns[0]) * 1e-9)


def _bad_line(where: str, number: int, line: str, what: str) -> LatencyError:
    shown = line if len(line) <= 40 else line[:37] + "..."
    return LatencyError(f"{where}: line {number}", f"{what}: {shown!r} (expected micros,gx,gy,gz,brightness)")


def _check_line(fields: list[str], where: str, number: int, line: str) -> tuple[int, float, float, float, float]:
    if len(fields) != _FIELDS:
        raise _bad_line(where, number, line, f"{len(fields)} fields, not 5")
    try:
        us = int(fields[0])
        g = [float(x) for x in fields[1:4]]
        b = float(fields[4])
    except ValueError:
        raise _bad_line(where, number, line, "not numbers") from None
    if not 0 <= us < WRAP_US:
        raise _bad_line(where, number, line, "micros must be 0 to 2^32 - 1")
    if not all(np.isfinite(g)) or not 0 <= b <= ADC_MAX:
        raise _bad_line(where, number, line, "gyro must be finite and brightness 0 to 1023")
    return us, g[0], g[1], g[2], b


def _unwrap(us: np.ndarray, where: str, numbers: np.ndarray | None) -> np.ndarray:
    """Microseconds on the wrapping counter → int64 ns from the first sample; a step backwards
    that is not a wrap (the counter running back, a line out of order) is an error."""
    step = np.diff(us)
    wrapped = step < -(WRAP_US // 2)
    back = (step <= 0) & ~wrapped
    if back.any():
        i = int(np.flatnonzero(back)[0]) + 1
        line = int(numbers[i]) if numbers is not None else i + 1
        raise LatencyError(f"{where}: line {line}", f"micros {int(us[i])} does not follow {int(us[i - 1])}")
    step = step + wrapped * WRAP_US
    t_us = np.concatenate([[0], np.cumsum(step)])
    return t_us.astype(np.int64) * 1000


def _build(rows: np.ndarray, numbers: np.ndarray, where: str) -> RigRecording:
    if rows.shape[0] == 0:
        return RigRecording(np.zeros(0, np.int64), np.zeros((0, 3)), np.zeros(0))
    t = _unwrap(rows[:, 0].astype(np.int64), where, numbers)
    return RigRecording(t, rows[:, 1:4].astype(np.float64), rows[:, 4].astype(np.float64))


_COMMENT = re.compile(rb"^[ \t]*(#[^\n]*)?\r?\n", re.MULTILINE)


def _fast_columns(body: bytes) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """(micros int64, gyro (N, 3) float64, brightness float64) of ``body`` (no comments, no blank
    lines) through pyarrow's CSV reader (C++, threads), or None if any line does not parse as
    five numbers (micros an integer)."""
    import pyarrow as pa
    import pyarrow.csv as pcsv

    names = ["micros", "gx", "gy", "gz", "brightness"]
    types = {"micros": pa.int64(), "gx": pa.float64(), "gy": pa.float64(), "gz": pa.float64(), "brightness": pa.float64()}
    try:
        table = pcsv.read_csv(pa.py_buffer(body), read_options=pcsv.ReadOptions(column_names=names, block_size=1 << 24),
                              parse_options=pcsv.ParseOptions(newlines_in_values=False),
                              convert_options=pcsv.ConvertOptions(column_types=types, strings_can_be_null=False,
                                                                  quoted_strings_can_be_null=False))
    except (pa.ArrowInvalid, pa.ArrowTypeError, ValueError):
        return None
    if table.num_rows == 0 or any(table.column(n).null_count for n in names):
        return None
    gyro = np.empty((table.num_rows, 3))
    for i, n in enumerate(names[1:4]):
        gyro[:, i] = table.column(n).to_numpy()
    return table.column("micros").to_numpy(), gyro, table.column("brightness").to_numpy()


def _without_comments(body: bytes) -> bytes:
    """``body`` (lines ending in ``\\n``) without its comment lines (``#`` after blanks only),
    found by searching for ``#`` (a rig's comments are a banner or a few: no pass of a regular
    expression over an hour of samples); a ``#`` inside a line is left to the parser."""
    out, pos, at = [], 0, 0
    while (i := body.find(b"#", at)) != -1:
        start = body.rfind(b"\n", 0, i) + 1
        end = body.find(b"\n", i) + 1                   # the body ends with a line end
        if not body[start:i].strip(b" \t"):
            out.append(body[pos:start])
            pos = end
        at = end
    out.append(body[pos:])
    return b"".join(out)


def parse_bytes(data: bytes, where: str) -> RigRecording:
    """The samples in ``data`` (a whole recording). Fast path: pyarrow's CSV reader over the
    whole text; anything that does not fit (a bad line, a value out of range, micros running
    back) goes to :func:`parse_lines`, which names the line as numbered in the file."""
    body = data if data.endswith(b"\n") else data + b"\n"
    if b"\n\n" in body or body.startswith(b"\n") or b"\r" in body:
        body = _COMMENT.sub(b"", body)
        if b"\r" in body:
            body = body.replace(b"\r\n", b"\n")
    elif b"#" in body:
        body = _without_comments(body)
    if not body.strip():
        return _build(np.zeros((0, 5)), np.zeros(0, np.int64), where)
    cols = _fast_columns(body)
    if cols is not None:
        us, g, b = cols
        if np.all((us >= 0) & (us < WRAP_US)) and np.isfinite(g).all() and np.all((b >= 0) & (b <= ADC_MAX)):
            try:
                return RigRecording(_unwrap(us, where, None), g, b.astype(np.float64, copy=False))
            except LatencyError:
                pass                          # the line-by-line parser names the line
    return parse_lines(data.decode("utf-8", errors="replace").splitlines(), where)


def parse_lines(lines: Iterable[str], where: str) -> RigRecording:
    """The samples of ``lines`` (comments and blank lines skipped); LatencyError naming the first
    bad line (``where: line N``)."""
    rows, numbers = [], []
    for number, raw in enumerate(lines, 1):
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        rows.append(_check_line(line.split(","), where, number, line))
        numbers.append(number)
    return _build(np.asarray(rows, dtype=np.float64).reshape(-1, 5), np.asarray(numbers), where)


def read_file(path: str) -> RigRecording:
    """A recorded rig file (LatencyError: missing, unreadable, a bad line)."""
    from devices.files import file_problem

    if (problem := file_problem(Path(path), "rig recording")):
        raise LatencyError(path, problem)
    try:
        data = Path(path).read_bytes()
    except OSError as err:
        raise LatencyError(path, err.strerror or str(err)) from None
    return parse_bytes(data, path)


class Recorder:
    """``--record FILE``: every line read, as read, written to ``FILE.partial`` and renamed to
    ``FILE`` when closed, whether the reading ended well or not (what was read is kept)."""

    def __init__(self, path: str | None) -> None:
        self.path = None if path is None else Path(path)
        self._f = None
        if self.path is not None:
            if not self.path.resolve().parent.is_dir():
                raise LatencyError("--record", f"the folder of {path!r} does not exist")
            self.partial = self.path.with_name(self.path.name + ".partial")
            try:
                self._f = open(self.partial, "w", encoding="utf-8", newline="")
            except OSError as err:
                raise LatencyError(f"--record {path}", err.strerror or str(err)) from None

    def write(self, line: str) -> None:
        if self._f is not None:
            self._f.write(line + "\n")

    def close(self) -> None:
        if self._f is None:
            return
        self._f.flush()
        os.fsync(self._f.fileno())
        self._f.close()
        self._f = None
        os.replace(self.partial, self.path)


def read_serial(url: str, seconds: float, recorder: Recorder, *, baudrate: int = 1_000_000, timeout_s: float = 2.0,
                port=None, progress: Callable[[float], None] | None = None) -> RigRecording:
    """Read the rig at ``url`` (any pyserial URL or device) until its own clock has advanced
    ``seconds`` (or Ctrl-C: what was read is measured). Every line goes to ``recorder``. A first
    line cut by the connection is skipped; a bad line after it, or no line for ``timeout_s``,
    is a LatencyError (``serial:URL: ...``) after the recording has been closed. ``port``: an
    open pyserial-like object (tests); else the URL is opened here."""
    import serial

    where = f"serial:{url}"
    if port is None:
        try:
            port = serial.serial_for_url(url, baudrate=baudrate, timeout=timeout_s)
        except (serial.SerialException, ValueError, OSError) as err:
            raise LatencyError(where, str(err).splitlines()[0] if str(err) else "cannot open") from None
    rows: list[tuple] = []
    numbers: list[int] = []
    first_us = last_us = None
    elapsed_us = 0
    number = 0
    try:
        buf = b""
        pending: list[bytes] = []            # whole lines read, not yet looked at
        while elapsed_us < seconds * 1e6:
            if not pending:
                if len(buf) > 256:            # the lines before it were read and kept first
                    raise LatencyError(where, f"garbage: {len(buf)} bytes without a line end after {len(rows)} samples")
                try:                          # what has arrived (at least a byte, or the timeout)
                    chunk = port.read(max(1, port.in_waiting))
                except serial.SerialException as err:
                    raise LatencyError(where, f"read failed after {len(rows)} samples: {err}") from None
                if not chunk:
                    raise LatencyError(where, f"the rig stopped sending: no line for {timeout_s:g} s after {len(rows)} samples")
                *pending, buf = (buf + chunk).split(b"\n")
                pending.reverse()
                continue
            number += 1
            line = pending.pop().decode("utf-8", errors="replace").strip()
            recorder.write(line)
            if not line or line.startswith("#"):
                continue
            try:
                row = _check_line(line.split(","), where, number, line)
            except LatencyError:
                if not rows and number == 1:  # the connection cut into the rig's first line
                    continue
                raise
            rows.append(row)
            numbers.append(number)
            us = row[0]
            if first_us is None:
                first_us = last_us = us
            step = us - last_us
            elapsed_us += step + (WRAP_US if step < -(WRAP_US // 2) else 0)
            last_us = us
            if progress is not None and len(rows) % 200 == 0:
                progress(min(1.0, elapsed_us / (seconds * 1e6)))
    except KeyboardInterrupt:
        pass
    finally:
        recorder.close()
        port.close()
    return _build(np.asarray(rows, dtype=np.float64).reshape(-1, 5), np.asarray(numbers), where)


def _still_mask(rate: np.ndarray) -> np.ndarray:
    dev = np.abs(rate - np.median(rate))
    return dev <= 0.05 * max(float(np.percentile(dev, 99)), 1e-12)


def pick_axis(rec: RigRecording) -> str:
    """The axis whose rate varies most (standard deviation)."""
    return AXES[int(np.argmax(rec.gyro_dps.std(axis=0)))]


def motion_deg(rec: RigRecording, axis: str) -> np.ndarray:
    """The angle about ``axis`` (degrees, 0 at the first sample): the rate less its bias (its
    mean over the still samples), integrated by the trapezoid rule on the rig's sample times."""
    rate = rec.gyro_dps[:, AXES.index(axis)]
    still = _still_mask(rate)
    bias = float(rate[still].mean()) if still.any() else 0.0
    r = rate - bias
    dt = np.diff(rec.t_ns) * 1e-9
    return np.concatenate([[0.0], np.cumsum(0.5 * (r[1:] + r[:-1]) * dt)])


def measure(rec: RigRecording, axis: str | None = None, threshold_deg: float | None = None,
            where: str = "recording") -> tuple[Alignment, str]:
    """(the alignment of the displayed angle with the gyro's, axis used) for ``rec``."""
    if rec.samples < 8:
        raise LatencyError(where, f"too few samples to measure: {rec.samples}")
    ax = axis or pick_axis(rec)
    if ax not in AXES:
        raise LatencyError("--axis", f"must be x, y or z, got {ax!r}")
    try:
        return align(rec.t_ns, motion_deg(rec, ax), rec.brightness, threshold_deg), ax
    except LatencyError as err:
        raise LatencyError(where, err.what) from None
