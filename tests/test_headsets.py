"""One validated headset loader (configs.headsets) for latency/ and warp/: the same file gives
the same display to both, and the same bad file the same one-line error from both."""

import pytest

import configs
from configs.headsets import load_headset
from latency import load_pipeline
from latency.errors import LatencyConfigError
from warp.eye import DisplaySpec

GOOD = """name = "test set"
[display]
refresh_hz = 72.0
width_px = 640
height_px = 480
fov_deg = { left = -40, right = 41, up = 35, down = -36 }
[scanout]
direction = "left-to-right"
"""


@pytest.mark.parametrize("name", configs.names("headsets"))
def test_every_shipped_headset_means_the_same_display_to_latency_and_warp(name):
    spec = DisplaySpec.from_headset(name)
    cfg = load_pipeline("carmack/timewarp", headset=name, frames=1)
    d = cfg.display
    assert (spec.width_px, spec.height_px, spec.scan_direction) == (d.width_px, d.height_px, cfg.scanout.direction)
    assert spec.refresh == d.refresh_hz and spec.period_ns == d.period_ns
    hz = d.refresh_hz       # exact integer floor of n periods, independent of VsyncClock's arithmetic
    assert [spec.vsync_clock().time(n) for n in (1, 7, 1000)] == [n * 10**9 * hz.denominator // hz.numerator for n in (1, 7, 1000)]
    assert spec.fov.degrees() == pytest.approx(tuple(d.fov_deg[k] for k in ("left", "right", "up", "down")))
    assert spec.name == cfg.headset


@pytest.mark.parametrize("edit, key, what", [
    (("width_px = 640", "width_px = 1.9"), "display.width_px", "must be an integer"),
    (("left = -40, right = 41", "left = 41, right = -40"), "display.fov_deg", "need -90 < left < right < 90"),
    (("refresh_hz = 72.0", "refresh_hz = 0"), "display.refresh_hz", "must be > 0 Hz"),
    (("refresh_hz = 72.0", "refresh_hz = 1e9"), "display.refresh_hz", "and 10000 Hz"),
    (('direction = "left-to-right"', 'direction = "diagonal"'), "scanout.direction", "must be one of"),
    (("height_px = 480", "height_px = 480\nbogus_ms = 3"), "display.bogus_ms", "unknown key"),
    (("[scanout]", "[render]\nx = 1\n[scanout]"), "render", "unknown key"),
    (('name = "test set"', "name = 3"), "name", "must be a string"),
    (("[scanout]", "[sensor]\nos_delay_ms = -0.5\n[scanout]"), "sensor.os_delay_ms", "duration must be >= 0 ms, got -0.5"),
    (("[scanout]", '[sensor]\nos_delay_ms = "x"\n[scanout]'), "sensor.os_delay_ms", "must be a number of milliseconds"),
    (("[scanout]", '[sensor]\nos_delay_ms = { dist = "bogus" }\n[scanout]'), "sensor.os_delay_ms", "dist must be one of"),
    (("[scanout]", "[sensor]\nrate_hz = 0\n[scanout]"), "sensor.rate_hz", "must be > 0 Hz"),
])
def test_bad_headset_is_the_same_error_for_latency_and_warp(tmp_path, edit, key, what):
    path = tmp_path / "h.toml"
    assert edit[0] in GOOD
    path.write_text(GOOD.replace(*edit))
    with pytest.raises(configs.ConfigError) as warp_err:
        DisplaySpec.from_headset(str(path))
    with pytest.raises(LatencyConfigError) as latency_err:
        load_pipeline("carmack/timewarp", headset=str(path), frames=1)
    assert warp_err.value.where == latency_err.value.where == f"{path}: {key}"
    assert warp_err.value.what == latency_err.value.what and what in warp_err.value.what
    assert "\n" not in warp_err.value.line()


def test_good_headset_loads_and_warp_needs_its_display_keys(tmp_path):
    path = tmp_path / "h.toml"
    path.write_text(GOOD)
    h = load_headset(str(path))
    assert h.label == "test set" and h.values["display.width_px"] == 640
    assert DisplaySpec.from_headset(str(path)).scan_direction == "left-to-right"
    path.write_text(GOOD.replace("height_px = 480\n", ""))
    with pytest.raises(configs.ConfigError) as err:
        DisplaySpec.from_headset(str(path))
    assert err.value.where == f"{path}: display.height_px" and "missing" in err.value.what


@pytest.mark.parametrize("item, where, what", [
    ("display.width_px=1.5", "--set: display.width_px", "must be an integer"),
    ("display.bogus=1", "--set: display.bogus", "unknown key"),
    ("cpu.render_ms=3", "--set: cpu.render_ms", "unknown key"),     # a pipeline key, not a headset's
    ("display.width_px", "--set: display.width_px", "expected key.path=value"),
])
def test_overrides_are_checked_like_file_values(item, where, what):
    with pytest.raises(configs.ConfigError) as err:
        load_headset("cv1", sets=[item])
    assert err.value.where == where and what in err.value.what


def test_overrides_win_over_the_file():
    h = load_headset("cv1", sets=["display.width_px=540", 'scanout.direction="left-to-right"'])
    assert h.values["display.width_px"] == 540 and h.get("scanout.direction") == "left-to-right"
    assert h.values["display.height_px"] == 1200          # the file's, untouched


def test_distribution_kinds_are_latencys():
    from configs.schema import DIST_KINDS
    from latency.distributions import _PARAMS

    assert DIST_KINDS == tuple(_PARAMS)

