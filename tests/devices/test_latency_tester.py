"""The Oculus Latency Tester: report codec against the fake's independent encoder, fuzzed junk,
LibOVR's procedure on a fake clock (exact feature-report sequence, warm-ups, averaging, round
trip), and the hidapi path through an object with hidapi's device methods."""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from devices.latency_tester import (
    BLACK,
    WHITE,
    Button,
    ColorDetected,
    Configuration,
    DisplayReport,
    LatencyProcedure,
    ReportError,
    Samples,
    StartTest,
    TestStarted as Started,
    TesterNotFound as NotFound,
    Timing,
    decode_feature,
    decode_input,
    encode_calibrate,
    encode_configuration,
    encode_display,
    encode_start_test,
    open_tester,
)
from devices.latency_tester.protocol import Calibrate
from devices.errors import DeviceError

sys.path.insert(0, str(Path(__file__).resolve().parent))
from tester_fake import (FakeTesterBus, parse_feature, report_button, report_color_detected,  # noqa: E402
                         report_samples, report_test_started)

MS = 1_000_000
rgb = st.tuples(st.integers(0, 255), st.integers(0, 255), st.integers(0, 255))
u16 = st.integers(0, 0xFFFF)


# -- protocol ---------------------------------------------------------------------------------

@given(u16, u16, u16, rgb, rgb)
def test_color_detected_decodes_the_fakes_bytes(cid, tick, elapsed, value, target):
    r = decode_input(report_color_detected(cid, tick, elapsed, value, target))
    assert r == ColorDetected(cid, tick, elapsed, value, target)


@given(u16, u16, rgb)
def test_started_and_button_decode(cid, tick, target):
    assert decode_input(report_test_started(cid, tick, target)) == Started(cid, tick, target)
    assert decode_input(report_button(cid, tick)) == Button(cid, tick)


@given(u16, st.lists(rgb, max_size=20))
def test_samples_decode(tick, samples):
    r = decode_input(report_samples(tick, samples))
    assert r == Samples(tick, tuple(samples))


@given(st.booleans(), rgb, rgb, u16, rgb, st.integers(0, 2), st.integers(0, 0xFFFFFFFF))
def test_feature_reports_read_by_the_fake_and_round_trip(samples, threshold, cal, cid, target, mode, value):
    cases = [(encode_configuration(Configuration(samples, threshold)), ("config", {"send_samples": int(samples), "threshold": threshold}),
              Configuration(samples, threshold)),
             (encode_calibrate(Calibrate(cal)), ("calibrate", {"color": cal}), Calibrate(cal)),
             (encode_start_test(StartTest(cid, target)), ("start", {"command_id": cid, "target": target}), StartTest(cid, target)),
             (encode_display(DisplayReport(mode, value)), ("display", {"mode": mode, "value": value}), DisplayReport(mode, value))]
    for data, fake_reading, fields in cases:
        assert parse_feature(data) == fake_reading
        assert decode_feature(data) == fields


def test_firmware_sizes_and_byte_order():
    # feature_report_size {5: 5, 7: 4, 8: 6, 9: 6}; little-endian command id
    assert encode_start_test(StartTest(0x0102, (1, 2, 3))) == bytes([8, 0x02, 0x01, 1, 2, 3])
    assert encode_display(DisplayReport(2, 0x40400040)) == bytes([9, 2, 0x40, 0x00, 0x40, 0x40])
    assert len(encode_configuration(Configuration(False, (128, 255, 255)))) == 5
    assert len(encode_calibrate(Calibrate(WHITE))) == 4


@settings(max_examples=400)
@given(st.binary(max_size=70))
def test_junk_is_a_report_error_or_a_report(data):
    try:
        r = decode_input(data)
    except ReportError as err:
        assert err.line().startswith("latency tester: ")
        return
    assert data[0] in (1, 2, 3, 4)
    if isinstance(r, Samples):
        assert len(r.samples) <= 20


def test_junk_examples():
    for bad in (b"", b"\x09" + bytes(12), b"\x02" + bytes(11), b"\x01\x15" + bytes(62), b"\x03\x01"):
        with pytest.raises(ReportError):
            decode_input(bad)
    with pytest.raises(ReportError):
        decode_feature(bytes([6, 0, 0, 1]))      # DFU: never used
    with pytest.raises(ReportError):
        encode_calibrate(Calibrate((256, 0, 0)))


# -- the procedure on a fake clock ------------------------------------------------------------

