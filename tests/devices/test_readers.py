"""Readers of other formats: the real x-io recording, EuRoC and Corbillon fixtures written in
their public formats, format detection, malformed files, and a property test that no text
makes a reader raise anything but TraceError."""

import os
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from devices.fusion import fuse_trace
from devices.readers import FORMATS, GLITCH_RATE_DEG_S, detect_format, load_trace
from devices.trace_format import TraceError

G = 9.80665


def test_xio_excerpt_units_and_axes(data_dir: Path) -> None:
    p = data_dir / "xio-excerpt.csv"
    trace = load_trace(p)
    raw = np.loadtxt(p, delimiter=",", skiprows=1)
    assert trace.kind == "imu" and len(trace) == 300 and trace.meta["format"] == "xio"
    np.testing.assert_array_equal(trace.t_ns, np.round(raw[:, 0] * 1e9).astype(np.int64))
    # m2p = (x, z, -y) of the sensor; deg/s → rad/s, g → m/s², µT unchanged
    np.testing.assert_allclose(trace.gyro(), np.radians(raw[:, [1, 3, 2]]) * [1, 1, -1])
    np.testing.assert_allclose(trace.accel(), raw[:, [4, 6, 5]] * [1, 1, -1] * G)
    np.testing.assert_allclose(trace.mag(), raw[:, [7, 9, 8]] * [1, 1, -1])
    # the board lies flat at the start: gravity reads along m2p's +Y
    mean_a = trace.accel().mean(axis=0)
    np.testing.assert_allclose(mean_a, [0.0, G, 0.0], atol=0.3)


def test_xio_full_recording(xio_full: Path) -> None:
    trace = load_trace(xio_full)
    assert len(trace) == 13514
    assert trace.duration_s == pytest.approx(135.3266, abs=1e-3)
    assert np.all(np.diff(trace.t_ns) > 0)


def test_euroc_fixture_mapping(data_dir: Path) -> None:
    trace = load_trace(data_dir / "euroc-imu-synthetic.csv")
    assert trace.kind == "imu" and len(trace) == 200 and trace.meta["format"] == "euroc"
    assert np.median(np.diff(trace.t_ns)) == 5_000_000
    # the sensor's x (up, turning at 0.5 rad/s) is m2p's +Y
    np.testing.assert_allclose(trace.gyro().mean(axis=0), [0.0, 0.5, 0.0], atol=2e-3)
    np.testing.assert_allclose(trace.accel().mean(axis=0), [0.0, G, 0.0], atol=5e-3)
    q = fuse_trace(trace).quaternions()[-1]
    yaw = Rotation.from_quat(q).as_rotvec()
    np.testing.assert_allclose(yaw, [0.0, 0.5 * 199 * 0.005, 0.0], atol=0.01)


def test_corbillon_fixture_conventions(data_dir: Path) -> None:
    trace = load_trace(data_dir / "corbillon-synthetic.txt")
    assert trace.kind == "pose" and trace.meta["format"] == "corbillon"
    assert trace.meta["glitches_dropped"] == "2"
    raw_rows = len((data_dir / "corbillon-synthetic.txt").read_text().splitlines()) - 1
    assert len(trace) == raw_rows - 2
    q = trace.quaternions()
    assert np.all(np.einsum("ij,ij->i", q[1:], q[:-1]) > 0), "not hemisphere-aligned"
    fwd = Rotation.from_quat(q).apply([0.0, 0.0, -1.0])
    # Unity: turning right at 60 deg/s, looking 10 deg down → OpenXR forward goes towards +X, y < 0
    t = (trace.t_ns - trace.t_ns[0]) * 1e-9
    yaw = np.degrees(np.arctan2(fwd[:, 0], -fwd[:, 2]))
    k = t < 2.5  # before the yaw wraps at 180 degrees
    np.testing.assert_allclose(yaw[k], 60.0 * t[k], atol=0.05)
    np.testing.assert_allclose(np.degrees(np.arcsin(fwd[:, 1])), -10.0, atol=0.05)
    # the two quarter-second gaps are kept, not filled in
    assert int(np.sum(np.diff(t) > 0.2)) == 2


