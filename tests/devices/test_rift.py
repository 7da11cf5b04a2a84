"""Rift DK1/DK2 report decoding and sample timing, checked against an independent encoder."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from devices.bitfields import INT21_MAX, INT21_MIN, pack_triple, unpack_triple
from devices.errors import DeviceError
from devices.rift import (
    ReportAssembler,
    ReportError,
    decode_sensor_config,
    decode_sensor_range,
    encode_keep_alive,
    parse_dk1_report,
    parse_dk2_report,
    parse_report,
)

sys.path.insert(0, str(Path(__file__).resolve().parent))
from hid_fake import RawSample, encode_dk1, encode_dk2, pack21  # noqa: E402

EXTREME = RawSample((INT21_MIN, INT21_MAX, -1), (INT21_MAX, 0, INT21_MIN))
NEGATIVE = RawSample((-98_100, -12_345, -1), (-31_416, -2, -1_000_000))
POSITIVE = RawSample((98_100, 12_345, 1), (31_416, 2, 1_000_000))
ZERO = RawSample((0, 0, 0), (0, 0, 0))
MS = 1_000_000


def _expect(sample: RawSample) -> tuple[np.ndarray, np.ndarray]:
    return np.array(sample.accel) * 1e-4, np.array(sample.gyro) * 1e-4


# ------------------------------------------------------------------------------- 21-bit fields

@pytest.mark.parametrize("triple", [
    (0, 0, 0), (1, 1, 1), (-1, -1, -1), (INT21_MIN, INT21_MIN, INT21_MIN),
    (INT21_MAX, INT21_MAX, INT21_MAX), (INT21_MIN, 0, INT21_MAX), (0x55555, -0x55555, 0x2AAAA),
])
def test_unpack_triple_reads_independently_packed_bits(triple):
    assert unpack_triple(pack21(*triple)) == triple
    assert pack_triple(*triple) == pack21(*triple)


@pytest.mark.parametrize("raw, expected", [
    # x = 0x100000 (the sign bit alone) is the most negative value, y and z zero.
    (bytes([0x80, 0x00, 0x00, 0, 0, 0, 0, 0]), (INT21_MIN, 0, 0)),
    # x = all ones = -1; the 5 top bits of byte 2 belong to x, its low 3 bits to y.
    (bytes([0xFF, 0xFF, 0xF8, 0, 0, 0, 0, 0]), (-1, 0, 0)),
    # y = 1: the lowest y bit is bit 6 of byte 5.
    (bytes([0, 0, 0, 0, 0, 0x40, 0, 0]), (0, 1, 0)),
    # z = 1: the lowest z bit is bit 1 of byte 7; bit 0 is unused and ignored.
    (bytes([0, 0, 0, 0, 0, 0, 0, 0x03]), (0, 0, 1)),
    (bytes([0, 0, 0x07, 0xFF, 0xFF, 0xC0, 0, 0]), (0, -1, 0)),
    (bytes([0, 0, 0, 0, 0, 0x3F, 0xFF, 0xFE]), (0, 0, -1)),
])
def test_unpack_triple_bit_positions(raw, expected):
    assert unpack_triple(raw) == expected


def test_pack_triple_rejects_out_of_range():
    with pytest.raises(ValueError):
        pack_triple(INT21_MAX + 1, 0, 0)


# ------------------------------------------------------------------------------- DK1 reports

@pytest.mark.parametrize("count, slots, lost", [
    (0, [], 0), (1, [NEGATIVE], 0), (2, [POSITIVE, EXTREME], 0),
    (3, [EXTREME, NEGATIVE, POSITIVE], 0), (4, [POSITIVE, NEGATIVE, EXTREME], 1),
    (255, [ZERO, EXTREME, NEGATIVE], 252),
])
@pytest.mark.parametrize("length", [62, 64])
def test_dk1_report_fields(count, slots, lost, length):
    data = encode_dk1(slots, count=count, timestamp=0xFFFF, command_id=0xBEEF,
                      temperature=-1234, mag=(-32768, 32767, -5), length=length)
    report = parse_dk1_report(data)
    assert report.sample_count == count
    assert report.timestamp == 0xFFFF
    assert report.last_command_id == 0xBEEF
    assert report.lost_samples == lost
    assert report.temperature_c == pytest.approx(-12.34)
    np.testing.assert_allclose(report.mag, [-3.2768, 3.2767, -0.0005])
    assert len(report.samples) == len(slots)
    for got, raw in zip(report.samples, slots, strict=True):
        accel, gyro = _expect(raw)
        np.testing.assert_allclose(got.accel, accel, rtol=1e-12, atol=0)
        np.testing.assert_allclose(got.gyro, gyro, rtol=1e-12, atol=0)


def test_dk1_extreme_values_in_si_units():
    report = parse_dk1_report(encode_dk1([EXTREME], timestamp=1))
    np.testing.assert_allclose(report.samples[0].accel, [-104.8576, 104.8575, -0.0001])
    np.testing.assert_allclose(report.samples[0].gyro, [104.8575, 0.0, -104.8576])


# ------------------------------------------------------------------------------- DK2 reports

@pytest.mark.parametrize("count, slots, lost", [
    (0, [], 0), (1, [EXTREME], 0), (2, [NEGATIVE, POSITIVE], 0), (3, [EXTREME, ZERO], 1),
])
def test_dk2_report_fields(count, slots, lost):
    data = encode_dk2(slots, count=count, timestamp=0xFFFF_FFFF, running=0xFFFE, command_id=7,
                      temperature=3650, mag=(100, -200, 300))
    report = parse_dk2_report(data)
    assert (report.sample_count, report.timestamp, report.running_sample_count) == (count, 0xFFFF_FFFF, 0xFFFE)
    assert report.last_command_id == 7
    assert report.lost_samples == lost
    assert report.temperature_c == pytest.approx(36.5)
    np.testing.assert_allclose(report.mag, [0.01, -0.02, 0.03])
    assert len(report.samples) == len(slots)
    for got, raw in zip(report.samples, slots, strict=True):
        accel, gyro = _expect(raw)
        np.testing.assert_allclose(got.accel, accel, rtol=1e-12, atol=0)
        np.testing.assert_allclose(got.gyro, gyro, rtol=1e-12, atol=0)


# ------------------------------------------------------------------------------- bad reports

@pytest.mark.parametrize("parse, data, message", [
    (parse_dk1_report, b"", "length 0"),
    (parse_dk1_report, encode_dk1([ZERO], timestamp=0)[:61], "length 61"),
    (parse_dk1_report, encode_dk1([ZERO], timestamp=0) + b"\0", "length 63"),
    (parse_dk1_report, b"\x0b" + bytes(61), "report id 11"),
    (parse_dk1_report, encode_dk2([ZERO], timestamp=0), "report id 11"),
    (parse_dk2_report, encode_dk1([ZERO], timestamp=0), "length 62"),
    (parse_dk2_report, encode_dk1([ZERO], timestamp=0, length=64), "report id 1"),
    (parse_dk2_report, bytes(65), "length 65"),
    (parse_dk2_report, [1, 2, 300], "not a byte string"),
])
def test_bad_reports_raise_report_error(parse, data, message):
    with pytest.raises(ReportError, match=message) as info:
        parse(data)
    assert isinstance(info.value, DeviceError)
    assert "\n" not in info.value.line()


def test_parse_report_dispatches_and_rejects_unknown_model():
    assert parse_report("dk2", encode_dk2([ZERO], timestamp=5)).timestamp == 5
    with pytest.raises(ReportError, match="unknown model"):
        parse_report("cv1", b"")


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=80))
def test_no_byte_string_raises_anything_but_report_error(data):
    for parse in (parse_dk1_report, parse_dk2_report):
        try:
            parse(data)
        except ReportError:
            pass


@settings(max_examples=200, deadline=None)
@given(st.lists(st.one_of(st.binary(max_size=70),                                      # anything
                          st.binary(min_size=61, max_size=63).map(lambda p: b"\x01" + p),  # DK1-shaped
                          st.binary(min_size=63, max_size=63).map(lambda p: b"\x0b" + p)),  # DK2-shaped
                max_size=10),
       st.sampled_from(["dk1", "dk2"]))
def test_assembler_raises_only_report_error(reports, model):
    """Whatever arrives, only ReportError escapes, and the samples that come out have integer
    times that increase strictly across all reports (what the assembler promises)."""
    asm = ReportAssembler(model, anchor_reports=2)
    host = 0
    times: list[int] = []
    for r in reports:
        host += MS
        try:
            samples, lost = asm.feed(r, host)
        except ReportError:
            continue
        assert lost >= 0
        times += [s.t_ns for s in samples]
    assert all(isinstance(t, int) for t in times)
    assert all(b > a for a, b in zip(times, times[1:])), times


def _reencode(report, data: bytes) -> bytes:
    """The decoded report written back by the independent encoder in hid_fake."""
    raw = [RawSample(tuple(round(v / 1e-4) for v in s.accel), tuple(round(v / 1e-4) for v in s.gyro))
           for s in report.samples]
    mag = tuple(round(v / 1e-4) for v in report.mag)
    temperature = round(report.temperature_c / 0.01)
    if report.model == "dk1":
        return encode_dk1(raw, timestamp=report.timestamp, count=report.sample_count,
                          command_id=report.last_command_id, temperature=temperature, mag=mag,
                          length=len(data))
    return encode_dk2(raw, timestamp=report.timestamp, count=report.sample_count,
                      running=report.running_sample_count, command_id=report.last_command_id,
                      temperature=temperature, mag=mag)


def _meaningful(model: str, data: bytes, filled: int) -> bytes:
    """The bytes a decode must account for: header, the filled slots (each 8-byte triple's last
    bit is unused and cleared) and the magnetometer; empty slots and padding are ignored."""
    head, first, mag_at = (8, 8, 56) if model == "dk1" else (12, 12, 44)
    out = bytearray(data[:head])
    for i in range(2 * filled):
        triple = bytearray(data[first + 8 * i: first + 8 * i + 8])
        triple[7] &= 0xFE
        out += triple
    return bytes(out + data[mag_at: mag_at + 6])


@settings(max_examples=300, deadline=None)
@given(st.binary(min_size=61, max_size=63), st.sampled_from([1, 11]))
def test_any_payload_decodes_to_what_the_independent_encoder_writes_back(payload, report_id):
    """Nothing but ReportError escapes, and whatever decodes re-encodes (hid_fake's encoder,
    which shares no code with the decoder) to the same header, sample and magnetometer bytes:
    a wrong offset, bit order, sign extension or scale would break it."""
    data = bytes([report_id]) + payload
    for model, parse in (("dk1", parse_dk1_report), ("dk2", parse_dk2_report)):
        try:
            report = parse(data)
        except ReportError:
            continue
        filled = len(report.samples)
        assert filled == min(report.sample_count, 3 if model == "dk1" else 2)
        assert _meaningful(model, _reencode(report, data), filled) == _meaningful(model, data, filled)


def test_reencoding_check_can_fail():
    """Negative control: a decode that read one slot byte off would not re-encode to the payload."""
    data = encode_dk1([POSITIVE, NEGATIVE, EXTREME], timestamp=1234, temperature=-150, mag=(1, -2, 3))
    report = parse_dk1_report(data)
    assert _meaningful("dk1", _reencode(report, data), 3) == _meaningful("dk1", data, 3)
    shifted = parse_dk1_report(data[:8] + data[9:] + b"\0")
    assert _meaningful("dk1", _reencode(shifted, data), 3) != _meaningful("dk1", data, 3)


# ------------------------------------------------------------------------------- feature reports

@pytest.mark.parametrize("model, expected", [
    ("dk1", bytes([8, 0, 0]) + (10_000).to_bytes(2, "little")),
    ("dk2", bytes([17, 0, 0, 11]) + (10_000).to_bytes(2, "little")),
])
def test_keep_alive_bytes(model, expected):
    assert encode_keep_alive(model, 10_000) == expected


def test_sensor_config_and_range_decoding():
    config = decode_sensor_config([2, 0x34, 0x12, 0x4C, 3, 0xE8, 0x03])
    assert (config.command_id, config.flags, config.packet_interval, config.tail) == (0x1234, 0x4C, 3, b"\xe8\x03")
    rng = decode_sensor_range([4, 0, 0, 4, 0xD0, 0x07, 0xC4, 0x09])
    assert (rng.accel_g, rng.gyro_dps, rng.mag_mgauss) == (4, 2000, 2500)
    with pytest.raises(ReportError):
        decode_sensor_config([3, 0, 0, 0, 0])
    with pytest.raises(ReportError):
        decode_sensor_range([])


# ------------------------------------------------------------------------------- timing


def _feed_all(asm, reports, hosts):
    out, lost = [], 0
    for r, h in zip(reports, hosts, strict=True):
        s, n = asm.feed(r, h)
        out.extend(s)
        lost += n
    return out, lost


def test_dk1_timestamp_wrap_keeps_1ms_spacing():
    # 16-bit ms counter from 65533 across the wrap, one sample per report.
    stamps = [(65533 + i) % 65536 for i in range(8)]
    reports = [encode_dk1([POSITIVE], timestamp=t) for t in stamps]
    hosts = [10**12 + i * MS + 200_000 for i in range(8)]
    samples, lost = _feed_all(ReportAssembler("dk1", anchor_reports=1), reports, hosts)
    assert lost == 0
    assert np.diff([s.t_ns for s in samples]).tolist() == [MS] * 7
    assert samples[0].t_ns == hosts[0]
    assert [s.host_ns for s in samples] == hosts


def test_dk1_wrap_after_long_silence_counts_the_wraps_the_host_saw():
    asm = ReportAssembler("dk1", anchor_reports=1)
    first, _ = asm.feed(encode_dk1([ZERO], timestamp=100), 0)
    # 65.536 s + 5 ms later the counter reads 105 again: one full wrap passed.
    later, _ = asm.feed(encode_dk1([ZERO], timestamp=105), 65_541 * MS)
    assert later[0].t_ns - first[0].t_ns == 65_541 * MS


@pytest.mark.parametrize("model, encode, tick", [("dk1", encode_dk1, 1), ("dk2", encode_dk2, 1000)])
def test_slots_are_1ms_apart_and_end_at_the_timestamp(model, encode, tick):
    slots = [NEGATIVE, POSITIVE] if model == "dk2" else [NEGATIVE, POSITIVE, EXTREME]
    n = len(slots)
    reports = [encode(slots, timestamp=(1000 + k * n) * tick) for k in range(4)]
    hosts = [5 * 10**9 + k * n * MS for k in range(4)]
    samples, lost = _feed_all(ReportAssembler(model, anchor_reports=1), reports, hosts)
    assert lost == 0
    t = np.array([s.t_ns for s in samples])
    np.testing.assert_array_equal(np.diff(t), np.full(len(t) - 1, MS))
    assert t[n - 1] == hosts[0]  # the newest slot carries the report's timestamp
    accel = np.array([s.accel for s in samples[:n]])
    np.testing.assert_allclose(accel, np.array([r.accel for r in slots]) * 1e-4)


def test_dk2_timestamp_wrap_32bit_us():
    stamps = [(2**32 - 2000 + 1000 * i) % 2**32 for i in range(4)]
    samples, _ = _feed_all(ReportAssembler("dk2", anchor_reports=1),
                           [encode_dk2([ZERO], timestamp=t) for t in stamps], [i * MS for i in range(4)])
    assert np.diff([s.t_ns for s in samples]).tolist() == [MS] * 3


@pytest.mark.parametrize("model, encode, tick, slots", [
    ("dk1", encode_dk1, 1, 3), ("dk2", encode_dk2, 1000, 2),
])
def test_lost_samples_from_overflow_and_timestamp_gaps(model, encode, tick, slots):
    asm = ReportAssembler(model, anchor_reports=1)
    _, lost0 = asm.feed(encode([ZERO], timestamp=10 * tick), 0)
    # count 7 in one report: 7 - slots never reached the host.
    _, lost1 = asm.feed(encode([ZERO] * slots, count=7, timestamp=17 * tick), 7 * MS)
    # next report claims 1 new sample, but 5 ms passed: 4 reports went missing.
    _, lost2 = asm.feed(encode([ZERO], timestamp=22 * tick), 12 * MS)
    assert (lost0, lost1, lost2) == (0, 7 - slots, 4)


def test_anchor_is_fastest_report_and_latency_stats_are_exact():
    # Device sample k at k ms; host receives it 3 ms + jitter later, on a host epoch of 7 s.
    jitter_us = [400, 0, 250, 900, 100, 50, 600, 0, 300, 800]
    reports = [encode_dk1([ZERO], timestamp=k) for k in range(10)]
    hosts = [7 * 10**9 + k * MS + 3 * MS + j * 1000 for k, j in enumerate(jitter_us)]
    asm = ReportAssembler("dk1", anchor_reports=4)
    samples, _ = _feed_all(asm, reports, hosts)
    assert len(samples) == 10  # the four held back during anchoring come out too
    assert samples[0].t_ns == 7 * 10**9 + 3 * MS  # anchor = min over the first 4 reports
    stats = asm.latency_stats()
    assert stats.count == 10
    assert (stats.min_ns, stats.max_ns) == (0, 900_000)
    assert stats.p50_ns == int(np.percentile(np.array(jitter_us) * 1000, 50))
    assert stats.mean_ns == pytest.approx(np.mean(jitter_us) * 1000)


def test_device_clock_restart_reanchors_and_time_keeps_increasing():
    asm = ReportAssembler("dk1", anchor_reports=1)
    a, _ = asm.feed(encode_dk1([ZERO], timestamp=30_000), 10**9)
    b, _ = asm.feed(encode_dk1([ZERO], timestamp=30_001), 10**9 + MS)
    # Firmware restart: counter back to 3 while the host clock moved 2 ms.
    c, _ = asm.feed(encode_dk1([ZERO], timestamp=3), 10**9 + 3 * MS)
    d, _ = asm.feed(encode_dk1([ZERO], timestamp=4), 10**9 + 4 * MS)
    t = [x[0].t_ns for x in (a, b, c, d)]
    assert t == [10**9, 10**9 + MS, 10**9 + 3 * MS, 10**9 + 4 * MS]


def test_dk1_magnetometer_axes_and_units():
    # DK1 firmware sends the HMD-frame field as (x, z, y); IMUSample.mag is µT in (x, y, z).
    asm = ReportAssembler("dk1", anchor_reports=1)
    s, _ = asm.feed(encode_dk1([ZERO], timestamp=1, mag=(1000, 2000, -3000)), 0)
    np.testing.assert_allclose(s[0].mag, [10.0, -30.0, 20.0])
    asm2 = ReportAssembler("dk2", anchor_reports=1)
    s2, _ = asm2.feed(encode_dk2([ZERO], timestamp=1, mag=(1000, 2000, -3000)), 0)
    np.testing.assert_allclose(s2[0].mag, [10.0, 20.0, -30.0])
