"""warp.stream.wire and warp.stream.channel: every length and field checked before it is read,
over a real socket pair; deadlines with a fake clock."""

import socket
import struct

import pytest

from warp.stream import wire as W
from warp.stream.channel import Channel

POSE = W.PoseMessage(7, 1_000, 2_000, 3_000, (0.0, 0.0, 0.0, 1.0), (0.1, 1.6, -0.2), W.FLAG_WANT_KEYFRAME)


def _frame(**kw):
    base = dict(frame_id=3, pose_id=7, sampled_client=1_000, sent_client=2_000, target_client=3_000,
                orientation=(0.0, 0.0, 0.0, 1.0), position=(0.0, 0.0, 0.0), fov=(-0.75, 0.75, 0.875, -0.875),
                pose_received=10, render_start=11, render_end=12, encode_start=13, encode_end=14, sent=15,
                width=64, height=72, flags=W.FLAG_KEYFRAME, data=b"\x00\x00\x01\x65abc")
    base.update(kw)
    return W.FrameMessage(**base)


def _split(msg: bytes):
    mtype, length = W.check_header(msg[:12], {W.MessageType.POSE, W.MessageType.FRAME}, "peer")
    assert length == len(msg) - 12
    return W.parse(mtype, msg[12:], "peer")


def test_round_trips():
    assert _split(W.pack_pose(POSE)) == POSE
    f = _frame()
    assert _split(W.pack_frame(f)) == f


@pytest.mark.parametrize("header, field", [
    (b"XXXX" + struct.pack("<HHI", 1, 16, 96), "magic"),
    (W.MAGIC + struct.pack("<HHI", 2, 16, 96), "version"),
    (W.MAGIC + struct.pack("<HHI", 1, 99, 0), "type"),
    (W.MAGIC + struct.pack("<HHI", 1, 32, 0), "type"),                      # FRAME not allowed before auth
    (W.MAGIC + struct.pack("<HHI", 1, 1, 0xFFFFFFFF), "length"),           # oversized challenge
    (W.MAGIC + struct.pack("<HHI", 1, 1, 31), "length"),
    (W.MAGIC + struct.pack("<HH", 1, 1), "header"),                        # truncated
])
def test_bad_headers_are_refused_naming_the_field(header, field):
    with pytest.raises(W.StreamError) as e:
        W.check_header(header, {W.MessageType.CHALLENGE}, "peer 1.2.3.4:5")
    assert e.value.where == f"peer 1.2.3.4:5: {field}"
    # control: a good header of the same type passes
    assert W.check_header(W.MAGIC + struct.pack("<HHI", 1, 1, 32), {W.MessageType.CHALLENGE}, "p") == (1, 32)


def test_frame_length_bound_and_fields():
    allowed = {W.MessageType.FRAME}
    with pytest.raises(W.StreamError, match="length"):
        W.check_header(W.MAGIC + struct.pack("<HHI", 1, 32, 184 + W.MAX_FRAME_BYTES + 1), allowed, "p")
    raw = W.pack_frame(_frame())[12:]
    bad = {
        "data_length": raw[:180] + struct.pack("<I", 99) + raw[184:],
        "orientation": W.pack_frame(_frame(orientation=(0.0, 0.0, 0.0, 2.0)))[12:],
        "fov": W.pack_frame(_frame(fov=(0.8, -0.8, 0.9, -0.9)))[12:],
        "times": W.pack_frame(_frame(render_start=100))[12:],
        "size": W.pack_frame(_frame(width=0))[12:],
        "flags": W.pack_frame(_frame(flags=6))[12:],
    }
    for field, payload in bad.items():
        with pytest.raises(W.StreamError) as e:
            W.parse(W.MessageType.FRAME, payload, "p")
        assert field in e.value.where, (field, e.value.where)
    with pytest.raises(W.StreamError, match="POSE"):
        W.parse(W.MessageType.POSE, W.pack_pose(W.PoseMessage(1, -5, 0, 0, (0, 0, 0, 1), (0, 0, 0)))[12:], "p")


def _pair(now=lambda: 0):
    a, b = socket.socketpair()
    return a, Channel(b, "peer", message_timeout_ns=1_000)


def test_channel_reads_nothing_past_a_refused_header():
    a, ch = _pair()
    try:
        a.sendall(W.MAGIC + struct.pack("<HHI", 1, 1, 1 << 30) + b"rest of the stream")
        with pytest.raises(W.StreamError, match="length"):
            ch.read({W.MessageType.CHALLENGE}, 0)
        assert ch.bytes_in == 12                         # the header, not one byte more
        assert ch.sock.recv(100) == b"rest of the stream"
    finally:
        a.close()
        ch.close()


def test_channel_truncated_message_and_slow_loris_deadline():
    a, ch = _pair()
    try:
        a.sendall(W.pack_pose(POSE)[:40])               # half a POSE, then nothing
        ch.read({W.MessageType.POSE}, now_ns=100)
        ch.check_deadline(1_100)                        # within its 1 µs (fake clock): fine
        with pytest.raises(W.StreamError, match="incomplete after"):
            ch.check_deadline(1_101)
        a.close()
        with pytest.raises(W.StreamError, match="truncated"):
            ch.read({W.MessageType.POSE}, 1_200)
    finally:
        ch.close()


def test_channel_whole_messages_in_pieces():
    a, ch = _pair()
    try:
        data = W.pack_pose(POSE) * 2
        got = []
        for i in range(0, len(data), 7):                # byte dribble: assembled, never over-read
            a.sendall(data[i:i + 7])
            while (m := ch.read({W.MessageType.POSE}, 0)) is not None:
                got.append(m)
        assert got == [(W.MessageType.POSE, POSE)] * 2
        assert not ch.partial
        ch.check_deadline(10 ** 12)                     # nothing begun: no deadline
    finally:
        a.close()
        ch.close()
