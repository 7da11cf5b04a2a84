"""Every vsync accounted for, against a real daemon on a thread of the test (real EGL context,
socket, shared memory and HTTP): the JSON, the CSV and Prometheus give the same counts; a
repeat's pose-to-photon is the repeated image's; every miss has a cause; the daemon's pacer is
told exactly what its records say (replayed); clients are paced from their wake-up."""

import sys
import threading
import time
import urllib.request
from fractions import Fraction
from pathlib import Path

import numpy as np
import pytest

from warp.client import WarpClient, request_stats
from warp.pacing import CLIENT_TIME_SMOOTHING, VsyncClock, frame_pacer

sys.path.insert(0, str(Path(__file__).resolve().parent))
from daemon_helpers import InProcessDaemon, ServeProcess, run_client, submit_frames  # noqa: E402

SLOW_EVERY = 25
SETS = ["display.width_px=32", "display.height_px=36", "display.refresh_hz=30"]
"""A small DK2 at 30 Hz: the accounting does not depend on the rate, and the slack keeps these
tests meaningful on a loaded two-core machine (seven engineers' tests at once)."""
HZ = 30


def _slow_every(n: int, ms: float):
    """Make every n-th warp ``ms`` longer (a sleep after the GPU is done): known misses."""
    def prepare(d):
        warp = d._warp_refresh
        count = {"k": 0}

        def slow(frame, k, v, v_next):
            count["k"] += 1
            if count["k"] % n == 0:
                time.sleep(ms / 1e3)
            return warp(frame, k, v, v_next)

        d._warp_refresh = slow
        d.loop.show.warp = slow
    return prepare


def _client_thread(sock, stop):
    def run():
        try:
            with WarpClient.connect(sock, name="t") as c:
                while not stop.is_set():
                    submit_frames(c, 1)
        except Exception:  # noqa: BLE001 - the daemon ended
            pass
    t = threading.Thread(target=run)
    t.start()
    return t


def _prometheus(url: str) -> dict:
    from prometheus_client.parser import text_string_to_metric_families

    with urllib.request.urlopen(url + "/metrics", timeout=10) as r:
        text = r.read().decode()
    out = {}
    for fam in text_string_to_metric_families(text):
        for s in fam.samples:
            out[(s.name, tuple(sorted(s.labels.items())))] = s.value
    return out


def test_json_csv_and_prometheus_give_the_same_counts(tmp_path):
    """One run with a client and a warp made 30 ms slower every 25th refresh (each a known miss:
    the warp overran): the JSON summary, the CSV's rows and /metrics agree on every count; a stats
    query is not a client; each repeat has a cause and its pose-to-photon is the repeated image's
    sample to this refresh's photons (closed form from the CSV), never negative."""
    d = InProcessDaemon(tmp_path, frames=300, sets=SETS, metrics=True, prepare=_slow_every(SLOW_EVERY, 30)).start()
    stop = threading.Event()
    t = _client_thread(d.sock, stop)
    try:
        time.sleep(1.0)
        q = request_stats(d.sock)                    # a stats query mid-run: not a client
        assert q["clients"] == 1
        s = d.join()
        prom = _prometheus(f"http://127.0.0.1:{d.metrics.port}")
    finally:
        stop.set()
        t.join(30)
        d.close()
    r = d.records()
    shown = r["shown"]
    csv_counts = {k: int((shown == k).sum()) for k in ("new", "rewarp", "repeat", "black", "none")}
    assert s["shown"] == csv_counts and s["refreshes"] == len(shown) == 300
    assert s["missed"] == csv_counts["repeat"] >= 300 // SLOW_EVERY - 1     # every slow warp missed
    assert s["new_frames"] > 10
    causes = {k: int((r["miss_cause"] == k).sum()) for k in s["miss_causes"]}
    assert s["miss_causes"] == causes and sum(causes.values()) == s["missed"]
    assert causes["warp_overran"] >= 300 // SLOW_EVERY - 1
    assert ((r["miss_cause"] != "") == (shown == "repeat")).all()
    p = lambda name, **labels: prom[(name, tuple(sorted(labels.items())))]  # noqa: E731
    assert p("warpd_refreshes_total") == 300 and p("warpd_missed_total") == s["missed"]
    assert p("warpd_new_frames_total") == s["new_frames"] and p("warpd_rewarped_total") == s["rewarped"]
    assert p("warpd_faded_total") == s["faded"] and p("warpd_no_frame_total") == s["no_frame"]
    for k, v in csv_counts.items():
        assert p("warpd_shown_total", shown=k) == v
    for k, v in causes.items():
        assert p("warpd_miss_causes_total", cause=k) == v
    assert p("warpd_clients_connected_total") == s["clients_connected"] == 1      # the stats query was not one
    assert s["connections"] >= 2
    assert p("warpd_compositor_budget_seconds") == pytest.approx(s["comp_time_ms"] / 1e3, abs=1e-7)
    assert p("warpd_period_seconds") == pytest.approx(1 / HZ, abs=1e-9)
    assert p("warpd_warp_seconds_count") == int((r["warped"] >= 0).sum())
    assert p("warpd_pose_to_photon_seconds_count") == 33 * int((r["frame"] >= 0).sum())
    # pose-to-photon, recomputed from the CSV's own columns by the panel's closed form: 33 lines
    # evenly spaced over the panel's 64 scanlines (2 x 32 px, right to left), 0.5 ms vertical
    # blank, 1.05 ms photon delay; every line of a frame-mode image drawn from the one pose sample
    period = 1e9 / HZ
    pos = np.rint(np.linspace(0, 63, 33)).astype(np.int64)
    v = r["vsync"][:, None]
    v_next = v + np.rint(np.diff(np.r_[r["vsync"], r["vsync"][-1] + period]))[:, None].astype(np.int64)
    photon = v + 500_000 + (pos[None, :] * (v_next - v - 500_000)) // 64 + 1_050_000
    framed = r["frame"] >= 0
    want = (photon - r["pose_sample"][:, None]).mean(axis=1)
    np.testing.assert_allclose(r["p2p_mean"][framed], want[framed], atol=1.0)
    assert (r["p2p_mean"] >= 0).all()
    # a repeat shows an image complete before its vsync, drawn by an earlier refresh's warp: its
    # pose sample precedes the end of a warp that ended before this vsync
    rep = np.where((shown == "repeat") & framed)[0]
    assert len(rep) >= 300 // SLOW_EVERY - 1
    for i in rep:
        done = r["warp_end"][: i + 1][(r["warp_start"][: i + 1] >= 0) & (r["warp_end"][: i + 1] <= r["vsync"][i])]
        assert len(done) and r["pose_sample"][i] <= done.max(), i
    new = framed & (shown == "new")
    assert r["p2p_mean"][rep].mean() > r["p2p_mean"][new].mean() + 0.5 * period
    assert s["pose_to_photon_ms_by_shown"]["repeat"]["mean"] > s["pose_to_photon_ms_by_shown"]["new"]["mean"]


