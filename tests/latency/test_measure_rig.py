"""vr-latency measure-rig: recordings synthesised with a known delay and noise, from a file and
over a real pseudo-terminal pair; the negative control (a threshold on angular speed against a
threshold on brightness); bad input."""

from __future__ import annotations

import json
import os
import threading
import time

import numpy as np
import pytest

from latency import rig
from latency.onsets import align, stats_ms
from tests.latency.measure_synth import Moves, rig_lines

DELAY_S = 0.0371
JSON_KEYS = {"events", "onset_latency_ms", "xcorr_latency_ms", "samples", "rate_hz", "model", "model_difference_ms"}


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    rng = np.random.default_rng(7)
    moves = Moves.make(20.0, rng)
    # the rig's 32-bit microsecond counter wraps 5 s into the recording
    lines = rig_lines(moves, 20.0, DELAY_S, rng, start_us=(1 << 32) - 5_000_000)
    path = tmp_path_factory.mktemp("rig") / "rig.csv"
    path.write_text("# a synthetic rig, 1 kHz\n" + "\n".join(lines) + "\n")
    return moves, lines, path


def test_recovers_the_delay_from_a_file(recording, cli):
    moves, lines, path = recording
    rc, out, err = cli("measure-rig", str(path), "--json")
    assert rc == 0, err
    j = json.loads(out)
    assert set(j) == JSON_KEYS
    assert set(j["onset_latency_ms"]) == {"p50", "mean", "std", "min", "max"}
    assert j["samples"] == len(lines) and j["rate_hz"] == pytest.approx(1000.0, rel=1e-3)
    # every movement is found: one onset per turn
    assert j["events"] == moves.starts_s.size
    assert j["onset_latency_ms"]["p50"] == pytest.approx(DELAY_S * 1e3, abs=1.0)
    assert j["onset_latency_ms"]["mean"] == pytest.approx(DELAY_S * 1e3, abs=1.0)
    assert j["xcorr_latency_ms"] == pytest.approx(DELAY_S * 1e3, abs=0.5)
    assert j["model"]["pipeline"] == "warpd"
    assert j["model_difference_ms"] == pytest.approx(j["onset_latency_ms"]["mean"] - j["model"]["measured_latency_ms"]["mean"], abs=1e-3)


def test_motion_onsets_are_the_closed_form_crossings(recording):
    moves, _lines, path = recording
    a, axis = rig.measure(rig.read_file(str(path)))
    assert axis == "y"
    # the recording's clock starts at its first sample, t = 0 of the synthesis (give or take its 30 us jitter)
    truth = np.array([moves.crossing_s(k, a.threshold) for k in range(moves.starts_s.size)]) * 1e9
    np.testing.assert_allclose(a.motion_onsets_ns, truth, atol=1.5e6)      # within 1.5 samples
    # each movement's latency: the photodiode's noise (1.5 counts, 0.125 deg) over the turn's
    # speed at the threshold (50-90 deg/s) blurs each display onset by ~2 ms (1 sigma)
    np.testing.assert_allclose(a.latencies_ns, DELAY_S * 1e9, atol=5e6)
    assert abs(np.mean(a.latencies_ns) - DELAY_S * 1e9) < 1e6


def _naive_latencies(t_ns, rate_dps, brightness, speed_dps=20.0, fraction=0.1):
    """The negative control: onset where the gyro's speed first exceeds ``speed_dps``, against where
    the brightness first departs from rest by ``fraction`` of its range: not the same quantity."""
    span = np.percentile(brightness, 99) - np.percentile(brightness, 1)
    out, i = [], 0
    fast = np.abs(rate_dps) > speed_dps
    while True:
        moving = np.flatnonzero(fast[i:])
        if moving.size == 0:
            break
        m = i + int(moving[0])
        rest = np.median(brightness[max(0, m - 50):m])
        d = m + int(np.flatnonzero(np.abs(brightness[m:] - rest) > fraction * span)[0])
        out.append(t_ns[d] - t_ns[m])
        i = m + 400
    return np.asarray(out)


