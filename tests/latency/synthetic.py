"""Synthetic head traces with closed-form motion, for the closed-loop tests."""

import numpy as np

from devices.trace_format import Trace, empty_rows


def turn(rate_deg_s: float, accel_deg_s2: float = 0.0, seconds: float = 2.0, hz: float = 1000.0) -> Trace:
    """A pose trace turning about +Y: angle(t) = rate t + accel t² / 2 (degrees, t from 0 s)."""
    t_ns = np.round(np.arange(0.0, seconds + 0.5 / hz, 1.0 / hz) * 1e9).astype(np.int64)
    t = t_ns * 1e-9
    half = np.radians(rate_deg_s * t + 0.5 * accel_deg_s2 * t * t) / 2
    rows = empty_rows("pose", len(t))
    rows["t_ns"], rows["qx"], rows["qy"], rows["qz"], rows["qw"] = t_ns, 0.0, np.sin(half), 0.0, np.cos(half)
    return Trace("pose", rows, {"source": f"synthetic turn {rate_deg_s} deg/s + {accel_deg_s2} deg/s^2"}, "<synthetic turn>")


def angle_deg(rate_deg_s: float, accel_deg_s2: float, t_ns: np.ndarray) -> np.ndarray:
    t = np.asarray(t_ns, dtype=np.float64) * 1e-9
    return rate_deg_s * t + 0.5 * accel_deg_s2 * t * t
