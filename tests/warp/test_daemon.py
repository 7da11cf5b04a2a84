"""``warpd serve`` as a real process on a real Unix socket with real shared memory: the stats it
writes, clients that misbehave (1,000 fuzzed messages, SIGKILL mid-frame, connect/disconnect
cycles), trackers that fail, and signals. In every case the display keeps refreshing and the
stats say what happened."""

import json
import os
import random
import signal
import socket
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from warp import protocol as P
from warp.client import ClientError, WarpClient, request_stats
from warp.shm import leaked_segments

sys.path.insert(0, str(Path(__file__).resolve().parent))
from daemon_helpers import ServeProcess, fd_count, max_vsync_gap_ms, submit_frames  # noqa: E402

STATS_KEYS = {"refreshes", "missed", "new_frames", "rewarped", "faded", "clients_dropped", "wake_jitter_ms", "warp_ms", "pose_to_photon_ms"}


def test_frames_stats_and_records(tmp_path):
    d = ServeProcess(tmp_path, frames=400).wait_ready()   # 5 s: a loaded machine's client starts slowly
    with WarpClient.connect(d.sock, name="t") as c:
        assert (c.width, c.height) == (64, 72) and float(c.refresh_hz) == 75.0
        ended = 0
        try:
            for _ in range(40):
                ended += submit_frames(c, 1)
        except ClientError:      # the daemon ended its 150 refreshes first (a loaded machine)
            pass
    assert d.wait() == 0, d.stderr
    s = d.stats()
    assert STATS_KEYS <= set(s)
    for k in ("wake_jitter_ms", "warp_ms", "pose_to_photon_ms"):
        assert set(s[k]) == {"p50", "p99", "max", "mean"}
    assert s["refreshes"] == 400 and s["stopped_by"] == "frames"
    assert 0 < s["new_frames"] <= ended
    assert s["clients_dropped"] == 0 and s["clients_connected"] == 1
    r = d.records()
    assert len(r["refresh"]) == 400 and np.all(np.diff(r["vsync"]) > 0)
    # independent check of the photon timing: DK2 panel, 0.5 ms vblank, 1.05 ms photon delay
    # (half of 0.1 ms switching + half of the 2 ms low-persistence window), both eyes in sequence
    np.testing.assert_array_equal(r["photon_first"] - r["vsync"], 500_000 + 1_050_000)
    period = 1e9 / 75
    last = r["vsync"] + 500_000 + (127 * (period - 500_000)) // 128 + 1_050_000
    np.testing.assert_allclose(r["photon_last"], last, atol=1)
    # the records agree with the summary: warp times are those of the warps that drew a client
    # frame (idle clears are not warp times), and every vsync is one of the five kinds
    drew = r["warped"] >= 0
    assert s["warp_ms"]["max"] == pytest.approx((r["warp_end"] - r["warp_start"])[drew].max() / 1e6, abs=1e-3)
    assert set(r["shown"]) <= {"new", "rewarp", "repeat", "black", "none"}
    assert sum(s["shown"].values()) == 400 and s["missed"] == sum(s["miss_causes"].values()) == (r["shown"] == "repeat").sum()
    assert (r["p2p_mean"] >= 0).all() and (r["photon_first"][r["frame"] >= 0] > r["pose_sample"][r["frame"] >= 0]).all()
    assert not d.sock.exists(), "the socket is removed on exit"
    assert leaked_segments(d.proc.pid) == []


