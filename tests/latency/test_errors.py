"""Every bad input is one line on stderr, ``error: FILE: key.path: what``, exit status 2."""

from __future__ import annotations

import os

import pytest

GOOD = """
name = "t"
[cpu]
threads = 1
render_ms = 2.0
[gpu]
draw_ms = 2.0
[display]
refresh_hz = 60.0
"""


def _write(tmp_path, text: str, name: str = "p.toml"):
    p = tmp_path / name
    p.write_text(text)
    return p


def _one_error_line(rc: int, out: str, err: str) -> str:
    assert rc == 2
    assert out == ""
    lines = err.splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("error: ")
    assert "Traceback" not in err
    return lines[0]


@pytest.mark.parametrize("replace, add, key, what", [
    ("", "[cpu.extra]\n", "cpu.extra", "unknown key"),
    ("threads = 1", "threads = 1\nturbo = true", "cpu.turbo", "unknown key"),
    ('name = "t"', 'colour = "red"\nname = "t"', "colour", "unknown key"),
    ("threads = 1", 'threads = "two"', "cpu.threads", "must be an integer"),
    ("threads = 1", "threads = 3", "cpu.threads", "must be one of 1, 2"),
    ("render_ms = 2.0", 'render_ms = "fast"', "cpu.render_ms", "must be a number"),
    ("render_ms = 2.0", "render_ms = -1.0", "cpu.render_ms", "must be > 0 ms"),
    ("draw_ms = 2.0", "draw_ms = 0", "gpu.draw_ms", "must be > 0 ms"),
    ("draw_ms = 2.0", 'draw_ms = { dist = "normal", mean_ms = -3.0, sd_ms = 1.0 }', "gpu.draw_ms", "mean_ms must be > 0 ms"),
    ("draw_ms = 2.0", 'draw_ms = { dist = "gamma", k = 2 }', "gpu.draw_ms", "dist must be one of"),
    ("draw_ms = 2.0", 'draw_ms = { dist = "uniform", low_ms = 3.0, high_ms = 1.0 }', "gpu.draw_ms", "high_ms must be greater"),
    ("refresh_hz = 60.0", "refresh_hz = 0", "display.refresh_hz", "must be > 0 Hz"),
    ("refresh_hz = 60.0", "refresh_hz = -90.0", "display.refresh_hz", "must be > 0 Hz"),
    ("refresh_hz = 60.0", "refresh_hz = 60.0\n[sensor]\nrate_hz = 0", "sensor.rate_hz", "must be > 0 Hz"),
    ("refresh_hz = 60.0", 'refresh_hz = 60.0\n[sensor]\nrate_hz = "fast"', "sensor.rate_hz", "must be a number of Hz or 'ideal'"),
    ("refresh_hz = 60.0", "refresh_hz = 60.0\n[sensor]\nos_delay_ms = -0.5", "sensor.os_delay_ms", "must be >= 0 ms"),
    ("refresh_hz = 60.0", "refresh_hz = 60.0\n[scanout]\nvblank_ms = 20.0", "scanout.vblank_ms", "must be shorter than the frame period"),
    ("refresh_hz = 60.0", 'refresh_hz = 60.0\n[scanout]\ndirection = "diagonal"', "scanout.direction", "must be one of"),
    ("", "[warp]\nbands = 0\n", "warp.bands", "must be >= 1"),
    ("", "[report]\nlines = 4\n", "report.lines", "must be an odd number of lines"),
    ("", "[gpu.sync_after_swap]\n", "gpu.sync_after_swap", "must be true or false"),
    ("render_ms = 2.0", "render_ms = 2.0\nrender_offset_ms = 4.0", "cpu.render_offset_ms", "needs cpu.threads = 2"),
    ("", '[present]\nmode = "immediate"\n[gpu.x]\n', "gpu.x", "unknown key"),
    # upper bounds: each says its limit, its unit and why
    ("draw_ms = 2.0", "draw_ms = 1e9", "gpu.draw_ms", "duration must be <= 60000 ms (one minute"),
    ("draw_ms = 2.0", 'draw_ms = { dist = "lognormal", median_ms = 1.0, sigma = 100.0 }', "gpu.draw_ms", "sigma must be <= 4"),
    ("draw_ms = 2.0", 'draw_ms = { dist = "normal", mean_ms = 1.0, sd_ms = 1e30 }', "gpu.draw_ms", "sd_ms must be <= 60000 ms"),
    ("draw_ms = 2.0", 'draw_ms = { dist = "uniform", low_ms = nan, high_ms = 1.0 }', "gpu.draw_ms", "low_ms must be >= 0 ms"),
    ("refresh_hz = 60.0", "refresh_hz = 1e300", "display.refresh_hz", "must be between 0.0167 Hz (a period of 60000 ms) and 10000 Hz"),
    ("refresh_hz = 60.0", "refresh_hz = 1e-300", "display.refresh_hz", "must be between 0.0167 Hz"),
    ("refresh_hz = 60.0", "refresh_hz = 60.0\n[sensor]\nrate_hz = 1e300", "sensor.rate_hz", "and 10000 Hz"),
    ("refresh_hz = 60.0", "refresh_hz = 60.0\n[sensor]\njitter_ms = 1e30", "sensor.jitter_ms", "must be <= 60000 ms"),
    ("refresh_hz = 60.0", "refresh_hz = 60.0\nheight_px = 100000", "display.height_px", "must be <= 16384 px"),
    ("draw_ms = 2.0", "draw_ms = 2.0\ncount = 1000", "gpu.count", "must be <= 16 GPUs (one simulated process"),
    ("", "[run]\nwarmup_frames = 1000000\n", "run.warmup_frames", "must be <= 100000 refreshes"),
    ("", "[run]\nframes = 2000000\n", "run.frames", "2000000 refreshes would need ~"),
    ("", "[run]\nseed = -1\n", "run.seed", "must be >= 0, got -1"),
])
def test_bad_config_value(cli, tmp_path, replace, add, key, what):
    text = GOOD.replace(replace, add) if replace else GOOD + add
    p = _write(tmp_path, text)
    line = _one_error_line(*cli("budget", str(p)))
    assert line.startswith(f"error: {p}: {key}: "), line
    assert what in line, line


