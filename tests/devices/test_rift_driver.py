"""The Rift driver end to end through a fake hidapi device: samples, feature reports,
keep-alives from the driver's thread, unplug and re-plug, prompt close."""

from __future__ import annotations

import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from devices import rift
from devices.rift import TrackerNotFound, open_tracker
from devices.source import SampleSource

sys.path.insert(0, str(Path(__file__).resolve().parent))
from hid_fake import FakeClock, FakeRiftBus, RawSample, encode_dk1, encode_dk2  # noqa: E402

MS = 1_000_000
FAST = dict(keepalive_period_s=0.05, read_timeout_s=0.01, reopen_interval_s=0.01, anchor_reports=4)
SLOTS = {"dk1": 3, "dk2": 2}
SLEW = 500e-6   # the assembler's anchor slews by at most 500 ppm of device time (devices/rift/timing.py)


def _spaced_1ms(t: list[int], per_report: int = 1) -> None:
    """Samples 1 ms apart, to within the anchor's slew over one report (the host clock here is
    the real one, so the anchor follows the reading thread's delays)."""
    np.testing.assert_allclose(np.diff(t), MS, atol=SLEW * per_report * MS)


def _raw(k: int) -> RawSample:
    return RawSample((k, -2 * k, 98_100 - k), (-k, 3 * k, 1_048_575 - k))


def _reports(model: str, n: int, start: int = 0, per_report: int = 1) -> list[bytes]:
    """n reports of per_report samples each; sample number k carries _raw(k)."""
    out = []
    for r in range(n):
        ks = range(start + r * per_report, start + (r + 1) * per_report)
        newest = ks[-1]
        if model == "dk1":
            out.append(encode_dk1([_raw(k) for k in ks], timestamp=newest % 65536, temperature=2500,
                                  mag=(100, 200, 300)))
        else:
            out.append(encode_dk2([_raw(k) for k in ks], timestamp=newest * 1000, running=newest % 65536,
                                  temperature=2500, mag=(100, 200, 300)))
    return out