def _hostile(rng: random.Random, i: int) -> tuple[bytes, bool]:
    """One hostile message (bytes) and whether a valid HELLO must precede it."""
    kind = i % 8
    good_view = P.ProjectionView((0.0, 0.0, 0.0, 1.0), (0.0, 0.0, 0.0), (-0.8, 0.8, 0.8, -0.8))
    if kind == 0:   # random bytes
        return bytes(rng.randrange(256) for _ in range(rng.randrange(1, 64))), False
    if kind == 1:   # truncated: a valid header promising more than is sent
        full = P.encode(P.Hello("x"))
        return full[: rng.randrange(1, len(full))], False
    if kind == 2:   # oversized
        return P.HEADER.pack(P.MAGIC, 1, int(P.MessageType.END_FRAME), rng.randrange(10_000, 2**32)), False
    if kind == 3:   # wrong version
        return P.HEADER.pack(P.MAGIC, rng.choice([0, 2, 99, 65535]), 1, 48) + bytes(48), False
    if kind == 4:   # out-of-range fields in an END_FRAME
        bad = P.ProjectionView((0.0, 0.0, 0.0, rng.choice([0.0, 3.0, float("nan")])), (0.0, 0.0, 0.0), (-0.8, 0.8, 0.8, -0.8))
        return P.encode(P.EndFrame(1, 1000, (P.ProjectionLayer(0, (bad, good_view)),))), True
    if kind == 5:   # a request out of order: an image never acquired
        return P.encode(P.Release(0, rng.randrange(0, 3))), True
    if kind == 6:   # an unknown frame id
        return P.encode(P.EndFrame(rng.randrange(10**6, 10**9), 1000, (P.ProjectionLayer(0, (good_view, good_view)),))), True
    return struct.pack("<4sHHI", P.MAGIC, 1, rng.choice([0, 9, 0x80, 0x99]), 0), False  # unknown type


def _send_hostile(path: Path, data: bytes, hello: bool) -> P.Error:
    s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    s.settimeout(10)
    s.connect(str(path))
    try:
        if hello:
            s.sendall(P.encode(P.Hello("fuzz")))
        s.sendall(data)
        s.shutdown(socket.SHUT_WR)
        got = b""
        while chunk := s.recv(65536):
            got += chunk
    finally:
        s.close()
    msgs = []
    while got:
        h = P.check_header(got[:12])
        msgs.append(P.decode(h, got[12:12 + h.length]))
        got = got[12 + h.length:]
    assert isinstance(msgs[-1], P.Error), msgs  # ...then EOF: dropped
    return msgs[-1]


def test_thousand_fuzzed_messages_each_drop_only_their_client(tmp_path):
    d = ServeProcess(tmp_path).wait_ready()
    errors: list[Exception] = []
    good = {"frames": 0}
    stop = threading.Event()

    def good_client():
        try:
            with WarpClient.connect(d.sock, name="good") as c:
                while not stop.is_set():
                    good["frames"] += submit_frames(c, 1)
        except Exception as err:  # noqa: BLE001
            errors.append(err)

    t = threading.Thread(target=good_client)
    t.start()
    rng = random.Random(8)
    fields = set()
    try:
        for i in range(1000):
            data, hello = _hostile(rng, i)
            fields.add(_send_hostile(d.sock, data, hello).field)
    finally:
        stop.set()
        t.join(30)
    assert d.stop() == 0, d.stderr
    assert errors == [], "the well-behaved client was not disturbed"
    assert good["frames"] > 10
    s = d.stats()
    assert s["clients_dropped"] == 1000 and s["stopped_by"] == "SIGTERM"
    assert s["new_frames"] > 0
    assert {"magic", "length", "version", "type", "message", "RELEASE.index", "END_FRAME.frameId"} <= fields
    assert any(f.startswith("END_FRAME.layers[0].views[0]") for f in fields)
    assert max_vsync_gap_ms(d.records()) < 250, "the display kept refreshing"
    assert leaked_segments(d.proc.pid) == []


_KILLED_CLIENT = r"""
import sys, time
from warp.client import WarpClient
c = WarpClient.connect(sys.argv[1], name="doomed")
state = c.wait_frame()
i = c.acquire()
c.color(i)[...] = 200
print("acquired", flush=True)
time.sleep(60)
"""


