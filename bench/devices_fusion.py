"""Fusion cost per IMU sample: samples per second and the share of one core a 1 kHz tracker
takes (target: under 5 %). Also the same per-sample step written with scipy Rotation, to show
why the hot path is hand-written, and fusion + pose-history push (the tracker's per-sample work).

    .venv/bin/python bench/devices_fusion.py [--quick] [--samples N]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from devices.fusion import GRAVITY, Fusion, FusionSettings  # noqa: E402
from devices.history import PoseHistory  # noqa: E402
from devices.readers import load_trace  # noqa: E402

XIO = Path(__file__).resolve().parents[1] / "data" / "imu" / "xio-fusion-sensor_data.csv"


def inputs(n: int) -> tuple[list[int], list[tuple], list[tuple], list[tuple], str]:
    """n samples at 1 kHz timing: the x-io recording's motion (repeated) or synthetic motion."""
    if XIO.resolve().is_file():
        tr = load_trace(XIO.resolve())
        g, a, m, what = tr.gyro(), tr.accel(), tr.mag(), "x-io recording (re-timed to 1 kHz)"
    else:
        rng = np.random.default_rng(0)
        g = rng.normal(0, 0.5, (5000, 3))
        a = np.array([0.0, GRAVITY, 0.0]) + rng.normal(0, 0.3, (5000, 3))
        m = np.array([20.0, -40.0, 0.0]) + rng.normal(0, 0.5, (5000, 3))
        what = "synthetic motion (x-io recording not found)"
    idx = np.arange(n) % len(g)
    t = (np.arange(n) * 1_000_000).tolist()
    return (t, [tuple(v) for v in g[idx].tolist()], [tuple(v) for v in a[idx].tolist()],
            [tuple(v) for v in m[idx].tolist()], what)


def scipy_step_factory():
    """The same gyro integration + gravity correction, one sample at a time with scipy."""
    state = {"r": Rotation.identity(), "t": None}

    def step(t_ns: int, gyro, accel) -> None:
        if state["t"] is None:
            state["t"] = t_ns
            return
        dt = (t_ns - state["t"]) * 1e-9
        state["t"] = t_ns
        up = state["r"].inv().apply([0.0, 1.0, 0.0])
        an = np.asarray(accel) / np.linalg.norm(accel)
        w = np.asarray(gyro) + 0.5 * np.cross(an, up)
        state["r"] = state["r"] * Rotation.from_rotvec(w * dt)

    return step


def rate(fn, t, g, a) -> float:
    t0 = time.perf_counter()
    for i in range(len(t)):
        fn(t[i], g[i], a[i])
    return len(t) / (time.perf_counter() - t0)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="fewer samples (a few seconds in all)")
    ap.add_argument("--samples", type=int, help="samples per measurement (default 200000, quick 30000)")
    ns = ap.parse_args()
    n = ns.samples or (30_000 if ns.quick else 200_000)
    t, g, a, m, what = inputs(n)

    f = Fusion()
    fusion_rate = rate(lambda ti, gi, ai: f.step(ti, gi, ai), t, g, a)
    fm = Fusion(FusionSettings(use_mag=True))
    mi = iter(m)
    mag_rate = rate(lambda ti, gi, ai: fm.step(ti, gi, ai, next(mi)), t, g, a)
    f2 = Fusion()
    h = PoseHistory(4096)

    def tracker_step(ti, gi, ai) -> None:
        h.push(ti, f2.step(ti, gi, ai), None, f2.angular_velocity)

    tracker_rate = rate(tracker_step, t, g, a)
    n_scipy = max(2000, n // 20)
    scipy_rate = rate(scipy_step_factory(), t[:n_scipy], g[:n_scipy], a[:n_scipy])

    print(f"input: {what}, {n} samples")
    print("| per-sample work | samples/s | share of one core at 1 kHz |")
    print("| --- | ---: | ---: |")
    for name, r in (("m2p fusion step (hand-written floats)", fusion_rate),
                    ("fusion step with magnetometer yaw", mag_rate),
                    ("fusion + pose-history push (tracker thread)", tracker_rate),
                    ("same step with scipy Rotation per sample", scipy_rate)):
        print(f"| {name} | {r:,.0f} | {100.0 * 1000.0 / r:.2f} % |")
    print(f"hand-written / scipy speed ratio: {fusion_rate / scipy_rate:.1f}x (same run)")


if __name__ == "__main__":
    main()
