"""Regenerate the synthetic fixtures in tests/data (deterministic, seed 3).

euroc-imu-synthetic.csv: EuRoC MAV imu0/data.csv layout (header and units as the dataset
documents them), 200 Hz, 1 s; the sensor's x axis points up (reads +g), and the sensor turns
about x at 0.5 rad/s. corbillon-synthetic.txt: the Corbillon et al. head-movement log layout
(space separated, time in s, quaternion w x y z in the dataset's convention): a head turning right 60 deg/s and
looking down, ~30 Hz with jitter, two 0.25 s gaps, random sign flips, and two glitch samples.
These are synthetic data written in the public formats, not excerpts of the datasets.
"""

from pathlib import Path

import numpy as np

HERE = Path(__file__).parent


def euroc(rng: np.random.Generator) -> str:
    lines = ["#timestamp [ns],w_RS_S_x [rad s^-1],w_RS_S_y [rad s^-1],w_RS_S_z [rad s^-1],"
             "a_RS_S_x [m s^-2],a_RS_S_y [m s^-2],a_RS_S_z [m s^-2]"]
    t0 = 1403636579758555392
    for i in range(200):
        g = np.array([0.5, 0.0, 0.0]) + rng.normal(0, 1e-3, 3)
        a = np.array([9.80665, 0.0, 0.0]) + rng.normal(0, 1e-2, 3)
        lines.append(",".join([str(t0 + i * 5_000_000)] + [repr(float(v)) for v in (*g, *a)]))
    return "\n".join(lines) + "\n"


def corbillon(rng: np.random.Generator) -> str:
    lines = ["timestamp viewpoint w x y z"]
    t, k = 0.0, 0
    glitches = {20, 41}
    while t < 3.0:
        yaw = np.radians(60.0) * t          # Unity: +yaw about +Y turns right
        pitch = np.radians(10.0)            # Unity: +pitch about +X looks down
        cy, sy, cp, sp = np.cos(yaw / 2), np.sin(yaw / 2), np.cos(pitch / 2), np.sin(pitch / 2)
        # Unity rotation yaw(Y) * pitch(X), (w, x, y, z) in Unity's axes ...
        uw, ux, uy, uz = cy * cp, cy * sp, sy * cp, -sy * sp
        # ... written in the dataset's own quaternion convention, (w, -y, -z, x) of Unity's
        # (fitted to the real MMSys'18 Euler file; see docs/traces.md)
        q = np.array([uw, -uy, -uz, ux])
        if k in glitches:
            q = rng.normal(size=4)
            q /= np.linalg.norm(q)
        if rng.random() < 0.3:
            q = -q
        lines.append(f"{t:.6f} {k} " + " ".join(f"{v:.6f}" for v in q))
        k += 1
        t += 1 / 30 + rng.uniform(-0.004, 0.004)
        if k in (30, 60):
            t += 0.25
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    rng = np.random.default_rng(3)
    (HERE / "euroc-imu-synthetic.csv").write_text(euroc(rng))
    (HERE / "corbillon-synthetic.txt").write_text(corbillon(rng))