def test_client_killed_mid_frame(tmp_path):
    d = ServeProcess(tmp_path).wait_ready()
    p = subprocess.Popen([sys.executable, "-c", _KILLED_CLIENT, str(d.sock)], stdout=subprocess.PIPE, text=True)
    assert p.stdout.readline().strip() == "acquired"
    assert len(leaked_segments(d.proc.pid)) == 1     # its colour swapchain
    p.send_signal(signal.SIGKILL)
    p.wait()
    with WarpClient.connect(d.sock, name="next") as c:   # the daemon serves the next one
        submit_frames(c, 5)
    end = time.monotonic() + 10       # the daemon sees the second goodbye on its next refreshes
    while request_stats(d.sock)["clients_left"] < 2 and time.monotonic() < end:
        time.sleep(0.05)
    assert d.stop() == 0, d.stderr
    s = d.stats()
    assert s["clients_left"] == 2 and s["clients_dropped"] == 0 and s["new_frames"] >= 1
    assert leaked_segments(d.proc.pid) == []


def test_connect_disconnect_cycles_leak_nothing(tmp_path):
    d = ServeProcess(tmp_path).wait_ready()
    def closed(baseline: int | None = None, timeout_s: float = 30.0) -> bool:
        """Wait for the daemon to have closed the last client: a session closes its socket, then
        unlinks its segments, so no segment left means its socket is closed too."""
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            if leaked_segments(d.proc.pid) == [] and (baseline is None or fd_count(d.proc.pid) == baseline):
                return True
            time.sleep(0.01)
        return False

    with WarpClient.connect(d.sock, depth=True, quad_size=(16, 8)) as c:  # first use: lazily created resources
        submit_frames(c, 2)
    assert closed()
    fds = fd_count(d.proc.pid)
    for cycle in range(10):
        with WarpClient.connect(d.sock, name=f"cycle {cycle}", depth=True, quad_size=(16, 8)) as c:
            assert len(leaked_segments(d.proc.pid)) == 3
            submit_frames(c, 2)
    # the daemon sees the last BYE on its next select: wait for that, not for a guessed time; a leaked
    # descriptor or segment never comes back, so this fails (after 30 s) rather than flakes
    assert closed(fds), (leaked_segments(d.proc.pid), fd_count(d.proc.pid), fds)
    assert d.stop() == 0
    assert d.stats()["clients_left"] == 11


def test_sigterm_during_a_frame(tmp_path):
    d = ServeProcess(tmp_path).wait_ready()
    c = WarpClient.connect(d.sock)
    # frames until the panel has shown one (a loaded machine may miss the first few): then the
    # daemon is mid-stream, not starting up, when the signal comes
    for _ in range(300):
        submit_frames(c, 1)
        if c.stats()["new_frames"] >= 1:
            break
    c.wait_frame()
    i = c.acquire()                  # mid-frame: an image acquired, not ended
    assert d.stop(signal.SIGTERM) == 0, d.stderr
    with pytest.raises(ClientError):
        c.release(i)
    c.close()
    s = d.stats()
    assert s["stopped_by"] == "SIGTERM" and s["refreshes"] > 0 and s["new_frames"] >= 1
    assert not d.sock.exists() and leaked_segments(d.proc.pid) == []
    assert "error" not in d.stderr


def test_sigint_is_clean_too(tmp_path):
    d = ServeProcess(tmp_path).wait_ready()
    assert d.stop(signal.SIGINT) == 0
    assert d.stats()["stopped_by"] == "SIGINT"


def test_trace_ending_holds_the_last_pose(tmp_path):
    data = Path(__file__).resolve().parents[1] / "data" / "xio-excerpt.csv"
    d = ServeProcess(tmp_path, "--tracker", f"replay:{data}", frames=400).wait_ready()
    assert d.wait() == 0, d.stderr
    s = d.stats()
    assert s["refreshes"] == 400 and s["tracker_ended"] is True and s["tracker_error"] is None
    assert "holding the last pose" in d.stderr


