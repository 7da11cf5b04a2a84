"""The wire format: every message round-trips, every header and field check refuses what it must
(table-driven), and a hostile length is refused before any payload is read."""

import math
import struct

import pytest

from warp import protocol as P

VIEW = P.ProjectionView((0.0, 0.0, 0.0, 1.0), (0.0, 1.6, 0.0), (-0.8, 0.8, 0.7, -0.7))
LAYER = P.ProjectionLayer(1, (VIEW, VIEW))
GOOD = [
    P.Hello("app", 0, 0, 0),
    P.Hello("app", P.HELLO_WANTS_DEPTH | P.HELLO_WANTS_QUADS, 64, 32),
    P.WaitFrame(), P.Locate(123456789), P.Acquire(0), P.Release(0, 2),
    P.EndFrame(7, 10**9, (LAYER,)),
    P.EndFrame(7, 10**9, (P.ProjectionLayer(0, (VIEW, VIEW), True), P.QuadLayer(1, (0.0, 0.0, 0.0, 1.0), (0.0, 0.0, -1.0), (0.4, 0.3), 2))),
    P.StatsRequest(), P.Bye(),
    P.Welcome(3, 96, 80, 75, 1, (-0.8, 0.8, 0.7, -0.7) * 2, 3, 3, 0, 0, "m2p-warpd-1-0123456789abcdef-color", "", ""),
    P.FrameTiming(1, 2000, 13333333, 1500, 1), P.Location(5, (0.0, 0.0, 0.0, 1.0), (0.0, 0.0, 0.0), 1),
    P.ImageIndex(0, 2), P.Ok(6), P.Error(1, "length", "bad"), P.Stats('{"refreshes": 1}'),
]


def _roundtrip(msg):
    data = P.encode(msg)
    header = P.check_header(data[: P.HEADER_SIZE])
    return P.decode(header, data[P.HEADER_SIZE:])


@pytest.mark.parametrize("msg", GOOD, ids=lambda m: type(m).__name__)
def test_every_message_round_trips(msg):
    back = _roundtrip(msg)
    assert type(back) is type(msg)
    if isinstance(msg, P.EndFrame):  # float32 on the wire
        assert back.frameId == msg.frameId and back.displayTime == msg.displayTime and len(back.layers) == len(msg.layers)
        assert back.layers[0].views[0].fov == pytest.approx(msg.layers[0].views[0].fov, abs=1e-6)
    elif isinstance(msg, P.Welcome):
        assert back.colorName == msg.colorName and back.width == 96 and back.fov == pytest.approx(msg.fov, abs=1e-6)
    else:
        assert back == msg


def _raw(mtype, payload, *, magic=P.MAGIC, version=P.PROTOCOL_VERSION, length=None):
    return P.HEADER.pack(magic, version, mtype, len(payload) if length is None else length) + payload


@pytest.mark.parametrize("data, field", [
    (_raw(1, b"", magic=b"XXXX"), "magic"),
    (_raw(1, b"", version=2), "version"),
    (_raw(0x55, b""), "type"),
    (_raw(1, b"", length=3), "length"),                       # HELLO is fixed-size
    (_raw(6, b"", length=2**32 - 1), "length"),               # oversized: refused from the header alone
    (_raw(6, b"", length=24 + 128 * 5), "length"),            # more layers than MAX_LAYERS
    (_raw(6, b"", length=24 + 100), "length"),                # not whole layers
    (_raw(2, b"", length=1), "length"),
])
def test_header_checks_refuse_before_reading(data, field):
    with pytest.raises(P.ProtocolError) as e:
        P.check_header(data[: P.HEADER_SIZE], "peer")
    assert e.value.where == f"peer: {field}"


def _end_frame_bytes(**view_changes):
    v = dict(orientation=(0.0, 0.0, 0.0, 1.0), position=(0.0, 0.0, 0.0), fov=(-0.8, 0.8, 0.7, -0.7))
    v.update(view_changes)
    view = P.ProjectionView(**v)
    return P.encode(P.EndFrame(1, 1000, (P.ProjectionLayer(0, (view, view)),)))


def _hello_bytes(flags=0, qw=0, qh=0, name=b"x"):
    return _raw(1, struct.pack(f"<IIII{P.MAX_NAME_BYTES}s", flags, 0, qw, qh, name))


