"""warpd stream-server over real loopback TCP: frames only to a peer that proves the key; each
hostile peer dropped with one line while the server goes on serving the good one."""

import sys
import time
from pathlib import Path

import numpy as np
import pytest

from devices.pose import Pose
from warp.codec import psnr_db
from warp.stream import wire as W
from warp.stream.auth import ClientHandshake
from warp.stream.source import NetworkSource

sys.path.insert(0, str(Path(__file__).resolve().parent))
from stream_helpers import SIZE, ServerThread, raw, read_message  # noqa: E402

KEY = b"s" * 32


@pytest.fixture(scope="module")
def server():
    s = ServerThread(KEY, auth_timeout_ns=300_000_000, message_timeout_ns=300_000_000).start()
    yield s
    s.close()


def _first_frame(src: NetworkSource, pose: Pose, timeout_s: float = 30.0):
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        src.offer_pose(time.monotonic_ns(), time.monotonic_ns(), pose)
        f = src.newest()
        if f is not None:
            return f
        time.sleep(0.01)
    return None


def _yaw(deg):
    import math
    return Pose((0.0, math.sin(math.radians(deg) / 2), 0.0, math.cos(math.radians(deg) / 2)), (0.0, 0.0, 0.0))


def test_a_peer_with_the_key_gets_the_scene_rendered_at_its_pose(server, ctx):
    from warp.daemon import load_display
    from warp.eye import eye_pose
    from warp.scene import Scene

    src = NetworkSource("127.0.0.1", server.port, KEY, (64, 72), reconnect_s=0.05).start()
    try:
        f = _first_frame(src, _yaw(10))
    finally:
        src.stop()
    assert f is not None, src.counters
    assert f.image.shape == (72, 128, 4)
    m = f.msg
    assert m.pose_received <= m.render_start <= m.render_end <= m.encode_start <= m.encode_end <= m.sent
    assert f.received_ns >= m.sent_client and f.decode_end_ns >= f.decode_start_ns >= f.received_ns
    # independent truth: the scene rendered here at the same eye pose, through the same fov
    spec = load_display("dk2", SIZE).spec
    scene = Scene(ctx)
    try:
        truth = scene.render(eye_pose(_yaw(10), 0), spec.fov, 64, 72, depth=False).color
        wrong = scene.render(eye_pose(_yaw(0), 0), spec.fov, 64, 72, depth=False).color
    finally:
        scene.release()
    left = f.image[:, :64]
    assert psnr_db(left, truth) > 28
    assert psnr_db(left, wrong) < psnr_db(left, truth) - 5      # negative control: another pose


def test_wrong_key_gets_no_frame(server):
    start = len(server.lines)
    lines = []
    src = NetworkSource("127.0.0.1", server.port, b"x" * 32, (64, 72), reconnect_s=10, log=lines.append).start()
    try:
        end = time.monotonic() + 20
        while time.monotonic() < end and not src.counters["drops"]:
            src.offer_pose(1, 1, _yaw(0))
            time.sleep(0.01)
        assert src.newest() is None
    finally:
        src.stop()
    assert src.counters["frames_received"] == 0
    assert [line for line in lines if "dropped" in line] == [
        f"warpd: stream: dropped: stream-server 127.0.0.1:{server.port}: SERVER_PROOF: the server does not hold the key (wrong proof); nothing sent to it"]
    # a keyless peer that answers anyway: the server refuses its proof, says so once, sends no frame
    s = raw(server.port)
    try:
        s.sendall(W.pack(W.MessageType.CHALLENGE, b"\x07" * 32))
        assert read_message(s)[0] == W.MessageType.SERVER_PROOF
        s.sendall(W.pack(W.MessageType.CLIENT_PROOF, b"\x00" * 32))
        kind, err = read_message(s)
        assert kind == W.MessageType.ERROR and "does not hold the key" in err.text
        assert read_message(s) is None
    finally:
        s.close()
    assert "CLIENT_PROOF: the client does not hold the key" in server.wait_line("does not hold the key", start)


