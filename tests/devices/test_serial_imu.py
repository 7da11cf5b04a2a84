"""Serial IMU framings: decoding, resynchronisation, axes, and the source end to end over a
pseudo-terminal pair. Frames are built here by hand from the byte layouts in the issue."""

from __future__ import annotations

import math
import os
import struct
import threading
import time

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from devices.errors import DeviceError
from devices.serial_imu import (
    FrameError,
    HatireParser,
    SerialError,
    SerialPoseSource,
    SerialTimeout,
    TeapotParser,
    decode_hatire,
    decode_teapot,
    hatire_to_openxr,
    open_serial_source,
    teapot_to_openxr,
)
from devices.source import SampleSource

MS = 1_000_000


def teapot(w: int, x: int, y: int, z: int, counter: int) -> bytes:
    """'$', 0x02, qw qx qy qz big-endian int16, 0x00, counter, '\\r\\n'."""
    body = b"".join(v.to_bytes(2, "big", signed=True) for v in (w, x, y, z))
    return b"$\x02" + body + b"\x00" + bytes([counter & 0xFF]) + b"\r\n"


def teapot_q(q_wxyz, counter: int) -> bytes:
    return teapot(*(int(round(c * 16384)) for c in q_wxyz), counter)


def hatire(code: int, yaw: float, roll: float, pitch: float, t=(0.0, 0.0, 0.0)) -> bytes:
    """u16 0xAAAA, u16 code, f32 yaw roll pitch, f32 tx ty tz, u16 0x5555, little-endian."""
    floats = b"".join(struct.pack("<f", v) for v in (yaw, roll, pitch, *t))
    return b"\xaa\xaa" + code.to_bytes(2, "little") + floats + b"\x55\x55"


S = math.sqrt(0.5)


# ------------------------------------------------------------------------------- teapot

@pytest.mark.parametrize("raw, wxyz", [
    ((16384, 0, 0, 0), (1.0, 0.0, 0.0, 0.0)),
    ((-16384, 0, 0, 0), (-1.0, 0.0, 0.0, 0.0)),
    ((0, 16384, 0, 0), (0.0, 1.0, 0.0, 0.0)),
    ((8192, -8192, 8192, -8192), (0.5, -0.5, 0.5, -0.5)),
    ((11585, 0, 0, 11585), (11585 / 16384, 0.0, 0.0, 11585 / 16384)),
])
def test_decode_teapot_values(raw, wxyz):
    frame = decode_teapot(teapot(*raw, counter=200))
    np.testing.assert_allclose(frame.wxyz, wxyz)
    assert frame.counter == 200


@pytest.mark.parametrize("data, message", [
    (teapot(16384, 0, 0, 0, 1)[:13], "length 13"),
    (b"#" + teapot(16384, 0, 0, 0, 1)[1:], "bad framing"),
    (teapot(16384, 0, 0, 0, 1)[:10] + b"\x01" + teapot(16384, 0, 0, 0, 1)[11:], "bad framing"),
    (teapot(16384, 0, 0, 0, 1)[:12] + b"\n\r", "bad framing"),
    (teapot(0, 0, 0, 0, 1), "norm 0.000"),
    (teapot(32767, 32767, 32767, 32767, 1), "norm 4.000"),
])
def test_decode_teapot_rejects(data, message):
    with pytest.raises(FrameError, match=message) as info:
        decode_teapot(data)
    assert isinstance(info.value, DeviceError)


@pytest.mark.parametrize("chip_wxyz, xr_xyzw", [
    ((1, 0, 0, 0), (0, 0, 0, 1)),
    ((S, 0, 0, S), (0, S, 0, S)),     # yaw about chip up (+Z) → about OpenXR up (+Y)
    ((S, S, 0, 0), (S, 0, 0, S)),     # pitch about chip right (+X) → about OpenXR +X
    ((S, 0, S, 0), (0, 0, -S, S)),    # roll about chip forward (+Y) → about OpenXR forward (-Z)
])
def test_teapot_axis_mapping(chip_wxyz, xr_xyzw):
    np.testing.assert_allclose(teapot_to_openxr(chip_wxyz), xr_xyzw, atol=1e-12)


def test_teapot_mapping_is_a_change_of_basis():
    # For any chip rotation R, the OpenXR rotation must be M R M^T with chip→OpenXR axes M.
    M = np.array([[1, 0, 0], [0, 0, 1], [0, -1, 0]], dtype=float)
    rng = np.random.default_rng(3)
    for q in Rotation.random(20, random_state=rng).as_quat():
        x, y, z, w = q
        got = Rotation.from_quat(teapot_to_openxr((w, x, y, z))).as_matrix()
        np.testing.assert_allclose(got, M @ Rotation.from_quat(q).as_matrix() @ M.T, atol=1e-12)


