"""The pose ring (POSIX shared memory, a seqlock with a CRC) and the tracker in its own process:
rows and extrapolation checked against devices/' own pose history, torn copies refused, the
child's poses against the synthetic head's closed form, its errors as one line, and no
process or shared-memory file left behind."""

import os
import subprocess
import sys
import time

import numpy as np
import pytest

from devices.history import HistoryError, NewestPoses
from devices.samples import PoseSample
from warp.daemon.pose_ring import HEADER_SIZE, SHM_DIR, SLOT, PoseRing
from warp.daemon.tracker_process import TrackerProcess, TrackerProcessError, history_row
from warp.daemon.trackers import SyntheticHead
from warp.errors import WarpError


def _samples(rng, n):
    out = []
    for k in range(n):
        q = rng.normal(size=4) * rng.uniform(0.5, 2.0)          # not unit: the row normalises it
        pos = None if k % 3 == 0 else tuple(rng.normal(size=3))
        w = None if k % 4 == 0 else tuple(rng.normal(size=3))
        out.append(PoseSample(1_000_000 * (k + 1), tuple(q), pos, w))
    return out


def test_history_row_is_the_histories_own_row():
    rng = np.random.default_rng(7)
    for s in _samples(rng, 50):
        ours = np.array(history_row(s))
        theirs = NewestPoses.of((s.t_ns, s.orientation, s.position, s.angular_velocity), None, 1).last
        np.testing.assert_allclose(ours, theirs, rtol=0, atol=1e-15, equal_nan=True)
    bad = PoseSample(1, (0.0, 0.0, 0.0, 0.0))
    assert history_row(bad) is None
    with pytest.raises(HistoryError):            # the history refuses the same sample
        NewestPoses.of((1, bad.orientation, None, None), None, 1)


@pytest.fixture()
def ring():
    r = PoseRing.create(f"m2p-test-ring-{os.getpid()}-{time.monotonic_ns()}", slots=4)
    yield r
    r.close()


def _newest(s_prev, s):
    return NewestPoses.of((s.t_ns, s.orientation, s.position, s.angular_velocity),
                          (s_prev.t_ns, s_prev.orientation, s_prev.position, s_prev.angular_velocity), 50_000_000)


def test_ring_round_trip_extrapolates_as_the_history_does(ring):
    assert ring.read() is None
    assert oct(os.stat(ring.path).st_mode & 0o777) == "0o600"
    rng = np.random.default_rng(3)
    samples = _samples(rng, 10)
    for k in range(1, len(samples)):          # laps the 4-slot ring twice
        n = _newest(samples[k - 1], samples[k])
        assert ring.publish(n, 123 + k, k + 1, 0) == k
    got = ring.read()
    assert got.seq == len(samples) - 1 and got.arrival_ns == 123 + len(samples) - 1 and got.samples == len(samples)
    want = _newest(samples[-2], samples[-1])
    assert got.newest.t_ns == want.t_ns and got.newest.prev_t_ns == want.prev_t_ns
    t = np.array([want.t_ns + 1, want.t_ns + 7_000_000, want.t_ns + 90_000_000])
    for a, b in zip(got.newest.extrapolate(t)[:2], want.extrapolate(t)[:2]):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-12)


def test_a_torn_copy_is_refused(ring):
    rng = np.random.default_rng(5)
    a, b = _samples(rng, 2)
    ring.publish(_newest(a, b), 1, 2, 0)
    assert ring.read() is not None            # the control: an intact slot is read
    off = HEADER_SIZE + 0 * SLOT.size
    ring._map[off + 60] ^= 0xFF               # a payload byte changed after its CRC was written
    assert ring.read() is None and ring.rejected_reads > 0
    ring._map[off + 60] ^= 0xFF
    assert ring.read() is not None
    ring._map[off:off + 8] = bytes(8)         # the writer is mid-write (seq 0)
    assert ring.read() is None


def test_attach_refuses_what_is_not_a_ring(tmp_path):
    name = f"m2p-test-notring-{os.getpid()}"
    (SHM_DIR / name).write_bytes(b"x" * 1024)
    try:
        with pytest.raises(WarpError, match="not an m2p pose ring"):
            PoseRing.attach(name)
    finally:
        (SHM_DIR / name).unlink()
    with pytest.raises(WarpError, match="No such file"):
        PoseRing.attach(name)


def _same_rotation(q1, q2) -> float:
    return abs(abs(float(np.dot(q1, q2))) - 1.0)


def test_tracker_process_publishes_the_synthetic_heads_poses():
    head = SyntheticHead(yaw_deg=30, hz=2.0)
    with TrackerProcess("synthetic:yaw_deg=30,hz=2") as tp:
        path, pid = tp.ring.path, tp.pid
        assert path.exists() and tp.running
        while (first := tp.snapshot()) is None:
            time.sleep(0.005)
        time.sleep(0.5)
        seen = []
        for _ in range(20):
            snap = tp.snapshot()
            seen.append(snap)
            time.sleep(0.01)
        st = tp.state_of(seen[-1])
    assert st.samples - first.samples > 100           # a 1 kHz source, even on a loaded machine
    assert not st.stale
    times = [s.newest.t_ns for s in seen]
    assert all(b >= a for a, b in zip(times, times[1:])) and times[-1] > times[0]
    for s in seen:
        assert _same_rotation(s.newest.pose.orientation, head.pose_at(s.newest.t_ns).orientation) < 1e-12
        assert (s.newest.t_ns - first.newest.t_ns) % 1_000_000 == 0       # the source's 1 ms grid
    assert not path.exists()
    with pytest.raises(ProcessLookupError):
        os.kill(pid, 0)


def test_a_tracker_that_cannot_start_is_one_line(tmp_path):
    bad = tmp_path / "bad.csv"
    bad.write_text("this is not a trace\n1,2\n")
    with pytest.raises(TrackerProcessError) as err:
        TrackerProcess(f"replay:{bad}").start(timeout_s=60)
    line = err.value.line()
    assert line.startswith(f"--tracker replay:{bad}: ") and "\n" not in line and "Traceback" not in line, line
    assert not [p for p in SHM_DIR.glob(f"m2p-poses-{os.getpid()}-*")]


def test_the_tracker_process_ends_with_its_parent(tmp_path):
    code = ("import sys, time; from warp.daemon.tracker_process import TrackerProcess; "
            "t = TrackerProcess('synthetic').start(); print(t.pid, t.ring.name, flush=True); time.sleep(60)")
    parent = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    pid, name = parent.stdout.readline().split()
    parent.kill()                              # no clean-up runs in the parent
    parent.wait()
    end = time.monotonic() + 20
    while time.monotonic() < end:
        try:
            os.kill(int(pid), 0)
        except ProcessLookupError:
            break
        time.sleep(0.05)
    else:
        raise AssertionError("the tracker process outlived its parent")
    gone = not (SHM_DIR / name).exists()
    (SHM_DIR / name).unlink(missing_ok=True)
    assert gone, "the orphaned tracker process removes the ring its dead parent created"
