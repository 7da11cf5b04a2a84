"""warpd serve with a network source: a hostile stream drops that connection with one line while
the display keeps refreshing (and connects again); content age grows with the emulated link's
delay while pose-to-photon does not."""

import socket
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from devices.pose import IDENTITY
from warp.stream import wire as W
from warp.stream.auth import ServerHandshake
from warp.stream.link import LinkSpec
from warp.stream.source import NetworkSource

sys.path.insert(0, str(Path(__file__).resolve().parent))
from daemon_helpers import InProcessDaemon  # noqa: E402
from stream_helpers import SIZE, ServerProcess, key_file  # noqa: E402

KEY = b"s" * 32


def _auth(conn: socket.socket) -> None:
    """The server's side of the handshake, done right (the attacks below come after it)."""
    from stream_helpers import read_message

    hs = ServerHandshake(KEY, "daemon")
    _, nc = read_message(conn)
    conn.sendall(W.pack(W.MessageType.SERVER_PROOF, hs.on_challenge(nc)))
    _, proof = read_message(conn)
    hs.on_client_proof(proof)
    conn.sendall(W.pack(W.MessageType.AUTH_OK, b""))


ATTACKS = [
    ("magic", lambda c: c.sendall(b"HTTP/1.1 200 OK\r\n\r\n")),                       # not a stream at all
    ("length", lambda c: (_auth(c), c.sendall(W.MAGIC + b"\x01\x00\x20\x00" + b"\xff\xff\xff\xff"))),   # oversized FRAME
    ("magic", lambda c: (_auth(c), c.sendall(bytes(np.random.default_rng(3).integers(0, 256, 64, dtype=np.uint8))))),  # garbage after auth
    ("header", lambda c: (_auth(c), c.sendall(W.MAGIC + b"\x01"))),                  # truncated header, then silence
    ("SERVER_PROOF", lambda c: None),                                                 # slow loris: never sends
]


class HostileServer:
    """Accepts connections; the k-th gets ATTACKS[k]; then it stops listening (later connects are
    refused: said once, not a drop)."""

    def __init__(self) -> None:
        self.sock = socket.create_server(("127.0.0.1", 0))
        self.port = self.sock.getsockname()[1]
        self.done_ns: list[int] = []
        self.conns: list[socket.socket] = []
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        for _, attack in ATTACKS:
            try:
                c, _ = self.sock.accept()
            except OSError:
                return
            c.settimeout(5)
            self.conns.append(c)
            if attack is ATTACKS[-1][1]:
                self.sock.close()           # nothing listens after the last attack
            try:
                attack(c)
            except OSError:
                pass
            self.done_ns.append(time.monotonic_ns())

    def close(self) -> None:
        self.sock.close()
        for c in self.conns:
            c.close()


def _daemon(tmp_path, src, frames, metrics=False):
    return InProcessDaemon(tmp_path, frames=frames, sets=SIZE, metrics=metrics, prepare=lambda d: setattr(d, "stream", src))


def _metric(text: str, name: str) -> float:
    for line in text.splitlines():
        if line.startswith(name + " "):
            return float(line.split()[1])
    raise AssertionError(f"{name} not in /metrics")


def test_hostile_streams_are_dropped_with_one_line_each_while_the_display_refreshes(tmp_path):
    hostile = HostileServer()
    lines = []
    src = NetworkSource("127.0.0.1", hostile.port, KEY, (64, 72), reconnect_s=0.05, auth_timeout_s=0.3,
                        message_timeout_ns=300_000_000, log=lines.append)
    d = _daemon(tmp_path, src, frames=100_000)
    try:
        d.start()
        src.start()                      # the attacks begin once the display is refreshing
        end = time.monotonic() + 60
        while len(hostile.done_ns) < len(ATTACKS) or src.counters["drops"] < len(ATTACKS):
            assert time.monotonic() < end, (lines, hostile.done_ns)
            time.sleep(0.02)
        last_drop_ns = time.monotonic_ns()
        at_drop = d.daemon.ring.count
        while d.daemon.ring.count < at_drop + 20:                  # the display goes on after them
            assert time.monotonic() < end
            time.sleep(0.02)
        d.daemon.request_stop("test")
        stats = d.join()
    finally:
        hostile.close()
        d.close()
    drops = [line for line in lines if "dropped" in line]
    assert len(drops) == len(ATTACKS), drops                   # one line each, no more
    assert sum("cannot connect" in line for line in lines) == 1         # then refused: said once
    for (field, _), line in zip(ATTACKS, drops):
        assert f": {field}: " in line, (field, line)
    assert stats["stream"]["drops"] == len(ATTACKS) and stats["stream"]["connects"] == 3
    assert stats["stream"]["frames_received"] == 0 and stats["new_frames"] == 0
    # the display kept refreshing through the attacks and after them: woken refreshes in both spans
    r = d.records()
    woke = r["wake"][r["wake"] >= 0]
    assert np.sum((woke > hostile.done_ns[0]) & (woke < hostile.done_ns[-1])) >= 5
    assert np.sum(woke > last_drop_ns) >= 5