# ------------------------------------------------------------------------------- hatire

def test_decode_hatire_values():
    frame = decode_hatire(hatire(999, 12.5, -3.25, 45.0, (1.5, -2.0, 30.0)))
    assert (frame.code, frame.yaw_deg, frame.roll_deg, frame.pitch_deg) == (999, 12.5, -3.25, 45.0)
    assert frame.translation == (1.5, -2.0, 30.0) and frame.is_data
    assert not decode_hatire(hatire(2000, 0, 0, 0)).is_data


@pytest.mark.parametrize("data, message", [
    (hatire(1, 0, 0, 0)[:29], "length 29"),
    (b"\xab" + hatire(1, 0, 0, 0)[1:], "bad header"),
    (hatire(1, 0, 0, 0)[:28] + b"\x55\x54", "bad header or trailer"),
    (hatire(1, float("nan"), 0, 0), "non-finite"),
    (hatire(1, 0, 0, 0, (float("inf"), 0, 0)), "non-finite"),
])
def test_decode_hatire_rejects(data, message):
    with pytest.raises(FrameError, match=message):
        decode_hatire(data)


@pytest.mark.parametrize("yaw, roll, pitch, vector, expected", [
    (90, 0, 0, (0, 0, -1), (-1, 0, 0)),    # positive yaw turns the gaze to the left
    (0, 0, 30, (0, 0, -1), (0, 0.5, -math.sqrt(0.75))),  # positive pitch looks up
    (0, 90, 0, (1, 0, 0), (0, 1, 0)),      # positive roll lifts the right ear
    (90, 0, 90, (0, 0, -1), (0, 1, 0)),    # yaw then pitch: still looking straight up
    (90, 0, 90, (1, 0, 0), (0, 0, -1)),    # ... with the right ear now forward
])
def test_hatire_axis_mapping(yaw, roll, pitch, vector, expected):
    q = hatire_to_openxr(decode_hatire(hatire(0, yaw, roll, pitch)))
    np.testing.assert_allclose(Rotation.from_quat(q).apply(vector), expected, atol=1e-6)


# ------------------------------------------------------------------------------- resync

T = [teapot_q((1, 0, 0, 0), k) for k in range(4)]
H = [hatire(k, k, 0, 0) for k in range(4)]


@pytest.mark.parametrize("parser, stream, counters, bad", [
    (TeapotParser, T[0] + T[1], [0, 1], 0),
    (TeapotParser, b"garbage" + T[0] + b"\x00\xff$" + T[1], [0, 1], 0),
    (TeapotParser, T[0][:7] + b"junk" + T[0][7:] + T[1], [1], 1),      # garbage inside a frame
    (TeapotParser, T[0][:9] + T[1] + T[2], [1, 2], 1),                 # truncated frame
    (TeapotParser, b"$\x02$\x02$" + T[3], [3], 2),                     # false headers
    # each spurious header start costs one rejected candidate: "\xaa" + H[1], "\xaa\xaa\x01"
    (HatireParser, H[0] + b"\xaa" + H[1] + b"\xaa\xaa\x01" + H[2], [0, 1, 2], 2),
    (HatireParser, H[0][:15] + b"\x00" + H[0][15:] + H[1], [1], 1),
    (HatireParser, b"\xaa" + H[2], [2], 1),                            # header byte tripled
], ids=["teapot-clean", "teapot-garbage-between", "teapot-garbage-inside", "teapot-truncated",
        "teapot-false-headers", "hatire-stray-header-bytes", "hatire-garbage-inside", "hatire-tripled"])
def test_parser_resynchronises(parser, stream, counters, bad):
    p = parser()
    frames = p.feed(stream)
    key = (lambda f: f.counter) if parser is TeapotParser else (lambda f: f.code)
    assert [key(f) for f in frames] == counters
    assert p.bad_frames == bad


@pytest.mark.parametrize("parser, frames", [(TeapotParser, T), (HatireParser, H)])
def test_parser_byte_at_a_time(parser, frames):
    p = parser()
    got = []
    for b in b"\x00".join(frames):
        got.extend(p.feed(bytes([b])))
    assert len(got) == len(frames)


@settings(max_examples=200, deadline=None)
@given(st.lists(st.binary(max_size=40), max_size=20))
def test_parsers_accept_any_bytes(chunks):
    for parser in (TeapotParser(), HatireParser()):
        for c in chunks:
            parser.feed(c)
        assert parser.frames + parser.bad_frames <= sum(len(c) for c in chunks)


