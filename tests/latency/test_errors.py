"""Every bad input is one line on stderr, ``error: FILE: key.path: what``, exit status 2."""

from __future__ import annotations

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
])
def test_bad_config_value(cli, tmp_path, replace, add, key, what):
    text = GOOD.replace(replace, add) if replace else GOOD + add
    p = _write(tmp_path, text)
    line = _one_error_line(*cli("budget", str(p)))
    assert line.startswith(f"error: {p}: {key}: "), line
    assert what in line, line


def test_malformed_toml(cli, tmp_path):
    p = _write(tmp_path, "[cpu\nthreads = 1\n")
    line = _one_error_line(*cli("budget", str(p)))
    assert line.startswith(f"error: {p}: malformed TOML"), line
    assert "line 1" in line


@pytest.mark.parametrize("argv, where", [
    (("budget", "no/such/pipeline.toml"), "no/such/pipeline.toml: no such file"),
    (("budget", "no-such-pipeline"), "no-such-pipeline: unknown pipeline"),
    (("budget", "vsync", "--headset", "no-such-headset"), "no-such-headset: unknown headset"),
    (("timeline", "missing.toml"), "missing.toml: no such file"),
])
def test_missing_file(cli, argv, where):
    line = _one_error_line(*cli(*argv))
    assert line.startswith(f"error: {where}"), line


@pytest.mark.parametrize("item, key, what", [
    ("display.refresh_hz", "display.refresh_hz", "expected key.path=value"),
    ("=90", "=90", "expected key.path=value"),
    ("display.refresh=90", "display.refresh", "unknown key"),
    ("display.refresh_hz=fast", "display.refresh_hz", "must be a number"),
    ("display.refresh_hz=0", "display.refresh_hz", "must be > 0 Hz"),
    ("cpu.render_ms=-2", "cpu.render_ms", "must be > 0 ms"),
    ("warp.mode=sideways", "warp.mode", "must be one of none, late, continuous"),
])
def test_bad_set(cli, item, key, what):
    line = _one_error_line(*cli("budget", "vsync", "--set", item))
    assert line.startswith(f"error: --set: {key}: "), line
    assert what in line, line


def test_bad_headset_file(cli, tmp_path):
    h = _write(tmp_path, "[display]\nrefresh_hz = 90.0\n[cpu]\nthreads = 2\n", "h.toml")
    line = _one_error_line(*cli("budget", "vsync", "--headset", str(h)))
    assert line == f"error: {h}: cpu: unknown key"


def test_bad_empirical_csv_names_the_line(cli, tmp_path):
    _write(tmp_path, "frame_ms\n9.1\n9.4\nlate\n", "times.csv")
    p = _write(tmp_path, GOOD.replace("draw_ms = 2.0", 'draw_ms = { dist = "empirical", csv = "times.csv" }'))
    line = _one_error_line(*cli("budget", str(p)))
    assert line.startswith(f"error: {tmp_path / 'times.csv'}:4: frame_ms: not a number"), line


@pytest.mark.parametrize("argv, where", [
    (("budget", "vsync", "--frames", "0"), "--frames: must be >= 1"),
    (("budget", "vsync", "--frames", "ten"), "vr-latency budget: argument --frames"),
    (("budget", "vsync", "--json", "--markdown"), "vr-latency budget: argument --markdown"),
    (("frobnicate",), "vr-latency: argument command"),
])
def test_bad_command_line(cli, argv, where):
    line = _one_error_line(*cli(*argv))
    assert line.startswith(f"error: {where}"), line


def test_debug_shows_the_traceback(cli):
    rc, _out, err = cli("budget", "vsync", "--set", "display.refresh_hz=0", "--debug")
    assert rc == 2
    assert "Traceback" in err and err.rstrip().splitlines()[-1].startswith("error: --set: display.refresh_hz")