def _warm(port: int) -> None:
    """Until the server's first frame arrives (its first render compiles its shaders)."""
    warm = NetworkSource("127.0.0.1", port, KEY, (64, 72)).start()
    try:
        end = time.monotonic() + 60
        while warm.newest() is None:
            assert time.monotonic() < end, warm.counters
            warm.offer_pose(1, 1, IDENTITY)
            time.sleep(0.02)
    finally:
        warm.stop()


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    s = ServerProcess(key_file(tmp_path_factory.mktemp("key")))
    _warm(s.port)
    yield s
    assert s.close() == 0, s.lines


def _start(tmp_path, server, delay_ms, frames=150):
    src = NetworkSource("127.0.0.1", server.port, KEY, (64, 72), uplink=LinkSpec.from_ms(delay_ms, 0, 0),
                        downlink=LinkSpec.from_ms(delay_ms, 0, 0), reconnect_s=0.05)
    d = _daemon(tmp_path / f"d{delay_ms}", src, frames, metrics=True)
    d.start()
    return d, src


def _finish(d):
    import json
    import urllib.request

    try:
        stats = d.join()
        url = f"http://127.0.0.1:{d.metrics.port}"
        text = urllib.request.urlopen(url + "/metrics", timeout=10).read().decode()
        page = json.loads(urllib.request.urlopen(url + "/frames.json", timeout=10).read())
    finally:
        d.close()
    # Prometheus and the page count what the JSON does: one stage row per frame taken
    taken = stats["stream"]["frames_taken"]
    for stage in ("game", "encoder", "network", "decode", "decoder_queue"):
        assert _metric(text, f"warpd_stream_{stage}_seconds_count") == taken
    assert _metric(text, "warpd_stream_drops_total") == stats["stream"]["drops"] == 0
    assert _metric(text, "warpd_stream_frames_received_total") == stats["stream"]["frames_received"]
    assert page["stream_fields"] == ["game_ms", "encoder_ms", "network_ms", "decode_ms", "decoder_queue_ms"]
    assert len(page["stream"]) == min(taken, 300)
    _stages_csv_is_the_stats(d.stats_path, stats)
    r = d.records()
    shown = r["frame"] >= 0
    assert shown.sum() >= 5, (stats["shown"], stats["stream"], d.lines)
    _, first = np.unique(r["frame"][shown], return_index=True)   # each frame's first showing, on time or late
    p2p = (r["photon_first"] - r["pose_sample"])[shown]
    return stats, r["content_age"][shown][first] / 1e6, float(np.percentile(p2p, 10)) / 1e6


def _stages_csv_is_the_stats(stats_path, stats):
    """RUN-stages.csv (the model's input, configs/pipelines/streaming/warpd-stream.toml) holds a
    row per frame taken whose column means are the stats JSON's, read back through the model's
    own reader; the decoder's own time is within ALVR's decode (received to decoded)."""
    from latency.distributions import parse_dist
    from warp.daemon.stages import CSV_COLUMNS

    path = stats_path.with_name(stats_path.stem + "-stages.csv")
    lines = path.read_text().splitlines()
    assert lines[0].split(",") == list(CSV_COLUMNS)
    assert len(lines) - 1 == stats["stream"]["frames_taken"]
    for column in ("game_ms", "encoder_ms", "network_ms", "decode_ms", "decoder_queue_ms"):
        spec = parse_dist({"dist": "replay", "csv": str(path), "column": column}, "test", positive=False)
        assert spec.mean_ns / 1e6 == pytest.approx(stats[column]["mean"], abs=2e-3), column
    work = parse_dist({"dist": "replay", "csv": str(path), "column": "decode_work_ms"}, "test", positive=False)
    alvr = parse_dist({"dist": "replay", "csv": str(path), "column": "decode_ms"}, "test", positive=False)
    assert all(w <= a for w, a in zip(work.values_ns, alvr.values_ns))