@settings(max_examples=200, deadline=None)
@given(st.binary(min_size=14, max_size=14), st.binary(min_size=30, max_size=30))
def test_decoders_raise_only_frame_error(t, h):
    for decode, data in ((decode_teapot, t), (decode_teapot, b"$\x02" + t[2:]),
                         (decode_hatire, h), (decode_hatire, b"\xaa\xaa" + h[2:28] + b"\x55\x55")):
        try:
            decode(data)
        except FrameError:
            pass


@settings(max_examples=100, deadline=None)
@given(st.lists(st.tuples(st.integers(0, 255), st.binary(max_size=20).filter(lambda g: b"$" not in g)),
                min_size=1, max_size=15))
def test_teapot_frames_survive_garbage_between_them(items):
    stream = b"".join(g + teapot(16384, 0, 0, 0, c) for c, g in items)
    assert [f.counter for f in TeapotParser().feed(stream)] == [c for c, _ in items]


# ------------------------------------------------------------------------------- end to end

def _writer(fd: int, chunks: list[bytes], pause_s: float = 0.002) -> threading.Thread:
    def run():
        for c in chunks:
            os.write(fd, c)
            time.sleep(pause_s)

    t = threading.Thread(target=run, daemon=True)
    t.start()
    return t


def test_teapot_over_pty_with_garbage_and_counter_gaps(pty_pair, take):
    master, name = pty_pair
    angles = np.radians(np.arange(0, 60, 3.0))          # 20 yaw steps about the chip's up axis
    counters = [(250 + k) % 256 for k in range(20)]    # wraps 255 → 0
    frames = [teapot_q((math.cos(a / 2), 0, 0, math.sin(a / 2)), c) for a, c in zip(angles, counters)]
    keep = [k for k in range(20) if k not in (5, 6, 13)]  # frames never sent
    chunks = [b"\xde\xad$" + frames[keep[0]]]
    for k in keep[1:]:
        f = frames[k]
        chunks.append(f[:6] + b"\x13\x37" + f[6:] if k == 9 else f)  # frame 9 damaged in the middle
        chunks.append(b"$\x02noise" if k == 10 else b"")
    with open_serial_source(name, "teapot", timeout_s=2.0) as src:
        assert isinstance(src, SampleSource)
        writer = _writer(master, [c for c in chunks if c])
        got = take(src, len(keep) - 1)
        writer.join()
        stats, events = src.stats, src.events()
    received = [k for k in keep if k != 9]
    assert len(got) == len(received)
    yaw = [Rotation.from_quat(s.orientation).as_euler("YXZ")[0] for s in got]
    np.testing.assert_allclose(yaw, angles[received], atol=2e-4)
    assert all(s.position is None for s in got)
    assert np.all(np.diff([s.t_ns for s in got]) > 0)
    # gaps: 5-6 not sent, 9 damaged and rejected, 13 not sent
    assert [e.count for e in events if e.kind == "dropped"] == [2, 1, 1]
    assert stats["dropped_frames"] == 4 and stats["bad_frames"] >= 2 and stats["frames"] == len(received)


def test_hatire_over_pty_with_garbage_wrap_and_info_frames(pty_pair, take):
    master, name = pty_pair
    codes = [997, 998, 999, 0, 1, 4, 5]                   # wraps 999 → 0, then skips 2 and 3
    frames = [hatire(c, 10.0 * i, 0.0, -5.0, (1.0, 2.0, -50.0)) for i, c in enumerate(codes)]
    chunks = [b"\x55\xaa\x00", frames[0], frames[1][:10], frames[1][10:], hatire(2001, 0, 0, 0),
              b"\xaa\xaa\xaa", *frames[2:]]
    with open_serial_source(name, "hatire", timeout_s=2.0) as src:
        writer = _writer(master, chunks)
        got = take(src, len(codes))
        writer.join()
        stats, events = src.stats, src.events()
    assert len(got) == len(codes)
    q = Rotation.from_quat([s.orientation for s in got])
    expected = Rotation.from_euler("YXZ", [[10.0 * i, -5.0, 0.0] for i in range(len(codes))], degrees=True)
    np.testing.assert_allclose((q * expected.inv()).magnitude(), 0.0, atol=1e-6)
    np.testing.assert_allclose([s.position for s in got], [[0.01, 0.02, -0.5]] * len(codes), rtol=1e-6)
    assert [(e.kind, e.count) for e in events] == [("dropped", 2)]
    assert stats["other_frames"] == 1 and stats["dropped_frames"] == 2


@pytest.mark.parametrize("payload, message", [(b"", "no complete teapot frame"),
                                              (b"\x01\x02\x03" * 50, "150 bytes of garbage")])