@pytest.mark.filterwarnings("error")  # no numpy overflow warning on the way
def test_corbillon_huge_quaternion_components_are_normalised(tmp_path: Path) -> None:
    p = tmp_path / "k.txt"
    p.write_text("timestamp viewpoint w x y z\n0.0 0 1 0 0 0\n0.1 1 1e300 0 0 1e300\n0.2 2 1 0 0 1\n")
    q = load_trace(p).quaternions()
    s = np.sqrt(0.5)
    # the file's (w, x, y, z) = (1, 0, 0, 1) is OpenXR (x, y, z, w) = (-1, 0, 0, 1), normalised
    np.testing.assert_allclose(q, [[0, 0, 0, 1], [-s, 0, 0, s], [-s, 0, 0, s]], atol=1e-12)


@pytest.mark.parametrize("make, what", [
    (lambda p: p.mkdir(), "is a directory"),
    (lambda p: os.mkfifo(p), "not a regular file (a FIFO)"),  # must not block: stat, never open
    (lambda p: os.symlink("/dev/zero", p), "not a regular file (a device)"),
    (lambda p: None, "no such file"),
])
@pytest.mark.parametrize("suffix", [".csv", ".npz"])
def test_what_is_not_a_regular_file_says_what_it_is(tmp_path: Path, make, what: str, suffix: str) -> None:
    p = tmp_path / f"t{suffix}"
    make(p)
    with pytest.raises(TraceError) as exc:
        load_trace(p)
    assert exc.value.where == str(p) and exc.value.what.startswith(what)


def test_corbillon_glitch_rule_keeps_fast_but_real_motion(tmp_path: Path) -> None:
    # a fast but consistent turn (below the glitch rate) must not be dropped
    rate = GLITCH_RATE_DEG_S * 0.6
    lines = ["timestamp viewpoint w x y z"]
    for i in range(20):
        a = np.radians(rate * i * 0.01) / 2
        lines.append(f"{i * 0.01:.3f} {i} {np.cos(a):.6f} 0 {np.sin(a):.6f} 0")
    p = tmp_path / "fast.txt"
    p.write_text("\n".join(lines) + "\n")
    assert len(load_trace(p)) == 20


@pytest.mark.parametrize("name, fmt", [("xio-excerpt.csv", "xio"), ("euroc-imu-synthetic.csv", "euroc"),
                                       ("corbillon-synthetic.txt", "corbillon")])
def test_detect_format_from_header(data_dir: Path, name: str, fmt: str) -> None:
    p = data_dir / name
    assert detect_format(str(p), p.read_text()) == fmt


def test_unknown_header_asks_for_format(tmp_path: Path) -> None:
    p = tmp_path / "x.csv"
    p.write_text("a,b,c\n1,2,3\n")
    with pytest.raises(TraceError) as exc:
        load_trace(p)
    assert exc.value.where == f"{p}:1" and "--format" in exc.value.what


def test_explicit_format_overrides_detection(data_dir: Path) -> None:
    with pytest.raises(TraceError) as exc:
        load_trace(data_dir / "xio-excerpt.csv", format="euroc")
    assert "not a EuRoC" in exc.value.what


XIO_HEAD = ("Time (s),Gyroscope X (deg/s),Gyroscope Y (deg/s),Gyroscope Z (deg/s),"
            "Accelerometer X (g),Accelerometer Y (g),Accelerometer Z (g)")
EUROC_HEAD = ("#timestamp [ns],w_RS_S_x [rad s^-1],w_RS_S_y [rad s^-1],w_RS_S_z [rad s^-1],"
              "a_RS_S_x [m s^-2],a_RS_S_y [m s^-2],a_RS_S_z [m s^-2]")