@pytest.mark.parametrize("data, where, what", [
    (b"[cpu\nthreads = 1\n", "", "malformed TOML"),
    (b'\xff\xfe\x00name="x"', ":1", "not UTF-8 text (byte 0xff at offset 0)"),
    (b'name = "t"\n[cpu]\nrender_ms = 2.0 # \xe9t\xe9\n', ":3", "not UTF-8 text (byte 0xe9 at offset 35)"),
])
@pytest.mark.parametrize("as_headset", [False, True])
def test_malformed_toml(cli, tmp_path, data, where, what, as_headset):
    p = tmp_path / "p.toml"
    p.write_bytes(data)
    argv = ("budget", "vsync", "--headset", str(p)) if as_headset else ("budget", str(p))
    line = _one_error_line(*cli(*argv))
    assert line.startswith(f"error: {p}{where}: {what}"), line
    if not where:
        assert "line 1" in line


@pytest.mark.parametrize("argv, where", [
    (("budget", "no/such/pipeline.toml"), "no/such/pipeline.toml: no such file"),
    (("budget", "no-such-pipeline"), "no-such-pipeline: unknown pipeline"),
    (("budget", "vsync", "--headset", "no-such-headset"), "no-such-headset: unknown headset"),
    (("timeline", "missing.toml"), "missing.toml: no such file"),
    (("budget", "{tmp}"), "{tmp}: is a directory, not a config file"),
    (("budget", "{tmp}/fifo.toml"), "{tmp}/fifo.toml: not a regular file (a FIFO)"),
    (("budget", "vsync", "--headset", "{tmp}/fifo.toml"), "{tmp}/fifo.toml: not a regular file"),
    (("budget", "vsync", "--set", 'gpu.draw_ms={{dist="empirical",csv="{tmp}"}}'), "--set: gpu.draw_ms: empirical csv '{tmp}': is a directory"),
    # control characters of an argument are escaped, never sent to the terminal
    (("budget", "vsync", "--headset", "\x1b[31m"), "\\x1b[31m: unknown headset"),
    (("budget", "vsync", "--set", "x\x1b\ny=1"), "--set: x\\x1b\\ny: unknown key"),
])
def test_missing_file(cli, tmp_path, argv, where):
    os.mkfifo(tmp_path / "fifo.toml")
    line = _one_error_line(*cli(*(a.format(tmp=tmp_path) for a in argv)))
    assert line.startswith(f"error: {where.format(tmp=tmp_path)}"), line


