"""Recorder: temporary name until close, flushed at least every second (what a crash keeps),
.npz output, mixed sample kinds, nothing recorded."""

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from devices.readers import load_trace
from devices.recorder import RecorderError, TraceRecorder, record
from devices.replay import ReplaySource
from devices.samples import IMUSample, PoseSample

DATA = Path(__file__).resolve().parents[1] / "data"


class Seconds:
    def __init__(self) -> None:
        self.now = 0.0

    def __call__(self) -> float:
        return self.now


def _imu(i: int, mag: bool = False) -> IMUSample:
    return IMUSample(i * 1_000_000, (0.1 * i, 0.0, 0.0), (0.0, 9.8, 0.0), (1.0, 2.0, 3.0) if mag else None)


def test_partial_until_close_then_renamed(tmp_path: Path) -> None:
    out = tmp_path / "rec.csv"
    rec = TraceRecorder(out, {"device": "fake"})
    for i in range(5):
        rec.write(_imu(i))
    assert not out.exists() and rec.partial.exists()
    assert rec.close() == out
    assert out.exists() and not rec.partial.exists()
    trace = load_trace(out)
    assert len(trace) == 5 and trace.meta["device"] == "fake"
    np.testing.assert_allclose(trace.data["gx"], 0.1 * np.arange(5))


def test_a_crash_loses_at_most_the_last_second(tmp_path: Path) -> None:
    clock = Seconds()
    rec = TraceRecorder(tmp_path / "rec.csv", flush_interval_s=1.0, clock=clock)
    for i in range(100):  # 100 samples over 2.5 s of host time
        clock.now = i * 0.025
        rec.write(_imu(i))
    # "crash": read what is on disk without closing (the buffer may still hold the rest)
    on_disk = load_trace(rec.partial, format="m2p")
    assert rec.flushes == 2
    assert len(on_disk) >= 81  # flushed at 1.0 s and 2.0 s: everything up to sample 80 is safe
    rec.close()


def test_npz_output(tmp_path: Path) -> None:
    out = tmp_path / "rec.npz"
    with TraceRecorder(out) as rec:
        for i in range(4):
            rec.write(_imu(i, mag=True))
        assert rec.partial.name == "rec.npz.partial.csv"
    trace = load_trace(out)
    assert trace.has_mag and len(trace) == 4


def test_pose_samples_with_and_without_position(tmp_path: Path) -> None:
    out = tmp_path / "p.csv"
    with TraceRecorder(out) as rec:
        rec.write(PoseSample(0, (0.0, 0.0, 0.0, 1.0), (1.0, 2.0, 3.0)))
        rec.write(PoseSample(1, (0.0, 0.0, 0.0, 1.0), None))
    trace = load_trace(out)
    np.testing.assert_allclose(trace.data["px"], [1.0, np.nan])


def test_mixed_kinds_are_refused(tmp_path: Path) -> None:
    rec = TraceRecorder(tmp_path / "m.csv")
    rec.write(_imu(0))
    with pytest.raises(RecorderError) as exc:
        rec.write(PoseSample(1, (0.0, 0.0, 0.0, 1.0)))
    assert "sample 2 is pose" in exc.value.what
    rec.close()


def test_nothing_recorded_writes_nothing(tmp_path: Path) -> None:
    rec = TraceRecorder(tmp_path / "e.csv")
    with pytest.raises(RecorderError):
        rec.close()
    assert list(tmp_path.iterdir()) == []


def test_unwritable_destination(tmp_path: Path) -> None:
    with pytest.raises(RecorderError) as exc:
        TraceRecorder(tmp_path / "missing-dir" / "x.csv")
    assert "missing-dir" in exc.value.where


def test_record_a_replayed_trace(tmp_path: Path, data_dir: Path) -> None:
    src = ReplaySource(load_trace(data_dir / "xio-excerpt.csv"), fast=True)
    n = record(src, tmp_path / "r.csv", max_samples=120)
    assert n == 120 and src.closed
    back = load_trace(tmp_path / "r.csv")
    orig = load_trace(data_dir / "xio-excerpt.csv")
    np.testing.assert_array_equal(np.diff(back.t_ns), np.diff(orig.t_ns[:120]))
    np.testing.assert_allclose(back.gyro(), orig.gyro()[:120])


def test_record_duration_counts_sample_time(tmp_path: Path, data_dir: Path) -> None:
    src = ReplaySource(load_trace(data_dir / "xio-excerpt.csv"), fast=True)
    n = record(src, tmp_path / "r.csv", duration_s=1.0)
    assert n == 100  # 100 Hz: samples at 0 .. 0.998 s (the next is past 1 s)