def test_negative_control_speed_threshold_against_brightness_threshold_is_biased(recording):
    _moves, _lines, path = recording
    rec = rig.read_file(str(path))
    naive = _naive_latencies(rec.t_ns, rec.gyro_dps[:, 1] - 0.8, rec.brightness)
    good, _ = rig.measure(rec)
    # like with like recovers the delay; the unlike thresholds are tens of ms off
    assert abs(np.median(good.latencies_ns) / 1e6 - DELAY_S * 1e3) < 1.0
    assert np.median(naive) / 1e6 - DELAY_S * 1e3 > 20.0


def test_the_same_analysis_on_a_display_that_is_not_delayed():
    """A negative control of the analysis itself: zero delay reads zero, not the other test's figure."""
    rng = np.random.default_rng(2)
    moves = Moves.make(10.0, rng)
    rec = rig.parse_lines(rig_lines(moves, 10.0, 0.0, rng), "zero")
    a, _ = rig.measure(rec)
    assert abs(stats_ms(a.latencies_ns)["p50"]) < 1.0 and abs(a.xcorr_lag_ns) < 0.5e6


def test_fast_and_line_by_line_parsers_agree(recording):
    _moves, lines, path = recording
    fast = rig.parse_bytes(path.read_bytes(), "f")
    slow = rig.parse_lines(["# c", *lines], "f")
    np.testing.assert_array_equal(fast.t_ns, slow.t_ns)
    np.testing.assert_array_equal(fast.gyro_dps, slow.gyro_dps)
    np.testing.assert_array_equal(fast.brightness, slow.brightness)
    assert fast.t_ns[0] == 0 and np.all(np.diff(fast.t_ns) > 0)     # unwrapped across 2^32 us


@pytest.mark.parametrize("bad, where, what", [
    ("1000,1,2,3", "line 3", "4 fields"),
    ("1000,1,2,x,5", "line 3", "not numbers"),
    ("1000,1,2,3,2000", "line 3", "brightness 0 to 1023"),
    ("1,1,2,3,5", "line 3", "does not follow"),
])
def test_bad_lines_name_the_line(tmp_path, cli, bad, where, what):
    p = tmp_path / "bad.csv"
    p.write_text(f"# rig\n2000000,0,0,0,500\n{bad}\n2002000,0,0,0,500\n")
    rc, out, err = cli("measure-rig", str(p))
    assert rc == 2 and out == ""
    assert err.count("\n") == 1 and err.startswith(f"error: {p}: {where}") and what in err


def test_no_movement_is_one_line(tmp_path, cli):
    p = tmp_path / "still.csv"
    rng = np.random.default_rng(1)
    p.write_text("".join(f"{1000 * i},{rng.normal(0, 0.3):.3f},0.1,0,{500 + int(rng.integers(0, 3))}\n" for i in range(3000)))
    rc, _out, err = cli("measure-rig", str(p))
    assert rc == 2 and err.count("\n") == 1 and "no movement onset" in err


@pytest.mark.parametrize("path, what", [("/nonexistent/rig.csv", "no such file"), ("/", "is a directory")])
def test_missing_source(cli, path, what):
    rc, _out, err = cli("measure-rig", path)
    assert rc == 2 and what in err and err.count("\n") == 1


# ---------------------------------------------------------------------------- over a real pty

def _send(fd: int, data: bytes, chunk: int = 4096, pause_s: float = 0.001, after_s: float = 0.3) -> threading.Thread:
    """Write ``data`` to the pty's master from a thread, starting ``after_s`` from now (once the
    command has opened the port: pyserial's open flushes what came before), until it is all
    written or the thread's ``stop`` is set."""
    os.set_blocking(fd, False)   # a reader that stopped early must not leave this thread blocked

    stop = threading.Event()

    def run():
        time.sleep(after_s)
        deadline = time.monotonic() + 60
        i = 0
        while i < len(data) and time.monotonic() < deadline and not stop.is_set():
            try:
                i += os.write(fd, data[i:i + chunk])
            except BlockingIOError:
                pass
            time.sleep(pause_s)

    t = threading.Thread(target=run, daemon=True)
    t.stop = stop              # set it once the reader is done: what it did not read is not sent
    t.start()
    return t