def test_serial_garbage_and_silence(tmp_path, pty_pair):
    master, name = pty_pair

    def teapot(counter: int) -> bytes:  # '$', 0x02, qw qx qy qz int16 big-endian, 0, counter, CR LF
        return b"$\x02" + b"".join(v.to_bytes(2, "big", signed=True) for v in (16384, 0, 0, 0)) + b"\x00" + bytes([counter]) + b"\r\n"

    rng = random.Random(3)
    chunks = [bytes(rng.randrange(256) for _ in range(rng.randrange(1, 40))) + teapot(k % 256) for k in range(100)]
    d = ServeProcess(tmp_path, "--tracker", f"serial:{name}?framing=teapot").wait_ready()
    # garbage between valid frames (again, should the tracker open its port after the first
    # ones: opening a port drops what came before) until the daemon has read 60, then silence
    # until its driver times out; each wait bounded
    end, k = time.monotonic() + 60, 0
    while time.monotonic() < end and (k % 100 or request_stats(d.sock)["tracker_samples"] < 60):
        os.write(master, chunks[k % 100])
        k += 1
        time.sleep(0.005)
    while time.monotonic() < end and request_stats(d.sock).get("tracker_error") is None:
        time.sleep(0.05)
    assert d.stop(signal.SIGTERM) == 0, d.stderr
    s = d.stats()
    assert s["tracker_samples"] >= 60                 # the frames among the garbage were read
    assert 0 < s["tracker_stale_refreshes"] <= s["refreshes"]   # then the silence was noticed (once a refresh),
    assert "no complete teapot frame" in s["tracker_error"]  # and the driver's timeout said why


def test_a_live_socket_is_refused_and_a_stale_one_replaced(tmp_path):
    from warp.daemon.wire import DaemonRunning, listen

    path = tmp_path / "run" / "warpd.sock"
    live = listen(path)
    with pytest.raises(DaemonRunning):
        listen(path)
    live.close()                      # a crashed daemon leaves its socket file behind
    assert path.exists()
    again = listen(path)
    assert (path.stat().st_mode & 0o777) == 0o600 and (path.parent.stat().st_mode & 0o777) == 0o700
    again.close()
    path.unlink()
    path.write_text("not a socket")
    from warp.errors import WarpError

    with pytest.raises(WarpError, match="not a socket"):
        listen(path)


def test_other_users_are_refused(tmp_path):
    if os.getuid() != 0:
        pytest.fail("this test changes uid in a child process and needs root (the test machines run as root)")
    import shutil
    import tempfile

    base = Path(tempfile.mkdtemp(prefix="m2p-uid-", dir="/tmp"))   # reachable by another user (pytest's tmp is 0700)
    os.chmod(base, 0o755)
    d = ServeProcess(tmp_path, sock=base / "run" / "warpd.sock").wait_ready()
    os.chmod(d.sock.parent, 0o755)
    os.chmod(d.sock, 0o777)            # let the other user reach the socket: SO_PEERCRED must still refuse
    r, w = os.pipe()
    pid = os.fork()
    if pid == 0:                       # the other user: whatever happens, this process ends here
        code = 1
        try:
            os.close(r)
            os.setuid(65534)
            s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
            s.settimeout(10)
            s.connect(str(d.sock))
            data = b""
            while chunk := s.recv(4096):
                data += chunk
            os.write(w, data)
            code = 0
        finally:
            os._exit(code)
    os.close(w)
    try:
        deadline = time.monotonic() + 30
        while os.waitpid(pid, os.WNOHANG) == (0, 0):
            if time.monotonic() > deadline:
                os.kill(pid, signal.SIGKILL)
                os.waitpid(pid, 0)
                pytest.fail("the other user's client did not finish in 30 s")
            time.sleep(0.05)
        data = os.read(r, 4096)
    except BaseException:
        d.proc.kill()                  # no daemon left running after a failure
        raise
    finally:
        os.close(r)
    msg = P.decode(P.check_header(data[:12]), data[12:])
    assert isinstance(msg, P.Error) and msg.code == P.ERROR_CODES["denied"] and "uid 65534" in msg.message
    assert d.stop() == 0
    shutil.rmtree(base)
    assert d.stats()["clients_dropped"] == 1


