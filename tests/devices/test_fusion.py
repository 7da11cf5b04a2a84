"""Fusion: against the x-io Fusion AHRS (imufusion) on the real recording, with and without a
constant gyro bias, and on synthetic motion with known answers."""

from pathlib import Path

import imufusion
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from devices.fusion import GRAVITY, Fusion, FusionError, FusionSettings, fuse_trace
from devices.readers import load_trace
from devices.samples import IMUSample

SKIP_S = 2.0  # both filters' start-up convergence


@pytest.fixture(scope="module")
def xio_reference_up(xio_full: Path) -> tuple[np.ndarray, np.ndarray]:
    """World up in the sensor frame, per sample, from imufusion's AHRS on the raw file (NWU)."""
    raw = np.loadtxt(xio_full, delimiter=",", skiprows=1)
    ahrs = imufusion.Ahrs()
    s = imufusion.AhrsSettings()
    s.gain, s.gyroscope_range, s.acceleration_rejection = 0.5, 2000.0, 10.0
    s.rejection_timeout, s.sample_rate = 500, 100.0
    ahrs.set_settings(s)
    q = np.empty((len(raw), 4))
    for i, r in enumerate(raw):
        ahrs.update_no_magnetometer(np.ascontiguousarray(r[1:4]), np.ascontiguousarray(r[4:7]))
        w, x, y, z = ahrs.get_quaternion()
        q[i] = (x, y, z, w)
    return raw[:, 0], Rotation.from_quat(q).inv().apply([0.0, 0.0, 1.0])


def _tilt_difference_deg(trace, settings, ref_up: np.ndarray) -> np.ndarray:
    q = fuse_trace(trace, settings).quaternions()
    up_body = Rotation.from_quat(q).inv().apply([0.0, 1.0, 0.0])
    up_sensor = np.stack([up_body[:, 0], -up_body[:, 2], up_body[:, 1]], axis=1)  # inverse of (x, z, -y)
    return np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", up_sensor, ref_up), -1.0, 1.0)))


@pytest.mark.parametrize("bias_deg_s", [(0.0, 0.0, 0.0), (1.0, -1.0, 1.0), (0.0, 1.5, 0.0)])
def test_tilt_tracks_imufusion_on_xio_recording(xio_full: Path, xio_reference_up, bias_deg_s) -> None:
    t_s, ref_up = xio_reference_up
    trace = load_trace(xio_full)
    for c, b in zip(("gx", "gy", "gz"), bias_deg_s):
        trace.data[c] += np.radians(b)
    err = _tilt_difference_deg(trace, FusionSettings(), ref_up)[t_s > SKIP_S]
    assert np.median(err) < 0.5, np.median(err)
    assert np.percentile(err, 95) < 2.0, np.percentile(err, 95)
    assert err.max() < 4.0, err.max()


def test_bias_matters_without_rest_estimation(xio_full: Path, xio_reference_up) -> None:
    """The same biased input with bias estimation switched off drifts off: the check above has teeth."""
    t_s, ref_up = xio_reference_up
    trace = load_trace(xio_full)
    for c in ("gx", "gy", "gz"):
        trace.data[c] += np.radians(1.0)
    err = _tilt_difference_deg(trace, FusionSettings(rest_rate=0.0), ref_up)[t_s > SKIP_S]
    assert np.median(err) > 1.0


def test_bias_estimate_converges_at_rest() -> None:
    bias = (0.01, -0.02, 0.015)
    f = Fusion()
    for i in range(6000):  # 6 s at 1 kHz, level and still (0.5 s to detect rest, then τ = 1 s)
        f.update(IMUSample(i * 1_000_000, bias, (0.0, GRAVITY, 0.0)))
    np.testing.assert_allclose(f.bias, bias, atol=1e-4)
    assert f.at_rest