def _replay(records: dict, stats: dict, period_ns: float, delay_ns: int) -> list[str]:
    """Replay a daemon run's per-refresh records through a fresh frame pacer (built as the daemon
    builds it, seeded with its calibration): each refresh's predict(at predict_at) must give its
    recorded vsync and wake target, and after info(vsync, warp_end, warp_work, learned) its
    recorded budget. Returns the mismatches."""
    clock = VsyncClock(Fraction(HZ), stats["clock_phase_ns"])
    pacer = frame_pacer(period_ns, delay_ns)
    pacer.observe_work(stats["calibration_ns"])
    bad = []
    for i in np.where(records["predict_at"] >= 0)[0]:
        pred = pacer.predict(int(records["predict_at"][i]), clock)
        if (pred.desired_present_ns, pred.wake_up_ns) != (records["vsync"][i], records["wake_target"][i]):
            bad.append(f"row {i}: predicted {pred.desired_present_ns, pred.wake_up_ns}, recorded {records['vsync'][i], records['wake_target'][i]}")
        pacer.info(pred.frame_id, int(records["vsync"][i]), int(records["warp_end"][i]), int(records["warp_work"][i]),
                   learn_work=bool(records["warped"][i] >= 0))
        if pacer.comp_time_ns != records["comp_time"][i]:
            bad.append(f"row {i}: budget {pacer.comp_time_ns}, recorded {records['comp_time'][i]}")
    return bad


def _padded(ms: float, break_report: bool = False):
    """Warps padded by ``ms`` (so the pacer's need, 1.2 x the warp, is above its 10 % floor and
    the budget moves), every 25th 30 ms more; ``break_report``: the daemon tells its pacer
    ``info(..., warp_start, 0)`` instead of what happened."""
    def prepare(d):
        warp = d._warp_refresh
        count = {"k": 0}

        def padded(frame, k, v, v_next):
            count["k"] += 1
            time.sleep((ms + (30 if count["k"] % 25 == 0 else 0)) / 1e3)
            return warp(frame, k, v, v_next)

        d._warp_refresh = padded
        d.loop.show.warp = padded
        if break_report:
            info = d.pacer.info
            d.pacer.info = lambda fid, desired, actual, work, learn_work=True: info(fid, desired, actual - work, 0, learn_work)
    return prepare