@pytest.mark.parametrize("item, key, what", [
    ("display.refresh_hz", "display.refresh_hz", "expected key.path=value"),
    ("=90", "=90", "expected key.path=value"),
    ("display.refresh=90", "display.refresh", "unknown key"),
    ("display.refresh_hz=fast", "display.refresh_hz", "must be a number"),
    ("display.refresh_hz=0", "display.refresh_hz", "must be > 0 Hz"),
    ("cpu.render_ms=-2", "cpu.render_ms", "must be > 0 ms"),
    ("warp.mode=sideways", "warp.mode", "must be one of none, late, continuous"),
    ("display.refresh_hz=1e300", "display.refresh_hz", "must be between 0.0167 Hz"),
    ("gpu.draw_ms=1e30", "gpu.draw_ms", "duration must be <= 60000 ms"),
    ('gpu.draw_ms={dist="lognormal",median_ms=1,sigma=100}', "gpu.draw_ms", "sigma must be <= 4"),
    ('gpu.draw_ms={dist="normal",mean_ms=1,sd_ms=1e30}', "gpu.draw_ms", "sd_ms must be <= 60000 ms"),
    ("run.seed=-1", "run.seed", "must be >= 0, got -1"),
    # legal parameters whose draws still pass the limit: caught when drawn, never an int64 wrap
    ('gpu.draw_ms={dist="lognormal",median_ms=100,sigma=4}', "gpu.draw_ms", "a lognormal draw of "),
    ('gpu.draw_ms={dist="normal",mean_ms=1,sd_ms=50000}', "gpu.draw_ms", "a normal draw of "),
])
def test_bad_set(cli, item, key, what):
    line = _one_error_line(*cli("budget", "vsync", "--set", item))
    assert line.startswith(f"error: --set: {key}: "), line
    assert what in line, line


@pytest.mark.parametrize("pipeline, sets, where, what", [
    # the refresh rate set last shortened the period under a lead from the file: blame the --set
    ("timewarp", ("display.refresh_hz=1000",), "--set", "display.refresh_hz: a frame period of 1.000 ms is not longer than warp.lead_ms = 2 ms"),
    ("timewarp", ("display.refresh_hz=1000", "warp.lead_ms=1.5"), "--set", "warp.lead_ms: must be shorter than the frame period (1.000 ms)"),
    # a legal stage longer than the warm-up: the model shows no frame, said in one line
    ("vsync", ("gpu.draw_ms=5000",), "vsync.toml", "refresh 12 shows no frame yet: raise run.warmup_frames"),
    ("front-buffer", ("gpu.draw_ms=5000",), "front-buffer.toml", "refresh 12 shows no frame yet"),
    ("unsynchronized", ("gpu.draw_ms=59000",), "unsynchronized.toml", "refresh 12 shows no frame yet"),
    ("timewarp", ("gpu.draw_ms=5000",), "timewarp.toml", "refresh 12 shows no frame yet"),
    ("continuous-warp", ("gpu.draw_ms=5000",), "continuous-warp.toml", "refresh 12 shows no frame yet"),
])
def test_bad_combination_blames_the_right_place(cli, pipeline, sets, where, what):
    argv = ["budget", pipeline, "--frames", "20"]
    for item in sets:
        argv += ["--set", item]
    line = _one_error_line(*cli(*argv))
    place, _, what_said = line.removeprefix("error: ").partition(": ")
    assert place.endswith(where) and what_said.startswith(what), line