def test_source_error_is_not_masked_and_leaves_nothing(tmp_path: Path) -> None:
    from devices.errors import DeviceError

    def failing():
        raise DeviceError("serial /dev/ttyUSB0", "no complete teapot frame for 2 s")
        yield  # pragma: no cover

    with pytest.raises(DeviceError) as exc:
        record(failing(), tmp_path / "x.csv")
    assert "teapot" in exc.value.what
    assert list(tmp_path.iterdir()) == []


def test_source_error_after_samples_keeps_them(tmp_path: Path) -> None:
    from devices.errors import DeviceError

    def failing():
        yield _imu(0)
        yield _imu(1)
        raise DeviceError("dk2", "gone")

    with pytest.raises(DeviceError):
        record(failing(), tmp_path / "x.csv")
    assert len(load_trace(tmp_path / "x.csv")) == 2


def test_transport_latency_summary_from_host_ns(tmp_path: Path) -> None:
    out = tmp_path / "lat.csv"
    with TraceRecorder(out) as rec:
        for i in range(100):
            t = i * 1_000_000
            rec.write(IMUSample(t, (0.0, 0.0, 0.0), (0.0, 9.8, 0.0), host_ns=t + 2_000_000 + (i % 10) * 100_000))
    trace = load_trace(out)
    assert len(trace) == 100
    assert trace.meta["host_minus_sample_ms"].startswith("p50 2.450, p99 2.900, max 2.900 (100 samples")


def test_directory_as_destination_is_refused_up_front(tmp_path: Path) -> None:
    (tmp_path / "d").mkdir()
    src = ReplaySource(load_trace(DATA / "xio-excerpt.csv"), fast=True)
    with pytest.raises(RecorderError) as exc:
        record(src, tmp_path / "d")
    assert exc.value.where == str(tmp_path / "d") and "is a directory" in exc.value.what
    assert [p.name for p in tmp_path.iterdir()] == ["d"]  # no d.partial
    assert src.closed  # the source is released too


@pytest.mark.parametrize("name", ["r.csv", "r.npz"])
def test_a_complete_recording_survives_a_failed_rename(tmp_path: Path, name: str) -> None:
    # the destination turns into a directory while recording: publishing fails, the data must not
    rec = TraceRecorder(tmp_path / name)
    for i in range(3):
        rec.write(_imu(i))
    (tmp_path / name).mkdir()
    with pytest.raises(RecorderError) as exc:
        rec.close()
    assert exc.value.where == str(tmp_path / name)
    assert f"the 3 recorded samples are kept in {rec.partial}" in exc.value.what
    assert len(load_trace(rec.partial)) == 3


def test_disk_full_before_anything_reached_the_disk_leaves_nothing(tmp_path: Path) -> None:
    os.symlink("/dev/full", tmp_path / "r.csv.partial")  # every write fails with ENOSPC
    src = ReplaySource(load_trace(DATA / "xio-excerpt.csv"), fast=True)
    with pytest.raises(RecorderError) as exc:
        record(src, tmp_path / "r.csv")
    assert exc.value.line() == f"{tmp_path / 'r.csv'}: cannot write (No space left on device); nothing written"
    assert list(tmp_path.iterdir()) == []


_FILL_DISK = """
import resource, signal, sys
from devices.recorder import TraceRecorder
from devices.samples import IMUSample
signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # a write past the limit then fails with EFBIG
resource.setrlimit(resource.RLIMIT_FSIZE, (4000, resource.getrlimit(resource.RLIMIT_FSIZE)[1]))
rec = TraceRecorder(sys.argv[1], flush_interval_s=0.0)  # flushed after every sample
try:
    for i in range(10_000):
        rec.write(IMUSample(i * 1_000_000, (0.1, 0.2, 0.3), (0.0, 9.8, 0.0), None))
except Exception as err:
    print(err.line())
"""


def test_disk_full_after_flushes_keeps_what_reached_the_disk(tmp_path: Path) -> None:
    out = tmp_path / "r.csv"
    res = subprocess.run([sys.executable, "-c", _FILL_DISK, str(out)], capture_output=True, text=True, timeout=60)
    partial = tmp_path / "r.csv.partial"
    kept = load_trace(partial)  # a readable trace: the half-written last row was cut off
    assert 0 < len(kept) < 10_000 and partial.stat().st_size <= 4000
    assert res.stdout.startswith(f"{out}: cannot write (File too large); the first {len(kept)} of ")
    assert f"samples are kept in {partial}" in res.stdout
    assert not out.exists()
