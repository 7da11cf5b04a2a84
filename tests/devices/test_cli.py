"""vr-trace: every subcommand end to end on real files, --help, JSON shapes, one-line errors."""

import json
import subprocess
import sys
import types
from pathlib import Path

import numpy as np
import pytest

import devices
from devices.cli import main, plot_panels, trace_info
from devices.readers import load_trace
from devices.sources import SourceSpecError, open_source, parse_serial_spec
from devices.trace_format import Trace, empty_rows, write_trace

SUBCOMMANDS = ["info", "fuse", "convert", "plot", "predict-error", "record", "replay", "devices"]


@pytest.mark.parametrize("cmd", SUBCOMMANDS)
def test_help(cmd: str, capsys) -> None:
    assert main([cmd, "--help"]) == 0
    out = capsys.readouterr().out
    assert out.startswith(f"usage: vr-trace {cmd}") and "options:" in out
    examples = out.partition("\nexamples:\n")[2]
    assert examples.count(f"  vr-trace {cmd}") >= 2  # every subcommand teaches by example


def test_top_level_help_lists_commands(capsys) -> None:
    assert main(["--help"]) == 0
    out = capsys.readouterr().out
    assert all(c in out for c in SUBCOMMANDS)


def test_info_json_keys(data_dir: Path, capsys) -> None:
    assert main(["info", str(data_dir / "corbillon-synthetic.txt"), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert {"samples", "duration_s", "rate_hz", "gaps", "angular_velocity_deg_s"} <= set(info)
    assert set(info["rate_hz"]) >= {"median", "spread"}
    assert info["gaps"]["count"] == 2 and info["gaps"]["longest_s"] > 0.25
    assert info["rate_hz"]["median"] == pytest.approx(30.0, rel=0.05)
    assert info["angular_velocity_deg_s"]["p99"] == pytest.approx(60.0, rel=0.05)
    assert set(info["angular_velocity_deg_s"]) == {"peak", "p99"}


def test_info_text(data_dir: Path, capsys) -> None:
    assert main(["info", str(data_dir / "xio-excerpt.csv")]) == 0
    out = capsys.readouterr().out
    assert "samples      300" in out and "imu trace (xio)" in out


def _pose_trace(t_ns, yaw_rad) -> Trace:
    rows = empty_rows("pose", len(t_ns))
    rows["t_ns"] = t_ns
    rows["qy"], rows["qw"] = np.sin(np.asarray(yaw_rad) / 2), np.cos(np.asarray(yaw_rad) / 2)
    return Trace("pose", rows, {}, "mem")


# median spacing 10.079333 ms, so the threshold (3 x median) is 30.237999 ms
SPACING_NS = 10_079_333


@pytest.mark.parametrize("gap_ns, line", [
    (30_239_000, "gaps         1 longer than 30.238 ms (3 x the median spacing), longest 30.239 ms"),
    (30_238_100, "gaps         1 longer than 30.2380 ms (3 x the median spacing), longest 30.2381 ms"),
    (90_000_000, "gaps         1 longer than 30.2 ms (3 x the median spacing), longest 90.0 ms"),
    (SPACING_NS, "gaps         no gaps (none longer than 30.2 ms = 3 x the median spacing)"),
])
def test_info_gaps_say_the_rule_with_enough_digits(tmp_path: Path, capsys, gap_ns: int, line: str) -> None:
    steps = [SPACING_NS] * 20
    steps[10] = gap_ns
    t = np.concatenate([[0], np.cumsum(steps)])
    path = tmp_path / "t.csv"
    write_trace(_pose_trace(t, np.zeros(len(t))), path)
    assert main(["info", str(path)]) == 0
    assert "  " + line in capsys.readouterr().out.splitlines()
    gaps = trace_info(load_trace(path))["gaps"]
    assert gaps["threshold_s"] == pytest.approx(3 * SPACING_NS * 1e-9, abs=1e-9)
    assert gaps["count"] == (gap_ns > 3 * SPACING_NS)
    assert "3 x the median spacing" in gaps["rule"]


def test_plot_unwraps_yaw_and_names_its_axes(data_dir: Path) -> None:
    """A steady turn through 400 degrees plots as one straight yaw line, no ±180 jump."""
    t = np.arange(401) * 10_000_000
    panels, note = plot_panels(_pose_trace(t, np.radians(np.arange(401.0))))
    label, values, names = panels[0]
    assert names[0].startswith("yaw")
    np.testing.assert_allclose(values[:, 0] - values[0, 0], np.arange(401.0), atol=1e-9)
    assert "OpenXR" in note
    _, imu_note = plot_panels(load_trace(data_dir / "xio-excerpt.csv"))
    assert "OpenXR" in imu_note and "not the file's" in imu_note


def test_predict_error_json_shape(data_dir: Path, capsys) -> None:
    assert main(["predict-error", str(data_dir / "corbillon-synthetic.txt"), "--horizon-ms", "20", "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert list(res) == ["horizon_ms", "hold", "predicted"]
    assert res["horizon_ms"] == 20
    for k in ("hold", "predicted"):
        assert list(res[k]) == ["p50", "p95", "p99"]
    assert res["predicted"]["p50"] < res["hold"]["p50"]


def test_fuse_then_predict_text(data_dir: Path, tmp_path: Path, capsys) -> None:
    out = tmp_path / "poses.csv"
    assert main(["fuse", str(data_dir / "xio-excerpt.csv"), "--out", str(out)]) == 0
    poses = load_trace(out)
    assert poses.kind == "pose" and len(poses) == 300
    assert main(["predict-error", str(out), "--horizon-ms", "30"]) == 0
    assert "predicted" in capsys.readouterr().out


@pytest.mark.parametrize("name", ["xio-excerpt.csv", "euroc-imu-synthetic.csv", "corbillon-synthetic.txt"])
@pytest.mark.parametrize("suffix", [".csv", ".npz"])
def test_convert(data_dir: Path, tmp_path: Path, name: str, suffix: str) -> None:
    out = tmp_path / f"out{suffix}"
    assert main(["convert", str(data_dir / name), str(out)]) == 0
    a, b = load_trace(data_dir / name), load_trace(out)
    np.testing.assert_array_equal(a.t_ns, b.t_ns)
    np.testing.assert_allclose(a.data.tolist(), b.data.tolist(), equal_nan=True)


@pytest.mark.parametrize("name", ["xio-excerpt.csv", "corbillon-synthetic.txt"])
def test_plot_writes_png(data_dir: Path, tmp_path: Path, name: str) -> None:
    out = tmp_path / "p.png"
    assert main(["plot", str(data_dir / name), "--out", str(out)]) == 0
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_record_from_trace(data_dir: Path, tmp_path: Path) -> None:
    out = tmp_path / "rec.npz"
    assert main(["record", str(data_dir / "xio-excerpt.csv"), "--out", str(out), "--fast", "--samples", "50"]) == 0
    assert len(load_trace(out)) == 50


def _write_bad(tmp_path: Path) -> Path:
    p = tmp_path / "bad.csv"
    p.write_text("t_ns,gx,gy,gz,ax,ay,az\n0,0,0,0,0,9.8,0\n10,0,0,zz,0,9.8,0\n")
    return p


@pytest.mark.parametrize("argv", [
    ["info", "{bad}"], ["fuse", "{bad}", "--out", "{tmp}/o.csv"], ["convert", "{bad}", "{tmp}/o.csv"],
    ["plot", "{bad}", "--out", "{tmp}/o.png"], ["predict-error", "{bad}", "--horizon-ms", "10"],
    ["record", "{bad}", "--out", "{tmp}/o.csv"], ["replay", "{bad}"],
])
def test_bad_rows_are_one_line_errors(tmp_path: Path, argv: list[str], capsys) -> None:
    bad = _write_bad(tmp_path)
    args = [a.format(bad=bad, tmp=tmp_path) for a in argv]
    assert main(args) == 2
    err = capsys.readouterr().err
    assert err == f"error: {bad}:3: field 4 is not a number: 'zz'\n"
    assert not list(tmp_path.glob("o.*"))


def test_record_names_an_unknown_tracker_kind(tmp_path: Path, capsys) -> None:
    """'bogus:thing' is a kind of tracker m2p does not know, not a missing file; a file whose
    name has a colon is still a trace."""
    assert main(["record", "bogus:thing", "--out", str(tmp_path / "o.csv")]) == 2
    err = capsys.readouterr().err
    assert err == ("error: bogus:thing: unknown tracker kind 'bogus': a source is dk1, dk2, "
                   "serial:URL?framing=teapot|hatire, or a trace file\n")
    assert main(["record", str(tmp_path / "missing.csv"), "--out", str(tmp_path / "o.csv")]) == 2
    assert "no such file" in capsys.readouterr().err            # a plain missing file still says so
    assert not list(tmp_path.glob("o.*"))


XIO = "{data}/xio-excerpt.csv"


@pytest.mark.parametrize("argv, expected", [
    (["predict-error", XIO, "--horizon-ms", "1e300"], "error: --horizon-ms: must be > 0 and at most 60000 ms, got 1e+300"),
    (["predict-error", XIO, "--horizon-ms", "0"], "error: --horizon-ms: must be > 0 and at most 60000 ms, got 0"),
    (["predict-error", XIO, "--horizon-ms", "nan"], "error: --horizon-ms: must be > 0"),
    (["predict-error", XIO, "--horizon-ms", "20", "--smooth-ms", "nan"], "error: --smooth-ms: must be >= 0"),
    (["predict-error", XIO, "--horizon-ms", "20", "--smooth-ms", "-1"], "error: --smooth-ms: must be >= 0 (0 = no smoothing), got -1"),
    (["replay", XIO, "--speed", "0", "--samples", "3"], "error: --speed: must be between 0.001 and 1e+06 (1 = real time), got 0"),
    (["replay", XIO, "--speed", "1e-300", "--samples", "3"], "error: --speed: must be between 0.001"),
    (["replay", XIO, "--speed", "nan"], "error: --speed: must be between 0.001"),
    (["replay", XIO, "--samples", "0"], "error: --samples: must be >= 1, got 0"),
    (["replay", XIO, "--samples", "-1"], "error: --samples: must be >= 1, got -1"),
    (["record", XIO, "--out", "{tmp}/o.csv", "--fast", "--samples", "0"], "error: --samples: must be >= 1, got 0"),
    (["record", XIO, "--out", "{tmp}/o.csv", "--fast", "--duration", "nan"], "error: --duration: must be > 0 s, got nan"),
    (["record", XIO, "--out", "{tmp}/o.csv", "--fast", "--duration", "-1"], "error: --duration: must be > 0 s, got -1"),
    (["record", XIO, "--out", "{tmp}/o.csv", "--speed", "-1"], "error: --speed: must be between 0.001"),
    (["convert", XIO, ""], "error: output: empty file name"),
    (["fuse", XIO, "--out", ""], "error: output: empty file name"),
    (["record", XIO, "--out", "{tmp}", "--fast"], "error: {tmp}: is a directory; name a file to record to"),
    (["record", XIO, "--out", "{tmp}/missing/o.csv", "--fast"], "error: {tmp}/missing/o.csv: cannot write here"),
    (["record", "serial:loop://?framing=teapot&baudrate=abc", "--out", "{tmp}/o.csv", "--duration", "1"],
     "error: serial loop://?baudrate=abc (teapot): cannot open: pyserial rejects the URL"),
])
def test_bad_option_values_are_one_line_and_write_nothing(data_dir: Path, tmp_path: Path, argv: list[str],
                                                          expected: str, capsys) -> None:
    fill = {"data": data_dir, "tmp": tmp_path}
    assert main([a.format(**fill) for a in argv]) == 2
    cap = capsys.readouterr()
    assert cap.err.startswith(expected.format(**fill)) and cap.err.count("\n") == 1
    assert cap.out == ""  # checked before anything (a CSV header) is written
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("argv", [
    ["record", "{inp}", "--out", "{out}", "--fast", "--samples", "5"],
    ["record", "{inp}.partial", "--out", "{inp}", "--fast"],  # the recorder's temporary name
    ["fuse", "{inp}", "--out", "{out}"],
    ["convert", "{inp}", "{out}"],
    ["plot", "{inp}", "--out", "{out}"],
])
@pytest.mark.parametrize("link", [False, True])
def test_output_that_is_the_input_is_refused(data_dir: Path, tmp_path: Path, argv: list[str], link: bool,
                                             capsys) -> None:
    original = (data_dir / "xio-excerpt.csv").read_bytes()
    inp = tmp_path / "victim.csv"
    inp.write_bytes(original)
    (tmp_path / "victim.csv.partial").write_bytes(original)
    out = inp
    if link:  # another name for the same file
        out = tmp_path / "alias.csv"
        out.symlink_to(inp)
    assert main([a.format(inp=inp, out=out) for a in argv]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and "is the input file" in err and err.count("\n") == 1
    assert inp.read_bytes() == original and (tmp_path / "victim.csv.partial").read_bytes() == original


@pytest.mark.parametrize("argv, out, written_as", [
    (["convert", XIO, "{tmp}/o.json"], "o.json", "m2p CSV (a name ending in .csv or .npz would say so)"),
    (["fuse", XIO, "--out", "{tmp}/o.txt"], "o.txt", "m2p CSV (a name ending in .csv or .npz would say so)"),
    (["record", XIO, "--out", "{tmp}/o", "--fast", "--samples", "3"], "o", "m2p CSV (a name ending in .csv or .npz would say so)"),
    (["plot", XIO, "--out", "{tmp}/o.txt"], "o.txt", "PNG (a name ending in .png would say so)"),
])
def test_output_named_unlike_its_content_gets_a_note(data_dir: Path, tmp_path: Path, argv: list[str], out: str,
                                                     written_as: str, capsys) -> None:
    assert main([a.format(data=data_dir, tmp=tmp_path) for a in argv]) == 0
    assert f"note: {tmp_path / out}: written as {written_as}\n" in capsys.readouterr().err
    assert (tmp_path / out).is_file()


@pytest.mark.parametrize("argv, expected", [
    (["info"], "error: vr-trace info: the following arguments are required: trace\n"),
    (["predict-error", "x.csv", "--horizon-ms", "soon"], "error: vr-trace predict-error: argument --horizon-ms: invalid float value: 'soon'\n"),
    (["frobnicate"], "error: vr-trace: argument COMMAND: invalid choice: 'frobnicate'"),
])
def test_usage_errors_are_one_line(argv: list[str], expected: str, capsys) -> None:
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith(expected) and err.count("\n") == 1


def test_time_order_and_repair_flag(tmp_path: Path, capsys) -> None:
    p = tmp_path / "t.csv"
    p.write_text("t_ns,qx,qy,qz,qw\n0,0,0,0,1\n5,0,0,0,1\n5,0,0,0,1\n9,0,0,0,1\n")
    assert main(["info", str(p)]) == 2
    assert capsys.readouterr().err.startswith(f"error: {p}:4: timestamp repeats")
    assert main(["info", str(p), "--repair-time", "--json"]) == 0
    cap = capsys.readouterr()
    assert json.loads(cap.out)["samples"] == 3
    assert cap.err.startswith("repaired: dropped 1 samples")


def test_fuse_rejects_pose_trace(data_dir: Path, tmp_path: Path, capsys) -> None:
    assert main(["fuse", str(data_dir / "corbillon-synthetic.txt"), "--out", str(tmp_path / "o.csv")]) == 2
    assert "needs an IMU trace" in capsys.readouterr().err


def test_no_traceback_unless_debug(tmp_path: Path) -> None:
    bad = _write_bad(tmp_path)
    plain = subprocess.run([sys.executable, "-m", "devices", "info", str(bad)], capture_output=True, text=True)
    assert plain.returncode == 2 and "Traceback" not in plain.stderr
    assert plain.stderr.strip() == f"error: {bad}:3: field 4 is not a number: 'zz'"
    debug = subprocess.run([sys.executable, "-m", "devices", "info", str(bad), "--debug"],
                           capture_output=True, text=True)
    assert debug.returncode == 2 and "Traceback" in debug.stderr


def test_devices_lists_hid_and_serial(monkeypatch, capsys) -> None:
    fake_rift = types.SimpleNamespace(enumerate_trackers=lambda: [{"model": "dk2", "path": "1-2:1.0", "serial": "X1"}])
    monkeypatch.setattr(devices, "rift", fake_rift, raising=False)
    monkeypatch.setitem(sys.modules, "devices.rift", fake_rift)
    from serial.tools import list_ports

    port = types.SimpleNamespace(device="/dev/ttyUSB7", description="CP2102", hwid="USB VID:PID=10C4:EA60")
    monkeypatch.setattr(list_ports, "comports", lambda: [port])
    assert main(["devices", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["hid"][0]["model"] == "dk2" and out["serial"][0]["device"] == "/dev/ttyUSB7"
    assert main(["devices"]) == 0
    text = capsys.readouterr().out
    assert "model=dk2" in text and "/dev/ttyUSB7  CP2102" in text


@pytest.mark.parametrize("spec, url, framing", [
    ("serial:/dev/ttyUSB0?framing=teapot", "/dev/ttyUSB0", "teapot"),
    ("serial:loop://?framing=hatire", "loop://", "hatire"),
    ("serial:socket://localhost:7777?logging=debug&framing=hatire", "socket://localhost:7777?logging=debug", "hatire"),
])
def test_parse_serial_spec(spec: str, url: str, framing: str) -> None:
    assert parse_serial_spec(spec) == (url, framing)


@pytest.mark.parametrize("spec", ["serial:/dev/ttyUSB0", "serial:/dev/ttyUSB0?framing=xml", "serial:?framing=teapot"])
def test_bad_serial_spec(spec: str) -> None:
    with pytest.raises(SourceSpecError):
        parse_serial_spec(spec)


@pytest.mark.parametrize("spec, call", [
    ("dk1", ("rift", "dk1")), ("dk2", ("rift", "dk2")),
    ("serial:loop://?framing=teapot", ("serial", "loop://", "teapot")),
])
def test_open_source_dispatches_to_drivers(monkeypatch, spec: str, call: tuple) -> None:
    calls: list[tuple] = []
    rift = types.SimpleNamespace(open_tracker=lambda model, path=None: calls.append(("rift", model)) or "src")
    ser = types.SimpleNamespace(open_serial_source=lambda url, framing: calls.append(("serial", url, framing)) or "src")
    for name, mod in (("rift", rift), ("serial_imu", ser)):
        monkeypatch.setattr(devices, name, mod, raising=False)
        monkeypatch.setitem(sys.modules, f"devices.{name}", mod)
    assert open_source(spec) == "src"
    assert calls == [call]


def test_record_from_a_live_source(monkeypatch, tmp_path: Path) -> None:
    """record SOURCE goes through the same factory: a fake driver yielding pose samples."""
    from devices.replay import ReplaySource
    from devices.trace_format import Trace

    rows = empty_rows("pose", 10)
    rows["t_ns"] = np.arange(10) * 1000
    rows["qw"] = 1.0
    ser = types.SimpleNamespace(open_serial_source=lambda url, framing: ReplaySource(Trace("pose", rows), fast=True))
    monkeypatch.setattr(devices, "serial_imu", ser, raising=False)
    monkeypatch.setitem(sys.modules, "devices.serial_imu", ser)
    out = tmp_path / "s.csv"
    assert main(["record", "serial:loop://?framing=teapot", "--out", str(out)]) == 0
    trace = load_trace(out)
    assert trace.kind == "pose" and len(trace) == 10 and trace.meta["source"] == "serial:loop://?framing=teapot"


def test_record_from_serial_over_a_pty(tmp_path: Path, pty_pair) -> None:
    """vr-trace record through the real serial driver: teapot packets (a 90 degree turn about
    one axis) with some garbage, written into a pseudo-terminal until the recording is done."""
    import os
    import struct
    import threading

    master, name = pty_pair
    s = 2 ** -0.5
    done = threading.Event()

    def feed() -> None:
        i = 0
        while not done.is_set():
            frame = struct.pack(">2s4hBB2s", b"$\x02", *(int(round(v * 16384)) for v in (s, 0.0, 0.0, s)),
                                0, i % 256, b"\r\n")
            os.write(master, (b"\x00garb" if i % 7 == 3 else b"") + frame)
            i += 1
            done.wait(0.005)

    th = threading.Thread(target=feed)
    out = tmp_path / "serial.csv"
    try:
        th.start()
        rc = main(["record", f"serial:{name}?framing=teapot", "--out", str(out), "--samples", "10"])
    finally:
        done.set()
        th.join(5)
    assert rc == 0
    trace = load_trace(out)
    assert trace.kind == "pose" and len(trace) == 10
    angles = np.degrees(2 * np.arccos(np.clip(np.abs(trace.data["qw"]), 0, 1)))
    np.testing.assert_allclose(angles, 90.0, atol=0.1)


@pytest.mark.parametrize("extra", [["--fast"], ["--speed", "50"], ["--fast", "--loop", "--samples", "700"]])
def test_replay_to_stdout_is_a_trace(data_dir: Path, tmp_path: Path, capsys, extra: list[str]) -> None:
    assert main(["replay", str(data_dir / "xio-excerpt.csv"), *extra]) == 0
    p = tmp_path / "replayed.csv"
    p.write_text(capsys.readouterr().out)
    back, orig = load_trace(p), load_trace(data_dir / "xio-excerpt.csv")
    n = 700 if "--loop" in extra else len(orig)
    assert len(back) == n
    np.testing.assert_allclose(back.gyro()[:300], orig.gyro())
    np.testing.assert_array_equal(np.diff(back.t_ns)[:299], np.diff(orig.t_ns))
