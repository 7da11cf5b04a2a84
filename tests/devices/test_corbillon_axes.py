"""The Corbillon reader's axes, checked against the real MMSys'18 trace's own Euler file.

The dataset ships one viewer's head motion twice: as quaternions (what ``load_trace`` reads)
and as Unity yaw, pitch and roll (left-handed, +X right, +Y up, +Z forward; intrinsic Y, then
X, then Z). The Euler file is the ground truth: the direction each converted pose looks along
(OpenXR -Z of the head) must be the direction its yaw and pitch give, at every sample. The
negative control applies the reader's former mapping, (x, y, z, w) = (-x, -y, z, w), which
put the viewer's heading on the roll axis, and shows that the same check rejects it.
"""

from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from devices.readers import load_trace

HEAD = Path(__file__).resolve().parents[2] / "data" / "head"
QUATERNIONS = HEAD / "mmsys18-user1-quaternion.txt"
EULER = HEAD / "mmsys18-user1-euler.txt"
MIRROR_Z = np.diag([1.0, 1.0, -1.0])    # Unity's left-handed axes <-> OpenXR's right-handed ones


@pytest.fixture(scope="module")
def euler() -> np.ndarray:
    """(N, 5) rows of the Euler file: timestamp s, viewpoint, yaw, pitch, roll (radians)."""
    for p in (QUATERNIONS, EULER):
        if not p.is_file():
            pytest.fail(f"the MMSys'18 trace is missing: expected {p} (shipped in data/head/, see data/README.md)")
    return np.loadtxt(EULER, skiprows=1)


def _forward_from_euler(yaw: np.ndarray, pitch: np.ndarray) -> np.ndarray:
    """OpenXR direction of Unity's forward (+Z) after yaw about +Y and pitch about +X (left-handed)."""
    unity = np.stack([np.sin(yaw) * np.cos(pitch), -np.sin(pitch), np.cos(yaw) * np.cos(pitch)], axis=1)
    return unity @ MIRROR_Z


def _angles_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", a, b), -1.0, 1.0)))


def _rows(trace, euler: np.ndarray) -> np.ndarray:
    """The Euler rows of the trace's samples (file line L is data row L - 2 in both files)."""
    rows = trace.lines - 2
    np.testing.assert_allclose(euler[rows, 0] * 1e9, trace.t_ns, atol=1.0)   # the same instants
    return euler[rows]


def test_converted_poses_look_where_yaw_and_pitch_say(euler: np.ndarray) -> None:
    trace = load_trace(QUATERNIONS)
    assert trace.meta["glitches_dropped"] == "0" and len(trace) == len(euler) == 16053
    e = _rows(trace, euler)
    looks = Rotation.from_quat(trace.quaternions()).apply([0.0, 0.0, -1.0])
    err = _angles_deg(looks, _forward_from_euler(e[:, 2], e[:, 3]))
    assert err.max() < 0.01, f"forward direction off by up to {err.max():.4f} deg"


def test_roll_agrees_too(euler: np.ndarray) -> None:
    trace = load_trace(QUATERNIONS)
    e = _rows(trace, euler)
    unity = Rotation.from_euler("YXZ", e[:, 2:5]).as_matrix()
    truth = Rotation.from_matrix(MIRROR_Z @ unity @ MIRROR_Z)
    err = np.degrees((truth.inv() * Rotation.from_quat(trace.quaternions())).magnitude())
    assert err.max() < 0.01, f"orientation off by up to {err.max():.4f} deg"


def test_the_former_mapping_fails_the_same_check(euler: np.ndarray) -> None:
    """Negative control: (-x, -y, z, w) of the file's (w, x, y, z) looks elsewhere."""
    raw = np.loadtxt(QUATERNIONS, skiprows=1)
    w, x, y, z = raw[:, 2], raw[:, 3], raw[:, 4], raw[:, 5]
    looks = Rotation.from_quat(np.stack([-x, -y, z, w], axis=1)).apply([0.0, 0.0, -1.0])
    err = _angles_deg(looks, _forward_from_euler(euler[:, 2], euler[:, 3]))
    assert err.max() > 90.0 and np.median(err) > 5.0, (err.max(), np.median(err))
