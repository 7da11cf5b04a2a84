"""Shared helpers of the compositor tests, and the GL fixtures ``ctx`` and ``gl_session``
(tests/gl_context.py: only the tests that render load GL)."""

import os
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from devices.pose import Pose

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from gl_context import ctx, gl_session  # noqa: E402,F401 - fixtures


@pytest.fixture(scope="session")
def euler_pose():
    """pose(yaw_deg, pitch_deg=0, roll_deg=0, position=(0,0,0)): yaw about +Y (positive turns
    left), then pitch about +X (positive looks up), then roll about -Z."""

    def make(yaw: float, pitch: float = 0.0, roll: float = 0.0, position=(0.0, 0.0, 0.0)) -> Pose:
        q = Rotation.from_euler("YXZ", [yaw, pitch, roll], degrees=True).as_quat()
        return Pose(tuple(q), tuple(position))

    return make


@pytest.fixture(scope="session")
def pattern():
    """pattern(w, h): a deterministic RGBA8 test image, smooth gradients plus a coarse checker,
    so that every pixel's position is recognisable and bilinear filtering stays gentle."""

    def make(w: int = 96, h: int = 80) -> np.ndarray:
        yy, xx = np.mgrid[0:h, 0:w]
        img = np.empty((h, w, 4), np.uint8)
        img[..., 0] = (30 + 200 * xx / max(w - 1, 1)).astype(np.uint8)
        img[..., 1] = (30 + 200 * yy / max(h - 1, 1)).astype(np.uint8)
        img[..., 2] = np.where((xx // 12 + yy // 12) % 2 == 0, 60, 190).astype(np.uint8)
        img[..., 3] = 255
        return img

    return make


@pytest.fixture
def serve_keeps_mesa_environment():
    """``serve`` in this process sets LP_NUM_THREADS (for its own context): put it back so that
    later GL tests in the pytest process render as they would alone (tests/conftest.py checks)."""
    before = os.environ.get("LP_NUM_THREADS")
    yield
    if before is None:
        os.environ.pop("LP_NUM_THREADS", None)
    else:
        os.environ["LP_NUM_THREADS"] = before