@pytest.mark.parametrize("text, line, what", [
    (f"{XIO_HEAD}\n0,0,0,0,0,0,1\n0.01,0,0,0,0,0\n", 3, "expected 7 fields"),
    (f"{XIO_HEAD}\n0,0,0,0,0,0,1\n0.01,0,0,0,0,oops,1\n", 3, "not a number"),
    (f"{XIO_HEAD}\n0,0,0,0,0,0,1\n0,0,0,0,0,0,1\n", 3, "repeats"),
    ("Time (s),Gyroscope X (deg/s)\n0,1\n", 1, "not an x-io"),
    (f"{EUROC_HEAD}\n10,0,0,0,9.8,0,0\n5,0,0,0,9.8,0,0\n", 3, "goes backwards"),
    (f"{EUROC_HEAD}\n10.5,0,0,0,9.8,0,0\n", 2, "timestamp is not a number"),
    ("timestamp viewpoint w x y z\n0.0 0 1 0 0 0\n0.1 1 0 0 0 0\n", 3, "zero length"),
    ("timestamp viewpoint w x y z\n0.0 0 1 0 0\n", 2, "expected 6 fields"),
    ("timestamp viewpoint w x y z\n0.0 0 1 0 0 0\n-0.1 1 1 0 0 0\n", 3, "goes backwards"),
    # timestamps whose nanoseconds would not fit an int64: named at their own line, never wrapped
    (f"{XIO_HEAD}\n0,0,0,0,0,0,1\n0.01,0,0,0,0,0,1\n1e300,0,0,0,0,0,1\n", 4, "timestamp out of range"),
    (f"{XIO_HEAD}\n0,0,0,0,0,0,1\n-1e300,0,0,0,0,0,1\n0.02,0,0,0,0,0,1\n", 3, "timestamp out of range"),
    (f"{EUROC_HEAD}\n10,0,0,0,9.8,0,0\n99999999999999999999,0,0,0,9.8,0,0\n", 3, "timestamp out of range"),
    ("timestamp viewpoint w x y z\n0.0 0 1 0 0 0\n0.1 1 1 0 0 0\n1e300 3 1 0 0 0\n", 4, "timestamp out of range"),
])
def test_malformed_recordings(tmp_path: Path, text: str, line: int, what: str) -> None:
    p = tmp_path / "bad.txt"
    p.write_text(text)
    with pytest.raises(TraceError) as exc:
        load_trace(p)
    assert exc.value.where == f"{p}:{line}"
    assert what in exc.value.what


PREFIXES = ["", XIO_HEAD + "\n", EUROC_HEAD + "\n", "timestamp viewpoint w x y z\n", "t_ns,qx,qy,qz,qw\n",
            "# m: 1\nt_ns,gx,gy,gz,ax,ay,az\n"]


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(prefix=st.sampled_from(PREFIXES), body=st.text(alphabet="0123456789.,-e \n#naiftx", max_size=200),
       fmt=st.sampled_from([None, *[f for f in FORMATS if f != "npz"]]))
def test_no_text_raises_anything_but_trace_error(tmp_path: Path, prefix: str, body: str, fmt: str | None) -> None:
    p = tmp_path / "fuzz.txt"
    p.write_text(prefix + body)
    try:
        trace = load_trace(p, format=fmt)
    except TraceError:
        return
    assert len(trace) > 0 and np.all(np.diff(trace.t_ns) > 0)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.one_of(st.binary(max_size=120), st.binary(max_size=120).map(lambda b: b"PK\x03\x04" + b),
                      st.binary(max_size=120).map(lambda b: b"\x93NUMPY" + b)),
       suffix=st.sampled_from([".csv", ".npz", ".txt"]))
def test_no_bytes_raise_anything_but_trace_error(tmp_path: Path, data: bytes, suffix: str) -> None:
    p = tmp_path / f"fuzz{suffix}"
    p.write_bytes(data)
    try:
        trace = load_trace(p)
    except TraceError:
        return
    assert len(trace) > 0