class Script:
    """Drives a LatencyProcedure like a 100 Hz loop, answering each start-test after fixed delays."""

    def __init__(self, rtt_ns=(2 * MS,), elapsed=lambda m: 20, timing=Timing(), seed=3, answer=True):
        self.p = LatencyProcedure(np.random.default_rng(seed), timing)
        self.sent: list[tuple[int, bytes]] = []
        self.rtt, self.elapsed, self.answer = rtt_ns, elapsed, answer
        self.now = 10_000 * MS
        self.flips: list[tuple[int, tuple]] = []

    def run(self, limit_s=20.0):
        self.sent += [(self.now, r) for r in self.p.attach(self.now)]
        self.p.begin(self.now)
        pending = []
        n = 0
        end = self.now + int(limit_s * 1e9)
        while self.now < end and self.p.running:
            for t, rep in [x for x in pending if x[0] <= self.now]:
                pending.remove((t, rep))
                self.sent += [(self.now, r) for r in self.p.feed(rep, t)]
            out = self.p.step(self.now)
            self.sent += [(self.now, r) for r in out]
            if self.p.flipped is not None:
                m = self.p.flipped
                self.flips.append((self.now, m.target))
                if self.answer:
                    rtt = self.rtt[n % len(self.rtt)]
                    n += 1
                    pending.append((self.now + rtt, Started(m.command_id, 0, m.target)))
                    pending.append((self.now + rtt + 30 * MS, ColorDetected(m.command_id, 0, self.elapsed(m), m.target, m.target)))
            self.now += 10 * MS
        return self.p


def test_feature_report_sequence_is_libovrs():
    s = Script()
    p = s.run()
    assert p.state == "done" and p.error is None
    kinds = [parse_feature(r) for _, r in s.sent]
    assert kinds[0] == ("config", {"send_samples": 0, "threshold": (128, 255, 255)})
    assert kinds[1] == ("display", {"mode": 2, "value": 0x40400040})
    assert kinds[2] == ("calibrate", {"color": (0, 0, 0)})
    assert kinds[3] == ("calibrate", {"color": (255, 255, 255)})
    # calibration waits 160 ms settle + 160 ms after each calibrate (at 10 ms steps)
    t0 = s.sent[0][0]
    assert s.sent[2][0] - t0 == 160 * MS and s.sent[3][0] - s.sent[2][0] == 320 * MS
    rest = kinds[4:]
    starts = [k for k in rest if k[0] == "start"]
    assert len(starts) == 24                          # 4 warm-ups + 10 + 10
    assert [k[1]["target"] for k in starts] == [WHITE, BLACK] * 12
    assert [k[1]["command_id"] for k in starts] == list(range(1, 25))
    # each start is followed by the "measuring" display, each answer but the last by the idle one
    for i, k in enumerate(rest[:-1]):
        if k[0] == "start":
            assert rest[i + 1] == ("display", {"mode": 2, "value": 0x40090040})
    assert rest[-1] == ("display", {"mode": 1, "value": int(p.result.latency_ms)})
    assert not [k for k in kinds if k[0] == "dfu"]


def test_settles_are_randomised_within_libovrs_range():
    s = Script()
    s.run()
    # flip k+1 is sent after answer k (flip + rtt + 30 ms) plus 80..159 ms of settle, at 10 ms steps
    gaps = np.diff([t for t, _ in s.flips]) / MS
    assert gaps.min() >= 2 + 30 + 80 and gaps.max() <= 2 + 30 + 160 + 10
    assert len(set(gaps.tolist())) > 3
    s2 = Script(seed=3)
    s2.run()
    assert [t for t, _ in s2.flips] == [t for t, _ in s.flips]      # same seed, same run