def _wait_for(cond, timeout_s: float = 3.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if cond():
            return True
        time.sleep(0.005)
    return cond()


@pytest.mark.parametrize("model, per_report", [("dk1", 1), ("dk1", 3), ("dk2", 1), ("dk2", 2)])
def test_samples_end_to_end(model, per_report, take):
    bus = FakeRiftBus(model)
    n_reports = 40
    bus.push(*_reports(model, n_reports, per_report=per_report), period_s=per_report / 1000)
    with open_tracker(model, device_factory=bus.device, **FAST) as src:
        assert isinstance(src, SampleSource)
        samples = take(src, n_reports * per_report)
        stats = src.stats
        latency = src.transport_latency()
    assert len(samples) == n_reports * per_report
    t = np.array([s.t_ns for s in samples])
    _spaced_1ms(t, per_report)
    accel = np.array([s.accel for s in samples])
    gyro = np.array([s.gyro for s in samples])
    expected = [_raw(k) for k in range(len(samples))]
    np.testing.assert_allclose(accel, np.array([r.accel for r in expected]) * 1e-4)
    np.testing.assert_allclose(gyro, np.array([r.gyro for r in expected]) * 1e-4)
    assert all(s.temperature_c == pytest.approx(25.0) for s in samples)
    assert all(s.host_ns is not None and s.host_ns >= s.t_ns - 50 * MS for s in samples)
    assert stats["reports"] == n_reports and stats["lost_samples"] == 0
    assert latency is not None and latency.count == n_reports


# Host arrival of report r, on a fake clock: 7 ms of transport plus a jitter pattern (µs).
START_NS = 5_000_000_000
JITTER_US = [900, 0, 800, 300, 1200, 400, 1300, 350, 700, 0, 900, 100]  # arrivals stay in order


@pytest.mark.parametrize("model, per_report", [("dk1", 1), ("dk1", 3), ("dk2", 2)])
def test_sample_times_on_a_fake_clock(model, per_report, take):
    """Every host time the driver uses comes from its clock: with a fake one, arrival times,
    the anchor (host minus device time, least over the first anchor_reports) and so every
    sample time and the transport-latency statistics are exact numbers."""
    clock = FakeClock(START_NS)
    bus = FakeRiftBus(model, clock=clock)
    n = len(JITTER_US)
    arrival = [START_NS + 7 * MS + (r + 1) * per_report * MS + JITTER_US[r] * 1000 for r in range(n)]
    bus.push(*_reports(model, n, per_report=per_report), at_ns=arrival)
    anchor_reports = 4
    with open_tracker(model, device_factory=bus.device, clock=clock,
                      **{**FAST, "anchor_reports": anchor_reports}) as src:
        samples = take(src, n * per_report)
        latency = src.transport_latency()
    # report r's newest sample is sample (r + 1) * per_report - 1, device time relative to report 0's
    newest_device = [r * per_report * MS for r in range(n)]
    anchor = min(a - d for a, d in zip(arrival[:anchor_reports], newest_device[:anchor_reports]))
    expected_t = [anchor + newest_device[r] - (per_report - 1 - i) * MS for r in range(n) for i in range(per_report)]
    assert [s.t_ns for s in samples] == expected_t
    assert [s.host_ns for s in samples] == [a for a in arrival for _ in range(per_report)]
    offsets = [a - anchor - d for a, d in zip(arrival, newest_device)]   # beyond the fastest report
    assert (latency.count, latency.min_ns, latency.max_ns) == (n, min(offsets), max(offsets))
    assert latency.mean_ns == pytest.approx(np.mean(offsets))
    assert min(offsets) == 0 and max(offsets) == 1300 * 1000  # the jitter, beyond report 1's


def test_keepalive_schedule_on_a_fake_clock():
    """Idle reads move the fake clock by their timeout; keep-alives fall exactly one period
    apart on it, the first one while opening."""
    clock = FakeClock(START_NS)
    bus = FakeRiftBus("dk2", clock=clock)
    with open_tracker("dk2", device_factory=bus.device, clock=clock,
                      **{**FAST, "keepalive_period_s": 0.05, "read_timeout_s": 0.01}):
        assert _wait_for(lambda: len(bus.keepalives) >= 6)
    sent = [t for t, _ in bus.keepalives][:6]
    assert sent == [START_NS + k * 50 * MS for k in range(6)]


def test_unplug_event_is_stamped_by_the_clock():
    clock = FakeClock(START_NS)
    bus = FakeRiftBus("dk1", clock=clock)
    seen = []
    with open_tracker("dk1", device_factory=bus.device, clock=clock, on_event=seen.append, **FAST):
        assert _wait_for(lambda: clock.now >= START_NS + 30 * MS)
        bus.unplug()
        gone_at = clock.now
        assert _wait_for(lambda: any(e.kind == "unplugged" for e in seen))
    event = next(e for e in seen if e.kind == "unplugged")
    assert event.host_ns == gone_at  # nothing moves a fake clock but the device's reads


@pytest.mark.parametrize("model, expected", [
    ("dk1", bytes([8, 0, 0, 0x10, 0x27])),
    ("dk2", bytes([17, 0, 0, 11, 0x10, 0x27])),
], ids=["dk1", "dk2"])
def test_keepalives_sent_from_driver_thread(model, expected):
    bus = FakeRiftBus(model)
    period = 0.05
    with open_tracker(model, device_factory=bus.device, **{**FAST, "keepalive_period_s": period}) as src:
        assert _wait_for(lambda: len(bus.keepalives) >= 5)
        sent = src.stats["keepalives_sent"]
    kas = bus.keepalives
    assert all(data == expected for _, data in kas)  # 10 s interval, right report id
    senders = [name for (_, d), name in zip(bus.feature_writes, bus.feature_threads) if d[0] in (8, 17)]
    assert senders[0] == threading.current_thread().name  # the first one while opening
    assert set(senders[1:]) == {f"rift-{model}"}          # then from the driver's own thread
    assert sent >= 5
    gaps = np.diff([t for t, _ in kas]) / 1e9
    assert gaps.min() >= 0.9 * period  # never sent more often than the period


def test_configuration_requests_hmd_frame_and_calibration():
    bus = FakeRiftBus("dk1", config_flags=0x40 | 0x01, packet_interval=3)
    with open_tracker("dk1", device_factory=bus.device, **FAST) as src:
        configs = [d for _, d in bus.feature_writes if d[0] == 2]
        assert len(configs) == 1
        flags = configs[0][3]
        assert flags & 0x40 == 0 and flags & 0x01 == 0 and flags & 0x0C == 0x0C
        assert configs[0][4] == 3 and configs[0][5:7] == (1000).to_bytes(2, "little")
        assert src.sensor_config.flags == flags
        assert (src.sensor_range.accel_g, src.sensor_range.gyro_dps, src.sensor_range.mag_mgauss) == (4, 2000, 2500)
        assert src.events() == []


def test_firmware_that_keeps_sensor_coordinates_is_reported():
    bus = FakeRiftBus("dk2", sticky_sensor_coordinates=True)
    with open_tracker("dk2", device_factory=bus.device, **FAST) as src:
        events = src.events()
    assert [e.kind for e in events] == ["info"]
    assert "sensor coordinates" in events[0].detail


@pytest.mark.parametrize("model", ["dk1", "dk2"])
def test_unplug_is_an_event_and_replug_resumes(model, take):
    bus = FakeRiftBus(model)
    seen = []
    src = open_tracker(model, device_factory=bus.device, on_event=seen.append, **FAST)
    try:
        bus.push(*_reports(model, 10), period_s=0.001)
        first = take(src, 10)
        bus.unplug()
        assert _wait_for(lambda: any(e.kind == "unplugged" for e in seen))
        time.sleep(0.05)  # several failed re-open attempts while it is away
        bus.replug()
        assert _wait_for(lambda: any(e.kind == "reconnected" for e in seen))
        bus.push(*_reports(model, 10, start=5000), period_s=0.001)
        second = take(src, 10)
        kinds = [e.kind for e in src.events()]
    finally:
        src.close()
    assert kinds == ["unplugged", "reconnected"]
    assert len(first) == 10 and len(second) == 10
    assert second[0].t_ns > first[-1].t_ns
    _spaced_1ms([s.t_ns for s in second])
    np.testing.assert_allclose(second[0].gyro, np.array(_raw(5000).gyro) * 1e-4)
    assert bus.opens == 2 and src.stats["reconnects"] == 1
    # The re-opened device is configured again and kept alive again.
    assert sum(1 for _, d in bus.feature_writes if d[0] == 2) == 2
    assert len(bus.keepalives) >= 2


def test_absent_tracker_is_a_one_line_error():
    bus = FakeRiftBus("dk1")
    bus.unplug()
    with pytest.raises(TrackerNotFound) as info:
        open_tracker("dk1", device_factory=bus.device, **FAST)
    line = info.value.line()
    assert "\n" not in line and "0x2833" in line and "0x0001" in line


def test_open_by_path():
    bus = FakeRiftBus("dk2")
    with open_tracker("dk2", "fake:rift", device_factory=bus.device, **FAST):
        assert bus.opens == 1
    with pytest.raises(TrackerNotFound):
        open_tracker("dk2", "fake:other", device_factory=bus.device, **FAST)


def test_close_stops_the_thread_and_ends_iteration_promptly():
    bus = FakeRiftBus("dk1")
    src = open_tracker("dk1", device_factory=bus.device, **{**FAST, "read_timeout_s": 0.1})
    done = threading.Event()

    def consume():
        for _ in src:
            pass
        done.set()

    consumer = threading.Thread(target=consume)
    consumer.start()
    time.sleep(0.02)
    t0 = time.monotonic()
    src.close()
    consumer.join(timeout=2.0)
    assert done.is_set()
    assert not src._thread.is_alive()
    assert time.monotonic() - t0 < 1.5  # a few 0.1 s read timeouts at most, even on a busy machine
    assert bus.closes == 1
    src.close()  # idempotent


def test_bad_and_lossy_reports_are_counted_not_fatal(take):
    bus = FakeRiftBus("dk1")
    good = _reports("dk1", 3)
    lossy = encode_dk1([_raw(9)] * 3, count=6, timestamp=8)  # 3 samples overflowed
    bus.push(b"\x05" + bytes(61), *good, lossy, period_s=0.001)
    with open_tracker("dk1", device_factory=bus.device, **{**FAST, "anchor_reports": 1}) as src:
        samples = take(src, 6)
        stats = src.stats
        events = src.events()
    assert len(samples) == 6
    assert stats["bad_reports"] == 1 and stats["lost_samples"] == 3
    kinds = [e.kind for e in events]
    assert kinds == ["info", "dropped"]
    assert events[1].count == 3


def test_slow_consumer_overflow_is_one_dropped_event(take):
    bus = FakeRiftBus("dk2")
    bus.push(*_reports("dk2", 20))
    with open_tracker("dk2", device_factory=bus.device, **{**FAST, "anchor_reports": 1, "queue_size": 5}) as src:
        assert _wait_for(lambda: bus.pending() == 0 and src.stats["overflowed"] == 15)
        first = take(src, 5)
        bus.push(*_reports("dk2", 1, start=20))
        last = take(src, 1)
        events = src.events()
    np.testing.assert_allclose([s.gyro for s in first], np.array([_raw(k).gyro for k in range(5)]) * 1e-4)
    np.testing.assert_allclose(last[0].gyro, np.array(_raw(20).gyro) * 1e-4)
    assert [(e.kind, e.count) for e in events] == [("dropped", 15)]


def test_enumerate_trackers(monkeypatch):
    import hid

    table = {(0x2833, 0x0001): [{"path": b"/dev/hidraw3", "vendor_id": 0x2833, "product_id": 1,
                                 "serial_number": "ABC", "product_string": "Tracker DK",
                                 "interface_number": 0}],
             (0x2833, 0x0021): []}
    monkeypatch.setattr(hid, "enumerate", lambda vid=0, pid=0: table[(vid, pid)])
    found = rift.enumerate_trackers()
    assert found == [{"model": "dk1", "path": "/dev/hidraw3", "vendor_id": 0x2833, "product_id": 1,
                      "serial_number": "ABC", "product_string": "Tracker DK", "interface_number": 0}]