@pytest.mark.parametrize("broken", [False, True])
def test_a_daemon_run_replays_through_the_pacer_exactly(tmp_path, broken):
    """The records of a run with a client (warps of 2 ms + the GL work, some 30 ms: misses) replay
    through the pacer to every wake target and budget exactly; a daemon that breaks its report to
    the pacer (``info(..., warp_start, 0)``, the negative control) does not."""
    d = InProcessDaemon(tmp_path, frames=240, sets=SETS, prepare=_padded(2.0, broken)).start()
    stop = threading.Event()
    t = _client_thread(d.sock, stop)
    try:
        s = d.join()
    finally:
        stop.set()
        t.join(30)
    r = d.records()
    assert (r["warped"] >= 0).sum() > 20                      # client frames were warped
    if not broken:      # the budget moved (a pacer told nothing happened may keep it still)
        assert len(set(r["comp_time"])) >= 2
    bad = _replay(r, s, d.display.period_ns, d.display.timing.delay_ns)
    if broken:
        assert len(bad) > 10
    else:
        assert bad == []


def _smoothed(took_ns: np.ndarray) -> np.ndarray:
    """The daemon's smoothed client frame time before each frame (warp.pacing's smoothing) of
    frame times ``took_ns``: entry i from frames 0 .. i - 1 (entry 0: nothing yet, 0)."""
    out, est = np.zeros(len(took_ns)), 0.0
    for i, t in enumerate(took_ns):
        out[i] = est
        est = t if i == 0 else (1 - CLIENT_TIME_SMOOTHING) * est + CLIENT_TIME_SMOOTHING * t
    return out


def _wake_to_display(tmp_path, work_ms: float, old_estimate: bool = False) -> tuple[float, float, float]:
    """(median wake-to-display of a client with ``work_ms`` of work; the bounds of what the daemon
    should have given it, medians frame by frame), ms. What it should have given a frame: the
    client's time from the ``wakeTime`` it was given to its END_FRAME (its work, its calls to the
    daemon and how late the OS woke it: what the daemon times, from the wake-up it gave),
    smoothed over the earlier frames as the daemon smooths it, + the compositor budget the
    daemon's records held when the client asked (the ``comp_time`` of the last refresh done
    before its WAIT_FRAME: the budget moves with the warps) + the pacer's margin + the client
    margin + vsync-to-display. The daemon sees the END_FRAME between its sending and its answer:
    the two bound the frame time it measured (on a loaded machine the answer may wait for a warp).
    The daemon is ``warpd serve`` in its own process, as a user runs it."""
    from warp.daemon import load_display

    prelude = ("import warp.daemon.clients as c\n"
               "c.ClientService._client_woke = lambda self, grant: grant.issued_ns") if old_estimate else None
    d = ServeProcess(tmp_path, *[x for s in SETS for x in ("--set", s)], prelude=prelude).wait_ready()
    try:
        got = np.array(run_client(d.sock, 90, work_ms), dtype=np.int64)
    finally:
        d.stop()
    rec = d.records()
    display = load_display("dk2", SETS)
    done = rec["warp_end"] >= 0
    ends, budgets = rec["warp_end"][done], rec["comp_time"][done]
    asked = np.searchsorted(ends, got[:, 3], side="right") - 1   # the last refresh done before each WAIT_FRAME
    assert (asked >= 0).all()
    timing, period = display.timing, int(round(display.period_ns))
    to_display = timing.photon_ns(period, 2 * period, timing.lines // 2) - period
    base = budgets[asked] + 2 * 1_000_000 + to_display            # budget + pacer margin + client margin
    low = base + _smoothed(got[:, 1] + got[:, 5])                 # the frame time from wakeTime to END_FRAME sent ...
    high = base + _smoothed(got[:, 1] + got[:, 2])                # ... and to END_FRAME answered
    last = slice(-40, None)
    assert np.median(got[last, 2]) / 1e6 >= work_ms               # its work is in its own frame time
    return tuple(float(np.median(x[last])) / 1e6 for x in (got[:, 0], low, high))


@pytest.mark.parametrize("work_ms", [2.0, 4.0, 8.0])
def test_clients_are_paced_from_their_wake_up(tmp_path, work_ms):
    """A client doing ``work_ms`` after its wait returns gets predictedDisplayTime - wakeTime
    of its time from the wake-up to its frame delivered + the compositor budget + margins +
    vsync-to-display (Monado's u_pacing_app times a client from its wake-up too), within 0.5 ms
    of the bounds the client's own clock puts on it."""
    got, low, high = _wake_to_display(tmp_path, work_ms)
    assert low - 0.5 <= got <= high + 0.5, (got, low, high)


def test_timing_from_the_answer_counts_the_sleep_as_work(tmp_path):
    """Negative control: the old estimate (FRAME_TIMING answer to END_FRAME, which includes the
    sleep until wakeTime) settles a 2 ms client a refresh or more from its prediction."""
    got, low, high = _wake_to_display(tmp_path, 2.0, old_estimate=True)
    assert got - high > 2.0, (got, low, high)