def test_over_a_pty_with_a_cut_first_line_and_record(recording, pty_pair, tmp_path, cli):
    moves, lines, _ = recording
    master, name = pty_pair
    rec_path = tmp_path / "kept.csv"
    # the connection starts in the middle of a line (or later: pyserial's open drops what came
    # before it, and under load the command may open the port after the first lines were sent)
    sent = lines[:14_000]
    data = ("234,0.1,0.2,512\n# rig v1, 1 kHz\n" + "\n".join(sent) + "\n").encode()
    writer = _send(master, data)
    rc, out, err = cli("measure-rig", f"serial:{name}", "--seconds", "6", "--record", str(rec_path), "--json",
                       "--timeout", "5")
    writer.stop.set()
    writer.join()
    assert rc == 0, err
    j = json.loads(out)
    assert j["onset_latency_ms"]["p50"] == pytest.approx(DELAY_S * 1e3, abs=1.0)
    kept = rec_path.read_text().splitlines()
    stream = ["234,0.1,0.2,512", "# rig v1, 1 kHz", *sent]
    # what was read, as read: from the first (cut) line on, a contiguous stretch of the stream
    i = stream.index(kept[1])
    assert stream[i - 1].endswith(kept[0]) and kept[1:] == stream[i:i + len(kept) - 1]
    n = sum(1 for line in kept[1:] if not line.startswith("#"))
    assert j["samples"] in (n, n + 1)          # the first line counts if the cut fell between lines
    assert 5_900 <= j["samples"] <= 6_100     # stopped by the rig's own clock at 6 s
    assert not (tmp_path / "kept.csv.partial").exists()


@pytest.mark.parametrize("tail, what", [(b"", "the rig stopped sending"), (b"12,zz,1,2,3\n", "not numbers"),
                                        (b"\x01\x02" * 200, "garbage")])
def test_a_rig_that_stops_or_sends_garbage_keeps_the_record(recording, pty_pair, tmp_path, cli, tail, what):
    _moves, lines, _ = recording
    master, name = pty_pair
    rec_path = tmp_path / "kept.csv"
    sent = lines[:2000]
    writer = _send(master, ("\n".join(sent) + "\n").encode() + tail)
    t0 = time.monotonic()
    rc, out, err = cli("measure-rig", f"serial:{name}", "--seconds", "60", "--record", str(rec_path), "--timeout", "2")
    writer.join()
    assert time.monotonic() - t0 < 30             # no hang (the port times out after 2 s)
    assert rc == 2 and out == "" and err.count("\n") == 1 and err.startswith(f"error: serial:{name}")
    assert what in err
    kept = rec_path.read_text().splitlines()
    assert kept[:2000] == sent                   # everything read was kept


def test_serial_port_that_does_not_exist(cli, tmp_path):
    rc, _out, err = cli("measure-rig", "serial:/dev/nonexistent-rig", "--record", str(tmp_path / "r.csv"))
    assert rc == 2 and err.count("\n") == 1 and "serial:/dev/nonexistent-rig" in err


def test_plot_is_written(recording, cli, tmp_path):
    _moves, _lines, path = recording
    png = tmp_path / "rig.png"
    rc, out, err = cli("measure-rig", str(path), "--plot", str(png))
    assert rc == 0, err
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "measured onset latency" in out and "model: warpd" in out
    assert max(len(line) for line in out.splitlines()) <= 80


def test_align_rejects_a_display_that_never_changes():
    t = np.arange(1000, dtype=np.int64) * 1_000_000
    with pytest.raises(Exception, match="display signal never changes"):
        align(t, np.sin(t * 1e-9), np.full(1000, 3.0))


def test_help_text_lines(capsys, monkeypatch):
    from latency.cli import main

    monkeypatch.setenv("COLUMNS", "80")
    for command in ("measure-rig", "measure-video"):
        with pytest.raises(SystemExit):
            main([command, "--help"])
        out = capsys.readouterr().out
        assert "examples:" in out and f"vr-latency {command} " in out
        assert max(len(line) for line in out.splitlines()) <= 80, [line for line in out.splitlines() if len(line) > 80]