def _spin(f: Fusion, rate: tuple[float, float, float], seconds: float, hz: int = 1000,
          accel: tuple[float, float, float] = (0.0, GRAVITY, 0.0), t0: int = 0) -> int:
    n = int(seconds * hz)
    for i in range(1, n + 1):
        f.update(IMUSample(t0 + i * 1_000_000_000 // hz, rate, accel))
    return t0 + n * 1_000_000_000 // hz


@pytest.mark.parametrize("axis", [(0.0, 1.0, 0.0), (0.0, -1.0, 0.0)])
def test_pure_yaw_integrates_exactly(axis) -> None:
    """Turning about world up with perfect gravity: yaw is the integral, tilt stays zero."""
    f = Fusion()
    f.update(IMUSample(0, (0.0, 0.0, 0.0), (0.0, GRAVITY, 0.0)))
    rate = tuple(0.8 * a for a in axis)  # below the rate limit, so tilt correction is active too
    _spin(f, rate, 1.0)
    np.testing.assert_allclose(Rotation.from_quat(f.orientation).as_rotvec(), np.multiply(axis, 0.8), atol=1e-9)


def test_initial_tilt_comes_from_gravity() -> None:
    f = Fusion()
    tilt = Rotation.from_euler("x", 30, degrees=True)  # head pitched up 30 degrees
    a_body = tilt.inv().apply([0.0, GRAVITY, 0.0])
    f.update(IMUSample(0, (0.0, 0.0, 0.0), tuple(a_body)))
    up_est = Rotation.from_quat(f.orientation).apply(a_body / GRAVITY)
    np.testing.assert_allclose(up_est, [0.0, 1.0, 0.0], atol=1e-9)


def test_linear_acceleration_does_not_pull_tilt() -> None:
    """|a| far from g (the head accelerating sideways, |a| = 1.28 g, outside the 15 % gate):
    the tilt is left alone, where a plain complementary filter would tilt by atan(0.8)."""
    f = Fusion()
    f.update(IMUSample(0, (0.0, 0.0, 0.0), (0.0, GRAVITY, 0.0)))
    _spin(f, (0.0, 0.0, 0.0), 1.0, accel=(0.8 * GRAVITY, GRAVITY, 0.0))
    assert Rotation.from_quat(f.orientation).magnitude() < 1e-9


def test_tilt_corrects_a_wrong_start() -> None:
    """Started 20 degrees off (gyro says nothing), gravity brings it back."""
    settings = FusionSettings()
    f = Fusion(settings)
    f.update(IMUSample(0, (0.0, 0.0, 0.0), (0.0, GRAVITY, 0.0)))
    f._q = list(Rotation.from_euler("z", 20, degrees=True).as_quat())  # noqa: SLF001 - inject an error
    _spin(f, (0.0, 0.0, 0.0), 10.0, hz=200)
    assert np.degrees(Rotation.from_quat(f.orientation).magnitude()) < 0.5


def test_magnetometer_pulls_heading_to_north() -> None:
    """Magnetic north along the body's +X (heading 90 degrees off -Z): the yaw settles so that
    north points to -Z in the world."""
    f = Fusion(FusionSettings(use_mag=True))
    mag = (30.0, -20.0, 0.0)  # horizontal part along body +X, a dip downwards
    f.update(IMUSample(0, (0.0, 0.0, 0.0), (0.0, GRAVITY, 0.0), mag))
    north = Rotation.from_quat(f.orientation).apply([30.0, 0.0, 0.0])
    np.testing.assert_allclose(north / 30.0, [0.0, 0.0, -1.0], atol=1e-9)
    # perturb yaw by 30 degrees and let the magnetometer correct it
    f._q = list((Rotation.from_euler("y", 30, degrees=True) * Rotation.from_quat(f.orientation)).as_quat())  # noqa: SLF001
    for i in range(1, 4001):
        f.update(IMUSample(i * 5_000_000, (0.0, 0.0, 0.0), (0.0, GRAVITY, 0.0), mag))
    north = Rotation.from_quat(f.orientation).apply([1.0, 0.0, 0.0])
    np.testing.assert_allclose(north, [0.0, 0.0, -1.0], atol=0.01)


def test_time_going_backwards_is_an_error() -> None:
    f = Fusion()
    f.update(IMUSample(10, (0.0, 0.0, 0.0), (0.0, GRAVITY, 0.0)))
    with pytest.raises(FusionError):
        f.update(IMUSample(5, (0.0, 0.0, 0.0), (0.0, GRAVITY, 0.0)))


def test_pose_trace_cannot_be_fused(data_dir: Path) -> None:
    with pytest.raises(FusionError) as exc:
        fuse_trace(load_trace(data_dir / "corbillon-synthetic.txt"))
    assert "IMU trace" in exc.value.what


def _heading_difference_deg(xio_full: Path, settings: FusionSettings) -> np.ndarray:
    """Heading of the sensor's x axis, m2p (north = -Z, west = -X) vs imufusion with its
    magnetometer (NWU), where that axis is not near vertical, after 5 s."""
    raw = np.loadtxt(xio_full, delimiter=",", skiprows=1)
    ahrs = imufusion.Ahrs()
    s = imufusion.AhrsSettings()
    s.gain, s.gyroscope_range, s.acceleration_rejection, s.magnetic_rejection = 0.5, 2000.0, 10.0, 10.0
    s.rejection_timeout, s.sample_rate = 500, 100.0
    ahrs.set_settings(s)
    q = np.empty((len(raw), 4))
    for i, r in enumerate(raw):
        ahrs.update(np.ascontiguousarray(r[1:4]), np.ascontiguousarray(r[4:7]), np.ascontiguousarray(r[7:10]))
        w, x, y, z = ahrs.get_quaternion()
        q[i] = (x, y, z, w)
    ex_ref = Rotation.from_quat(q).apply([1.0, 0.0, 0.0])
    ref = np.degrees(np.arctan2(ex_ref[:, 1], ex_ref[:, 0]))
    ex = Rotation.from_quat(fuse_trace(load_trace(xio_full), settings).quaternions()).apply([1.0, 0.0, 0.0])
    ours = np.degrees(np.arctan2(-ex[:, 0], -ex[:, 2]))
    ok = (np.abs(ex[:, 1]) < 0.8) & (raw[:, 0] > 5.0)
    return np.abs((ours - ref + 180.0) % 360.0 - 180.0)[ok]


def test_magnetometer_heading_tracks_imufusion_through_the_disturbance(xio_full: Path) -> None:
    """The x-io recording has a magnetic disturbance (field 13 % weaker) around 100-115 s;
    rejecting it keeps the heading with imufusion's."""
    err = _heading_difference_deg(xio_full, FusionSettings(use_mag=True))
    assert np.median(err) < 1.0 and np.percentile(err, 95) < 5.0 and err.max() < 10.0, (
        np.median(err), np.percentile(err, 95), err.max())
    inf = float("inf")
    naive = _heading_difference_deg(xio_full, FusionSettings(use_mag=True, mag_field_tolerance=inf,
                                                              mag_dip_tolerance=inf, mag_rejection=inf))
    assert np.percentile(naive, 95) > 30.0  # following the disturbed field goes far off