def test_warmups_discarded_and_averaging_exact():
    # warm-ups answer 999 ms; then black-to-white 20 + k, white-to-black 40 + k
    counter = {"n": 0}

    def elapsed(m):
        counter["n"] += 1
        if counter["n"] <= 4:
            return 999
        return (20 if m.target == WHITE else 40) + counter["n"] % 3

    s = Script(rtt_ns=(1 * MS, 3 * MS), elapsed=elapsed)
    p = s.run()
    r = p.result
    counted = [m for m in p.measurements if m.counted]
    assert len(counted) == 20 and all(not m.counted for m in p.measurements[:4])
    up = [m.elapsed_ms for m in counted if m.target == WHITE]
    down = [m.elapsed_ms for m in counted if m.target == BLACK]
    assert 999 not in up + down
    rtt = np.mean([m.round_trip_ns for m in counted]) / 1e6
    assert rtt == pytest.approx(2.0)
    assert r.latency_ms == pytest.approx(0.5 * (np.mean(up) + np.mean(down)) + 2.0, abs=1e-4)
    assert r.black_to_white_ms["count"] == r.white_to_black_ms["count"] == 10
    # negative control: without the round trip, or with the warm-ups, the figure is not this one
    assert abs(r.latency_ms - 0.5 * (np.mean(up) + np.mean(down))) > 1.5
    every = [m.elapsed_ms for m in p.measurements]
    assert abs(r.latency_ms - (np.mean(every) + 2.0)) > 50


def test_a_tester_that_never_answers_is_one_error():
    s = Script(answer=False)
    p = s.run()
    assert p.state == "failed" and p.result is None
    assert p.error == ("no 'test started' answer within 1000 ms, 3 times in a row: is the tester on the patch "
                       "and plugged in?")
    assert len(s.flips) == 3 and p.color is None


def test_stale_answers_are_ignored():
    p = LatencyProcedure(np.random.default_rng(1), Timing(settle_pre_calibration_ns=0, settle_post_calibration_ns=0,
                                                          settle_post_measurement_ns=0, settle_random_ns=0))
    p.begin(0)
    t = 0
    while p.flipped is None:
        p.step(t)
        t += MS
    m = p.flipped
    p.feed(Started(m.command_id + 7, 0, m.target), t)
    assert p.state == "wait_started" and p.stale == 1
    p.feed(Started(m.command_id, 0, m.target), t + MS)
    assert p.state == "wait_detected" and m.round_trip_ns == t + MS - m.start_ns


def test_button_starts_a_test():
    p = LatencyProcedure(np.random.default_rng(1))
    assert not p.running
    p.feed(Button(1, 5), 0)
    assert p.running and p.color == BLACK


# -- the hidapi path -------------------------------------------------------------------------

def _wait(cond, timeout_s=3.0):
    end = time.monotonic() + timeout_s
    while time.monotonic() < end and not cond():
        time.sleep(0.002)
    return cond()


def test_hidapi_path_sends_in_order_and_reads_with_arrival_times():
    bus = FakeTesterBus(lambda t: 1.0)
    with open_tester("hid", device_factory=bus.device) as dev:
        t0 = time.monotonic_ns()
        for r in (encode_configuration(Configuration(False, (128, 255, 255))), encode_calibrate(Calibrate(WHITE)),
                  encode_start_test(StartTest(5, WHITE))):
            dev.send(r)
        got = []
        assert _wait(lambda: got.extend(dev.take()) or len(got) >= 2)
        assert [parse_feature(d)[0] for _, d in bus.features] == ["config", "calibrate", "start"]
        (ta, started), (tb, detected) = got[:2]
        assert isinstance(started, Started) and started.command_id == 5
        assert isinstance(detected, ColorDetected) and detected.elapsed_ms == 1 and detected.target == WHITE
        assert t0 < ta <= tb
        assert ta - bus.features[2][0] >= bus.out_ns + bus.in_ns
        assert dev.failure is None and dev.stats["features_sent"] == 3


def test_hidapi_path_by_path_and_not_found():
    bus = FakeTesterBus()
    with open_tester("hid:fake:tester", device_factory=bus.device):
        assert bus.opens == 1
    bus.unplug()
    with pytest.raises(NotFound) as err:
        open_tester("hid", device_factory=bus.device)
    assert err.value.line().startswith("latency tester: cannot open (vendor 0x2833 product 0x0101)")
    with pytest.raises(DeviceError):
        open_tester("usb", device_factory=bus.device)


def test_hidapi_junk_counted_and_unplug_is_a_failure():
    bus = FakeTesterBus()
    with open_tester("hid", device_factory=bus.device) as dev:
        bus.push(b"\x07\x01")
        bus.push(report_button(1, 2))
        got = []
        assert _wait(lambda: got.extend(dev.take()) or len(got) >= 1)
        assert isinstance(got[0][1], Button)
        assert dev.stats["bad_reports"] == 1 and "unknown input report id 7" in dev.stats["first_bad_report"]
        bus.unplug()
        assert _wait(lambda: dev.failure is not None)
        assert dev.failure.startswith("unplugged or unreadable")