def test_bad_headset_file(cli, tmp_path):
    h = _write(tmp_path, "[display]\nrefresh_hz = 90.0\n[cpu]\nthreads = 2\n", "h.toml")
    line = _one_error_line(*cli("budget", "vsync", "--headset", str(h)))
    assert line == f"error: {h}: cpu: unknown key"


@pytest.mark.parametrize("data, line_no, what", [
    (b"frame_ms\n9.1\n9.4\nlate\n", 4, "frame_ms: not a number"),
    (b"frame_ms\n\xff\xfe\n", 2, "not UTF-8 text (byte 0xff at offset 9)"),
    (b"\xf1\x00\x9c\xff", 1, "not UTF-8 text (byte 0xf1 at offset 0)"),
    (b"frame_ms\n9.1\n1e30\n", 3, "frame_ms: must be <= 60000 ms (one minute"),
])
def test_bad_empirical_csv_names_the_line(cli, tmp_path, data, line_no, what):
    (tmp_path / "times.csv").write_bytes(data)
    p = _write(tmp_path, GOOD.replace("draw_ms = 2.0", 'draw_ms = { dist = "empirical", csv = "times.csv" }'))
    line = _one_error_line(*cli("budget", str(p)))
    assert line.startswith(f"error: {tmp_path / 'times.csv'}:{line_no}: {what}"), line


@pytest.mark.parametrize("argv, where", [
    (("budget", "vsync", "--frames", "0"), "--frames: must be >= 1"),
    (("budget", "vsync", "--frames", "ten"), "vr-latency budget: argument --frames"),
    (("budget", "vsync", "--json", "--markdown"), "vr-latency budget: argument --markdown"),
    (("frobnicate",), "vr-latency: argument COMMAND"),
    (("budget", "vsync", "--frames", "99999999999"),
     "--frames: 99999999999 refreshes would need ~3.73e+03 GiB of memory at 129 lines each; at most 1000000"),
    # measured as it runs, a long run at every line is no longer refused (memory is per chunk);
    # a jittered 10 kHz sensor over 10,000 minute-long refreshes still is: 8 B a sample
    (("budget", "vsync", "--frames", "10000", "--set", "display.refresh_hz=0.0167", "--set", "sensor.rate_hz=10000",
      "--set", "sensor.jitter_ms=0.1"), "--frames: 10000 refreshes at 129 measured lines each and 5995808383 jittered sensor samples would need ~44.8 GiB"),
    (("timeline", "vsync", "--frames", "100000"), "--frames: must be between 1 and 1000 frames, got 100000"),
    (("timeline", "vsync", "--frames", "500"), "--frames: the run shows only 240 frames in its 240 measured refreshes"),
])
def test_bad_command_line(cli, argv, where):
    line = _one_error_line(*cli(*argv))
    assert line.startswith(f"error: {where}"), line


def test_debug_shows_the_traceback(cli):
    rc, _out, err = cli("budget", "vsync", "--set", "display.refresh_hz=0", "--debug")
    assert rc == 2
    assert "Traceback" in err and err.rstrip().splitlines()[-1].startswith("error: --set: display.refresh_hz")


@pytest.mark.parametrize("item, line", [
    ("gpu.draw=5", "error: --set: gpu.draw: unknown key; did you mean gpu.draw_ms?"),
    ("display.refresh=90", "error: --set: display.refresh: unknown key; did you mean display.refresh_hz?"),
    ("gpu.buffered_frame=2", "error: --set: gpu.buffered_frame: unknown key; did you mean gpu.buffered_frames?"),
    ("zzz.qqq=1", "error: --set: zzz.qqq: unknown key"),          # nothing near: no guess
])
def test_unknown_key_suggests_the_near_one(cli, item, line):
    assert _one_error_line(*cli("budget", "vsync", "--set", item)) == line


def test_unknown_key_in_a_file_suggests_too(cli, tmp_path):
    p = _write(tmp_path, "[gpu]\ndraw = 5.0\n", "p.toml")
    assert _one_error_line(*cli("budget", str(p))) == f"error: {p}: gpu.draw: unknown key; did you mean gpu.draw_ms?"
