"""Shared fixtures for the devices/ tests: where the test data lives, and taking samples from a live source."""

import threading
from pathlib import Path

import pytest

DATA = Path(__file__).resolve().parents[1] / "data"
XIO_FULL = Path(__file__).resolve().parents[2] / "data" / "imu" / "xio-fusion-sensor_data.csv"


@pytest.fixture(scope="session")
def data_dir() -> Path:
    return DATA


@pytest.fixture(scope="session")
def xio_full() -> Path:
    """The full 135 s x-io recording shipped in data/imu/; fails (never skips) when it is absent."""
    p = XIO_FULL.resolve()
    if not p.is_file():
        pytest.fail(f"the x-io recording is missing at {p}: it ships with m2p in data/imu/ "
                    "(MIT, x-io Technologies Fusion repository; see data/README.md)")
    return p


def take_samples(src, n: int, timeout_s: float = 5.0) -> list:
    """Take n items from a live source; a watchdog closes it so a bug fails the test instead of hanging."""
    watchdog = threading.Timer(timeout_s, src.close)
    watchdog.start()
    out = []
    try:
        for s in src:
            out.append(s)
            if len(out) == n:
                break
    finally:
        watchdog.cancel()
    return out


@pytest.fixture
def take():
    """``take(src, n)``: the first n samples of a live source, never hanging (see take_samples)."""
    return take_samples