def test_stats_command(tmp_path):
    d = ServeProcess(tmp_path).wait_ready()
    time.sleep(0.5)
    out = subprocess.run([sys.executable, "-m", "warp", "stats", "--socket", str(d.sock), "--json"], capture_output=True, text=True, timeout=30)
    table = subprocess.run([sys.executable, "-m", "warp", "stats", "--socket", str(d.sock)], capture_output=True, text=True, timeout=30)
    d.stop()
    s = json.loads(out.stdout)
    assert 0 < s["refreshes"] <= 76 and STATS_KEYS <= set(s)
    assert "re-warped" in table.stdout and "pose-to-photon" in table.stdout and "by cause" in table.stdout
    assert set(s["miss_causes"]) == {"late_wakeup", "warp_overran", "client_slack", "tracker", "other"}
    assert s["clients"] == 0 and s["clients_connected"] == 0        # the queries themselves are not clients
    assert max(len(line) for line in table.stdout.splitlines()) <= 80
    missing = subprocess.run([sys.executable, "-m", "warp", "stats", "--socket", str(tmp_path / "none.sock")], capture_output=True, text=True, timeout=30)
    assert missing.returncode == 2 and missing.stderr.startswith("error: ") and "Traceback" not in missing.stderr


def test_continuous_bands_sample_the_pose_as_the_beam_goes(tmp_path):
    d = ServeProcess(tmp_path, "--continuous", "4", frames=200).wait_ready()
    with WarpClient.connect(d.sock) as c:
        try:
            submit_frames(c, 60)
        except ClientError:
            pass
    assert d.wait() == 0, d.stderr
    s, r = d.stats(), d.records()
    shown = r["frame"] >= 0            # vsyncs showing a client frame (new, re-warped, or partly late)
    assert s["bands"] == 4 and s["refreshes"] == 200 and shown.sum() > 20
    # one pose sample for the whole refresh would give the panel's mean photon time minus the
    # first band's sample; sampling band by band must come out well below it. Ideal 4 bands save
    # 3/8 of the active scan (~5 ms at 75 Hz), less each band's own lead; measured 2.2-3.1 ms on
    # the shared 2-core machine, so the check asks for an eighth of a refresh (1.7 ms)
    one_sample = ((r["photon_first"] + r["photon_last"]) // 2 - r["pose_sample"])[shown]
    assert r["p2p_mean"][shown].mean() < one_sample.mean() - 0.125 * 1e9 / 75
    assert (r["warp_work"][shown] < r["warp_end"][shown] - r["warp_start"][shown]).all()  # waits are not work
    # the band pacer picks each refresh (warp.pacing.band_refresh): one with a whole warp's lead
    # before the vsync skipped every other refresh while a client's frames were warped
    gaps = np.round(np.diff(r["vsync"][shown]) / (1e9 / 75)).astype(int)
    assert (gaps - 1).sum() < 0.3 * len(gaps), gaps


def test_a_band_count_means_band_warps_a_refresh(tmp_path):
    """--continuous BANDS is band warps a refresh across the panel (the model's warp.bands): on the
    DK2, which scans one eye after the other, an odd count would split a band across the eyes and
    is one line, exit 2."""
    p = subprocess.run([sys.executable, "-m", "warp", "serve", "--socket", str(tmp_path / "r" / "w.sock"), "--continuous", "3",
                        "--frames", "1", "--set", "display.width_px=32", "--set", "display.height_px=36"],
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 2 and p.stderr.startswith("error: --continuous") and "even" in p.stderr and "Traceback" not in p.stderr
