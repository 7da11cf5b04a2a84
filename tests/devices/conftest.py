"""Shared fixtures for the devices/ core tests: where the test data lives."""

from pathlib import Path

import pytest

DATA = Path(__file__).resolve().parents[1] / "data"
SHARED_XIO = Path(__file__).resolve().parents[2] / ".." / "shared" / "data" / "imu" / "xio-fusion-sensor_data.csv"


@pytest.fixture(scope="session")
def data_dir() -> Path:
    return DATA


@pytest.fixture(scope="session")
def xio_full() -> Path:
    """The full 135 s x-io recording from ../shared; fails (never skips) when it is absent."""
    p = SHARED_XIO.resolve()
    if not p.is_file():
        pytest.fail(f"the x-io recording is missing at {p}; copy xio-fusion-sensor_data.csv "
                    "(MIT, x-io Technologies Fusion repository) to ../shared/data/imu/")
    return p