def test_silence_or_garbage_times_out(pty_pair, payload, message):
    master, name = pty_pair
    with open_serial_source(name, "teapot", timeout_s=0.2) as src:
        if payload:
            os.write(master, payload)
        t0 = time.monotonic()
        with pytest.raises(SerialTimeout, match=message) as info:
            list(src)
        assert time.monotonic() - t0 < 2.0
    assert "\n" not in info.value.line()


def test_close_from_another_thread_ends_iteration(pty_pair):
    _, name = pty_pair
    src = open_serial_source(name, "hatire", timeout_s=30.0)
    threading.Timer(0.1, src.close).start()
    t0 = time.monotonic()
    assert list(src) == []
    assert time.monotonic() - t0 < 2.0


def test_loop_url(take):
    with open_serial_source("loop://", "teapot", timeout_s=1.0) as src:
        src._port.write(teapot(16384, 0, 0, 0, 7) + teapot(0, 0, 16384, 0, 8))
        got = take(src, 2)
    np.testing.assert_allclose([s.orientation for s in got], [[0, 0, 0, 1], [0, 0, -1, 0]], atol=1e-12)


@pytest.mark.parametrize("url, framing, message", [
    ("/dev/does-not-exist-m2p", "teapot", "cannot open"),
    ("loop://", "nmea", "unknown framing 'nmea'"),
    ("bogus://x", "hatire", "cannot open"),
    # pyserial's loop:// handler raises KeyError while formatting its own message for these
    ("loop://?baudrate=abc", "teapot", "cannot open: pyserial rejects the URL"),
    ("loop://?timeout=abc", "teapot", "cannot open: pyserial rejects the URL"),
])
def test_open_errors_are_one_line(url, framing, message):
    with pytest.raises(SerialError, match=message) as info:
        open_serial_source(url, framing)
    assert "\n" not in info.value.line()


def test_vr_trace_records_a_serial_tracker(pty_pair, tmp_path):
    from devices.cli import main

    master, name = pty_pair
    frames = [teapot_q((math.cos(a / 2), 0, 0, math.sin(a / 2)), k) for k, a in enumerate(np.linspace(0, 1, 40))]
    writer = threading.Timer(0.2, lambda: [os.write(master, f) for f in frames])
    writer.start()
    out = tmp_path / "head.csv"
    try:
        rc = main(["record", f"serial:{name}?framing=teapot", "--out", str(out), "--samples", "20"])
    finally:
        writer.cancel()
    assert rc == 0
    rows = [ln for ln in out.read_text().splitlines() if ln and not ln.startswith("#")]
    assert rows[0].startswith("t_ns,qx,qy,qz,qw")
    assert len(rows) == 1 + 20


class _ScriptedPort:
    """A serial port whose bytes arrive at scripted times on a fake clock: read() hands over the
    next chunk and sets the clock to its arrival; with nothing left it times out, moving the
    clock on by the read timeout. Real time barely passes."""

    def __init__(self, clock, chunks: list[tuple[int, bytes]], read_timeout_ns: int = 50 * MS) -> None:
        self.clock, self.chunks, self.read_timeout_ns = clock, list(chunks), read_timeout_ns
        self.in_waiting = 0

    def read(self, n: int) -> bytes:
        if self.chunks:
            t, data = self.chunks.pop(0)
            self.clock.now = max(self.clock.now, t)
            return data
        self.clock.now += self.read_timeout_ns
        return b""

    def close(self) -> None:
        pass


class _Clock:
    def __init__(self, now: int) -> None:
        self.now = now

    def __call__(self) -> int:
        return self.now


def test_sample_times_and_timeout_on_a_fake_clock():
    """t_ns is the clock's time when the bytes arrived (one more ns for each further frame in the
    same read, so times still increase), and the timeout is judged on that clock too."""
    clock = _Clock(1_000 * MS)
    f = [teapot(16384, 0, 0, 0, k) for k in range(4)]
    arrivals = [1_003 * MS, 1_010 * MS, 1_010 * MS + 7]
    port = _ScriptedPort(clock, [(arrivals[0], f[0]), (arrivals[1], f[1] + f[2][:5]),
                                 (arrivals[2], f[2][5:] + f[3])])
    src = SerialPoseSource("fake://", "teapot", timeout_s=0.3, port=port, clock=clock)
    got = []
    t0 = time.monotonic()
    with pytest.raises(SerialTimeout):
        for s in src:
            got.append(s)
    assert time.monotonic() - t0 < 1.0   # 300 ms of fake silence, no real waiting
    assert [s.t_ns for s in got] == [arrivals[0], arrivals[1], arrivals[2], arrivals[2] + 1]
    # the last frame came at arrivals[2]; the first read past 300 ms of silence raises
    assert clock.now == arrivals[2] + 7 * 50 * MS
