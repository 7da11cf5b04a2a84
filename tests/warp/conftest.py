"""GL fixtures: one EGL context for the whole session (llvmpipe on machines without a GPU).

If EGL is missing the tests fail loudly with the install command; they are never skipped.
Each test is checked for a clean ``ctx.error`` afterwards.
"""

import pytest

from warp.context import create_context


@pytest.fixture(scope="session")
def gl_session():
    ctx = create_context()  # raises GLContextError naming the apt-get command
    yield ctx
    ctx.release()


@pytest.fixture
def ctx(gl_session):
    # Make the session context current again: an earlier test may have run warpd in-process,
    # which creates (and so makes current) and releases a context of its own.
    gl_session.__enter__()
    gl_session.error  # clear any stale error flag
    yield gl_session
    assert gl_session.error == "GL_NO_ERROR"


# Shared helpers of the compositor tests (fixtures, since tests are imported with importlib).

import numpy as np
from scipy.spatial.transform import Rotation

from devices.pose import Pose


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
