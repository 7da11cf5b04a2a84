"""Readers for recordings in other formats, each converted to m2p's conventions, and
:func:`load_trace`, which picks the reader from the header line (or an explicit format).

Axis mappings (why: see docs/traces.md). All are proper rotations (determinant +1) except
Corbillon's, which converts Unity's left-handed frame to OpenXR's right-handed one:

- x-io CSV: sensor (x, y, z) with z up at rest → m2p (x, z, -y): x right, y forward (-Z), z up (+Y).
  Gyroscope deg/s → rad/s, accelerometer g → m/s² (× 9.80665), magnetometer µT as is.
- EuRoC MAV IMU: sensor x points up on the hovering MAV → m2p (-y, x, z) (90° about the
  sensor's z). Already rad/s, m/s², ns.
- Corbillon et al. head movement: Unity (+X right, +Y up, +Z forward, left-handed) → OpenXR
  by mirroring z; a quaternion (w, x, y, z) becomes (x, y, z, w) = (-x, -y, z, w).
  Consecutive samples are hemisphere-aligned, isolated glitch samples are dropped (counted
  in ``meta["glitches_dropped"]``).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from devices.files import file_problem
from devices.pose import angles_between_deg
from devices.trace_format import (
    Trace, TraceError, check_time_order, empty_rows, parse_float_rows, read_m2p_csv, read_npz,
    unit_quaternions,
)

__all__ = ["FORMATS", "detect_format", "load_trace", "read_xio", "read_euroc", "read_corbillon",
           "STANDARD_GRAVITY", "GLITCH_RATE_DEG_S"]

STANDARD_GRAVITY = 9.80665  # m/s² per g
GLITCH_RATE_DEG_S = 1500.0
"""A sample that jumps away from both neighbours faster than this (deg/s) while they agree is a glitch."""

FORMATS = ("m2p", "npz", "xio", "euroc", "corbillon")

_XIO_HEADER = ("Time (s)", "Gyroscope X (deg/s)", "Gyroscope Y (deg/s)", "Gyroscope Z (deg/s)",
               "Accelerometer X (g)", "Accelerometer Y (g)", "Accelerometer Z (g)")
_XIO_MAG = ("Magnetometer X (uT)", "Magnetometer Y (uT)", "Magnetometer Z (uT)")
_EUROC_HEADER = ("#timestamp [ns]", "w_RS_S_x [rad s^-1]", "w_RS_S_y [rad s^-1]", "w_RS_S_z [rad s^-1]",
                 "a_RS_S_x [m s^-2]", "a_RS_S_y [m s^-2]", "a_RS_S_z [m s^-2]")
_CORBILLON_HEADER = ("timestamp", "viewpoint", "w", "x", "y", "z")


def _first_line(text: str) -> str:
    for line in text.splitlines():
        if line.strip():
            return line.strip()
    return ""


def detect_format(path: str, text: str | None) -> str:
    """The format name for a file, from its extension (.npz) or its first line."""
    if text is None:
        return "npz"
    first = _first_line(text)
    if not first:
        raise TraceError(path, "empty file")
    if first.startswith("Time (s)"):
        return "xio"
    if first.startswith("#timestamp"):
        return "euroc"
    if first.split()[:2] == ["timestamp", "viewpoint"]:
        return "corbillon"
    if first.startswith("#") or first.startswith("t_ns"):
        return "m2p"
    raise TraceError(f"{path}:1", f"unrecognised header {first[:60]!r}; "
                     f"name the format with --format ({', '.join(FORMATS)})")


def _header(path: str, text: str, sep: str | None) -> tuple[tuple[str, ...], list[tuple[int, str]]]:
    lines = text.splitlines()
    for i, line in enumerate(lines):
        if line.strip():
            cols = tuple(c.strip() for c in (line.split(sep) if sep else line.split()))
            body = [(n, s) for n, s in enumerate(lines[i + 1:], start=i + 2) if s.strip()]
            return cols, body
    raise TraceError(path, "empty file")


def read_xio(path: str, text: str) -> Trace:
    """x-io Technologies CSV (Time (s), gyroscope deg/s, accelerometer g, magnetometer µT)."""
    cols, body = _header(path, text, ",")
    if cols[:7] != _XIO_HEADER or cols[7:] not in ((), _XIO_MAG):
        raise TraceError(f"{path}:1", f"not an x-io sensor CSV header: {','.join(cols)[:80]!r}")
    t, v, ln = parse_float_rows(path, body, len(cols), ",")
    rows = empty_rows("imu", len(t))
    rows["t_ns"] = np.round(t * 1e9).astype(np.int64)
    g = np.radians(v[:, 0:3])
    a = v[:, 3:6] * STANDARD_GRAVITY
    for name, src in (("g", g), ("a", a)) + ((("m", v[:, 6:9]),) if len(cols) == 10 else ()):
        rows[name + "x"], rows[name + "y"], rows[name + "z"] = src[:, 0], src[:, 2], -src[:, 1]
    meta = {"source": f"x-io CSV {os.path.basename(path)}", "axes": "m2p = (x, z, -y) of the x-io sensor"}
    return Trace("imu", rows, meta, path, ln)


def read_euroc(path: str, text: str) -> Trace:
    """EuRoC MAV dataset IMU CSV (#timestamp [ns], w_RS_S rad/s, a_RS_S m/s²)."""
    cols, body = _header(path, text, ",")
    if cols != _EUROC_HEADER:
        raise TraceError(f"{path}:1", f"not a EuRoC imu0 data.csv header: {','.join(cols)[:80]!r}")
    t, v, ln = parse_float_rows(path, body, 7, ",", int_time=True)
    rows = empty_rows("imu", len(t))
    rows["t_ns"] = t
    for name, src in (("g", v[:, 0:3]), ("a", v[:, 3:6])):
        rows[name + "x"], rows[name + "y"], rows[name + "z"] = -src[:, 1], src[:, 0], src[:, 2]
    meta = {"source": f"EuRoC IMU {os.path.basename(path)}", "axes": "m2p = (-y, x, z) of the EuRoC IMU"}
    return Trace("imu", rows, meta, path, ln)


def read_corbillon(path: str, text: str) -> Trace:
    """Corbillon et al. 360° video head movement log (timestamp viewpoint w x y z; seconds, Unity)."""
    cols, body = _header(path, text, None)
    if cols != _CORBILLON_HEADER:
        raise TraceError(f"{path}:1", f"not a Corbillon head-movement header: {' '.join(cols)[:80]!r}")
    # time s, then viewpoint (frame index), w, x, y, z
    t, v, ln = parse_float_rows(path, body, 6, None)
    wxyz = unit_quaternions(path, v[:, 1:5], ln)
    q = np.stack([-wxyz[:, 1], -wxyz[:, 2], wxyz[:, 3], wxyz[:, 0]], axis=1)
    t_ns = np.round(t * 1e9).astype(np.int64)
    keep = _non_glitches(q, t_ns)
    q, t_ns, ln = q[keep], t_ns[keep], ln[keep]
    q = hemisphere_align(q)
    rows = empty_rows("pose", len(t_ns))
    rows["t_ns"] = t_ns
    for j, c in enumerate(("qx", "qy", "qz", "qw")):
        rows[c] = q[:, j]
    meta = {"source": f"Corbillon head movement {os.path.basename(path)}",
            "axes": "Unity left-handed to OpenXR: (x, y, z, w) = (-x, -y, z, w)",
            "glitches_dropped": str(int((~keep).sum()))}
    return Trace("pose", rows, meta, path, ln)


def hemisphere_align(q: np.ndarray) -> np.ndarray:
    """Flip signs so each quaternion is on the same hemisphere as the previous one."""
    q = q.copy()
    if len(q) < 2:
        return q
    flips = np.concatenate([[False], np.einsum("ij,ij->i", q[1:], q[:-1]) < 0])
    sign = np.where(np.cumsum(flips) % 2 == 1, -1.0, 1.0)
    return q * sign[:, None]


def _non_glitches(q: np.ndarray, t_ns: np.ndarray) -> np.ndarray:
    """Mask of samples to keep: drops interior samples that jump away from both neighbours
    faster than GLITCH_RATE_DEG_S while the neighbours are close to each other."""
    keep = np.ones(len(q), dtype=bool)
    if len(q) < 3:
        return keep
    dt_prev = np.maximum((t_ns[1:-1] - t_ns[:-2]) / 1e9, 1e-3)
    dt_next = np.maximum((t_ns[2:] - t_ns[1:-1]) / 1e9, 1e-3)
    dt_span = np.maximum((t_ns[2:] - t_ns[:-2]) / 1e9, 1e-3)
    away_prev = angles_between_deg(q[1:-1], q[:-2]) / dt_prev
    away_next = angles_between_deg(q[1:-1], q[2:]) / dt_next
    across = angles_between_deg(q[:-2], q[2:]) / dt_span
    glitch = (away_prev > GLITCH_RATE_DEG_S) & (away_next > GLITCH_RATE_DEG_S) & (across < GLITCH_RATE_DEG_S / 4)
    keep[1:-1] = ~glitch
    return keep


_READERS = {"m2p": read_m2p_csv, "xio": read_xio, "euroc": read_euroc, "corbillon": read_corbillon}


def load_trace(path: str | os.PathLike[str], format: str | None = None, repair_time: bool = False) -> Trace:
    """Read any supported trace, convert it to m2p conventions and check its time order.

    format: one of FORMATS, or None to choose from the extension / header line.
    repair_time: drop samples whose timestamps repeat or go backwards (recorded in
    meta["repaired"]) instead of raising TimeOrderError.
    """
    p = str(path)
    if format is not None and format not in FORMATS:
        raise TraceError(p, f"unknown format {format!r}; choose one of {', '.join(FORMATS)}")
    if (problem := file_problem(p, "trace file")):
        raise TraceError(p, problem)
    is_npz = format == "npz" or (format is None and p.endswith(".npz"))
    if is_npz:
        trace = read_npz(p)
    else:
        try:
            text = Path(p).read_text(encoding="utf-8")
        except UnicodeDecodeError as err:
            raise TraceError(p, f"not a text trace ({err.reason} at byte {err.start})") from None
        except OSError as err:
            raise TraceError(p, err.strerror or str(err)) from None
        fmt = format or detect_format(p, text)
        trace = _READERS[fmt](p, text)
        trace.meta.setdefault("format", fmt)
    if len(trace) == 0:
        raise TraceError(p, "trace has no samples")
    return check_time_order(trace, repair=repair_time)