def test_content_age_grows_with_the_link_delay_and_pose_to_photon_does_not(tmp_path, server):
    """On a machine shared by several engineers a refresh can miss and a frame can wait: compare
    each frame's first showing (on time or late) and allow what a miss costs;
    bench/warpd_stream.py measures the goal (40 +- 5 ms) at 10,000 refreshes."""
    runs = []
    for delay in (0, 20):
        d, src = _start(tmp_path, server, delay)
        src.start()
        runs.append(_finish(d))
    (near, ages_near, p2p_near), (far, ages_far, p2p_far) = runs
    for s, ages in ((near, ages_near), (far, ages_far)):
        assert len(ages) >= 5, (s["stream"], s["shown"])         # streamed frames were shown
        assert s["stream"]["drops"] == 0
    period = near["period_ms"]
    low_near, low_far = np.percentile(ages_near, 10), np.percentile(ages_far, 10)
    print(f"frames shown {len(ages_near)}, {len(ages_far)}; content age at their first showing p10 {low_near:.2f}, {low_far:.2f} ms, "
          f"min {ages_near.min():.2f}, {ages_far.min():.2f} ms; network {near['network_ms']['p50']}, {far['network_ms']['p50']} ms; "
          f"pose to first photon p10 {p2p_near:.2f}, {p2p_far:.2f} ms")
    # the emulated round trip (2 x 20 ms) is in ALVR's network remainder, and nothing takes it out
    assert far["network_ms"]["p50"] >= 40 and near["network_ms"]["p50"] < far["network_ms"]["p50"] - 30
    # every frame shown carries the round trip in its content age (the pose went up 20 ms late,
    # the frame came down 20 ms late): a hard bound, whatever the load
    assert ages_far.min() >= 40, ages_far.min()
    # and it grows by no more than the network stage explains (on a loaded machine the stream
    # thread releases late too: the stage measures that) plus two refreshes, comparing the best
    # tenth of each run. How much it grows is bench/warpd_stream.py's measurement: the run without
    # the delay is as young as the machine lets it be (at load 7, 59 ms at its best tenth: slow
    # renders), so a lower bound on the growth would test the machine, not the daemon
    grew_net = far["network_ms"]["p50"] - near["network_ms"]["p50"]
    assert low_far - low_near <= grew_net + 2 * period, (low_near, low_far, grew_net)
    # pose-to-photon does not: the warp uses the local pose (the negative control is content age,
    # measured in the same runs, which moved by the round trip). A missed refresh adds whole periods
    # to what the panel shows: compare the best tenth of the first scanline's pose-to-photon (the
    # refreshes on time); a warp to the render pose would move all of it by 40 ms, half that is
    # the bound
    assert abs(p2p_far - p2p_near) < 20, (p2p_near, p2p_far)
    # ... and it is not the stream's age: a warp to the frame's render pose would show a
    # pose-to-photon at least its content age (every frame at 20 ms is 40 ms old or more)
    assert p2p_far < ages_far.min() - 10, (p2p_far, ages_far.min())
    for s in (near, far):
        for key in ("encoder_ms", "network_ms", "decode_ms", "decoder_queue_ms", "game_ms"):
            assert s[key]["p50"] is not None and s[key]["p50"] >= 0, (key, s[key])


def test_drain_empties_a_wake_pipe_without_waiting():
    """The source's one way to empty its wake pipes: more bytes than one read takes are all
    gone, and an empty pipe returns at once."""
    import os

    from warp.stream.source import _drain

    r, w = os.pipe()
    os.set_blocking(r, False)
    try:
        os.write(w, b"f" * 10_000)
        _drain(r)
        with pytest.raises(BlockingIOError):
            os.read(r, 1)
        _drain(r)                                   # empty: returns
        os.write(w, b"p")
        _drain(r)
        with pytest.raises(BlockingIOError):
            os.read(r, 1)
    finally:
        os.close(r)
        os.close(w)