@pytest.mark.parametrize("data, field", [
    (_hello_bytes(flags=8), "HELLO.flags"),
    (_hello_bytes(flags=P.HELLO_WANTS_QUADS, qw=0, qh=10), "HELLO.quadWidth"),
    (_hello_bytes(qw=5), "HELLO.quadWidth"),
    (_hello_bytes(name=b"\xff\xfe"), "HELLO.name"),
    (_hello_bytes(name=b"a\x1bb"), "HELLO.name"),
    (_raw(3, struct.pack("<q", -1)), "LOCATE.time"),
    (_raw(4, struct.pack("<I", 7)), "ACQUIRE.swapchain"),
    (_raw(5, struct.pack("<II", 9, 0)), "RELEASE.swapchain"),
    (_end_frame_bytes(orientation=(0.0, 0.0, 0.0, 2.0)), "END_FRAME.layers[0].views[0].pose.orientation"),
    (_end_frame_bytes(orientation=(math.nan, 0.0, 0.0, 1.0)), "END_FRAME.layers[0].views[0].pose.orientation"),
    (_end_frame_bytes(position=(0.0, 5000.0, 0.0)), "END_FRAME.layers[0].views[0].pose.position"),
    (_end_frame_bytes(fov=(0.8, -0.8, 0.7, -0.7)), "END_FRAME.layers[0].views[0].fov"),
    (_end_frame_bytes(fov=(-2.0, 0.8, 0.7, -0.7)), "END_FRAME.layers[0].views[0].fov"),
])
def test_fields_are_validated(data, field):
    header = P.check_header(data[: P.HEADER_SIZE], "peer")
    with pytest.raises(P.ProtocolError) as e:
        P.decode(header, data[P.HEADER_SIZE:], "peer")
    assert e.value.where == f"peer: {field}"


def test_end_frame_layer_rules():
    data = bytearray(_end_frame_bytes())
    data[P.HEADER_SIZE + 16] = 2  # layerCount says 2, one layer present
    with pytest.raises(P.ProtocolError, match="layerCount"):
        P.decode(P.check_header(bytes(data[:12])), bytes(data[12:]))
    quad = P.QuadLayer(0, (0.0, 0.0, 0.0, 1.0), (0.0, 0.0, -1.0), (0.4, 0.3))
    only_quad = P.encode(P.EndFrame(1, 1000, (quad,)))
    with pytest.raises(P.ProtocolError, match="projection layer"):
        P.decode(P.check_header(only_quad[:12]), only_quad[12:])


def test_a_valid_message_passes_the_same_checks():
    # negative control of the tables above: the unmodified message decodes
    data = _end_frame_bytes()
    assert isinstance(P.decode(P.check_header(data[:12], "peer"), data[12:], "peer"), P.EndFrame)


def test_sizes_table_covers_every_type():
    assert set(P.PAYLOAD_SIZES) == set(P.MessageType)
    for t, (lo, hi) in P.PAYLOAD_SIZES.items():
        assert 0 <= lo <= hi <= max(P.MAX_STATS_BYTES, 24 + P.MAX_LAYERS * P.LAYER_SIZE)


def test_the_documented_sizes_are_the_implemented_ones():
    """docs/warpd-protocol.md is what another language's client is written from: its tables of
    types and payload sizes must be this module's."""
    import re
    from pathlib import Path

    doc = (Path(__file__).resolve().parents[2] / "docs" / "warpd-protocol.md").read_text()
    doc = doc.split("## The stream protocol")[0]           # the client protocol's part
    rows = re.findall(r"^\| (0x[0-9a-f]+|\d+) \| `([A-Z_]+)` \| ([^|]+) \|", doc, re.M)
    seen = {}
    for code, name, size in rows:
        t = P.MessageType[name]
        assert int(code, 0) == int(t), name
        nums = [int(n) for n in re.findall(r"\d+", size)]
        lo, hi = P.PAYLOAD_SIZES[t]
        if name == "END_FRAME":   # "24 + 128 × n, 1 ≤ n ≤ 4"
            assert (24 + 128 * nums[2], 24 + 128 * nums[3]) == (lo, hi) and nums[:2] == [24, 128]
        elif len(nums) == 1:
            assert (nums[0], nums[0]) == (lo, hi), name
        else:
            assert (nums[0], nums[1]) == (lo, hi), name
        seen[name] = True
    assert set(seen) == {t.name for t in P.MessageType}


def test_the_documented_stream_messages_are_the_implemented_ones():
    """The stream protocol's table in docs/warpd-protocol.md (type, name, direction, payload
    bytes) is warp/stream/wire.py's: its codes and its payload bounds."""
    import re
    from pathlib import Path

    from warp.stream import wire

    doc = (Path(__file__).resolve().parents[2] / "docs" / "warpd-protocol.md").read_text()
    part = doc.split("## The stream protocol")[1]
    rows = re.findall(r"^\| (\d+) \| `([A-Z_]+)` \| [^|]+ \| ([^|]+) \|", part, re.M)
    assert {name for _, name, _ in rows} == set(wire.NAMES.values())
    for code, name, size in rows:
        t = getattr(wire.MessageType, name)
        assert int(code) == t, name
        nums = [int(n) for n in re.findall(r"\d+", size.split(":")[0])]
        lo, hi = wire.SIZES[t]
        if name == "FRAME":       # "184 + n, 1 ≤ n ≤ 8 MiB"
            assert (nums[0] + nums[1], nums[0] + (nums[2] << 20)) == (lo, hi)
        elif len(nums) == 1:
            assert (nums[0], nums[0]) == (lo, hi), name
        else:
            assert (nums[0], nums[1]) == (lo, hi), name