def test_replayed_response_over_tcp(server):
    start = len(server.lines)
    s = raw(server.port)
    hs = ClientHandshake(KEY, "server")
    s.sendall(W.pack(W.MessageType.CHALLENGE, hs.start()))
    proof = hs.on_server_proof(read_message(s)[1])
    s.sendall(W.pack(W.MessageType.CLIENT_PROOF, proof))
    assert read_message(s)[0] == W.MessageType.AUTH_OK       # control: the genuine session is accepted
    s.close()
    r = raw(server.port)
    try:
        r.sendall(W.pack(W.MessageType.CHALLENGE, hs.nc))      # the recorded session, replayed
        assert read_message(r)[0] == W.MessageType.SERVER_PROOF
        r.sendall(W.pack(W.MessageType.CLIENT_PROOF, proof))
        kind, err = read_message(r)
        assert kind == W.MessageType.ERROR and "does not hold the key" in err.text
    finally:
        r.close()
    server.wait_line("does not hold the key", start)


@pytest.mark.parametrize("attack, field", [
    (b"GET / HTTP/1.1\r\n\r\n", "magic"),                                           # bad magic
    (W.MAGIC + b"\x01\x00\x01\x00" + b"\xff\xff\xff\x7f", "length"),                 # oversized CHALLENGE
    (W.pack_pose(W.PoseMessage(1, 1, 1, 1, (0, 0, 0, 1), (0, 0, 0))), "type"),       # no key: a pose before auth
    (W.MAGIC + b"\x01", "auth"),                                                     # a truncated header, then silence
    (b"", "auth"),                                                                   # slow loris: connects, never sends
])
def test_hostile_peers_are_dropped_with_one_line(server, attack, field):
    start = len(server.lines)
    s = raw(server.port)
    try:
        s.sendall(attack)
        got = read_message(s)                       # an ERROR, then the close; never a frame
        assert got is not None and got[0] == W.MessageType.ERROR
        assert read_message(s) is None
    finally:
        s.close()
    line = server.wait_line("dropped", start)
    assert f": {field}: " in line, line
    time.sleep(0.05)
    assert sum("dropped" in x for x in server.lines[start:]) == 1
    # the server goes on serving a peer with the key
    src = NetworkSource("127.0.0.1", server.port, KEY, (64, 72), reconnect_s=0.05).start()
    try:
        assert _first_frame(src, _yaw(0)) is not None
    finally:
        src.stop()


def test_loss_skips_frames_until_a_keyframe_and_every_decode_is_clean(server):
    """--loss: lost frames make the daemon wait for a keyframe (asked for by its next pose); no
    frame is ever decoded against a missing reference."""
    from warp.stream.link import LinkSpec

    src = NetworkSource("127.0.0.1", server.port, KEY, (64, 72), downlink=LinkSpec.from_ms(0, 0, 0.3),
                        uplink=LinkSpec.from_ms(0, 0, 0.0), seed=4).start()
    got = []
    try:
        end = time.monotonic() + 30
        while time.monotonic() < end and (len(got) < 6 or src.counters["keyframes_requested"] < 2):
            src.offer_pose(time.monotonic_ns(), time.monotonic_ns(), _yaw(len(got)))
            f = src.newest()
            if f is not None:
                got.append(f)
            time.sleep(0.01)
    finally:
        src.stop()
    c = src.counters
    assert c["frames_lost"] > 0 and c["keyframes_requested"] >= 2, c
    assert c["frames_undecodable"] == 0, c
    assert all(f.image.shape == (72, 128, 4) for f in got)


@pytest.mark.parametrize("argv, where", [
    (["serve", "--key", "k"], "error: --key: is the stream's key"),
    (["serve", "--net-delay-ms", "20"], "error: --net-delay-ms: emulates the stream's link"),
    (["serve", "--source", "udp://1.2.3.4:5", "--key", "k"], "error: --source: expected tcp://HOST:PORT"),
    (["serve", "--source", "tcp://127.0.0.1:9"], "error: --key: a stream needs the shared key file"),
    (["serve", "--source", "tcp://127.0.0.1:9", "--key", "{open}"], "error: --key {open}: mode 0644 lets others read"),
    (["serve", "--source", "tcp://127.0.0.1:9", "--key", "{good}", "--loss", "1"], "error: --loss: must be below 1"),
    (["stream-server", "--key", "{open}"], "error: --key {open}: mode 0644"),
    (["stream-server", "--key", "{good}", "--listen", "nowhere"], "error: --listen: expected HOST:PORT"),
])
def test_bad_options_are_one_line_before_anything_starts(tmp_path, capsys, argv, where):
    from warp.cli import main

    good, opened = tmp_path / "good.key", tmp_path / "open.key"
    for p in (good, opened):
        p.write_bytes(b"k" * 32)
    good.chmod(0o600)
    opened.chmod(0o644)
    argv = [a.format(good=good, open=opened) for a in argv]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(where.format(good=good, open=opened)), err
