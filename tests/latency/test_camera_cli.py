"""``vr-latency budget --camera-fps``: what a frame-counting camera would have measured, end to
end, against the budget's own view latency plus half a frame and the camera's frames."""

from __future__ import annotations

import json
import math

import pytest

STATS = {"p50", "mean", "std", "min", "max"}


def test_budget_json_has_the_camera_object_analytically(cli):
    # vsync: read once a frame at 62.5 Hz (16 ms); 250 fps: four camera frames a refresh
    rc, out, err = cli("budget", "vsync", "--camera-fps", "250", "--json", "--frames", "240")
    assert rc == 0, err
    o = json.loads(out)
    cam = o["camera"]
    assert cam["fps"] == 250 and cam["line"] == "middle" and set(cam["measured_latency_ms"]) == STATS
    view = o["view_latency_ms"]["middle"]["mean"]
    m = cam["measured_latency_ms"]
    assert m["mean"] == pytest.approx(view + 8, abs=1e-3)
    assert m["std"] == pytest.approx(math.sqrt(16**2 / 12 + 4**2 / 6), abs=1e-3)
    assert cam["without_camera_ms"]["std"] == pytest.approx(16 / math.sqrt(12), abs=1e-3)
    # negative control: the view latency alone (no wait, no camera) is not what a camera reads:
    # it has no spread at this line, the camera's reading is spread over a frame and more
    v = o["view_latency_ms"]["middle"]
    assert abs(m["mean"] - view) > 7 and v["max"] - v["min"] == 0 and m["max"] - m["min"] >= 16


@pytest.mark.parametrize("line, view_ms", [("first", 16.0), ("middle", 16 + 16 * 539 / 1080),
                                           ("last", 16 + 16 * 1079 / 1080)])
def test_camera_line_is_along_the_scan(cli, line, view_ms):
    # a bottom-to-top scan of 1080 lines in 16 ms, no blank: the first line along the scan is the
    # bottom of the image, 16 ms of view latency; the last the top, one scan later; the middle is
    # image row 540, the 540th line scanned (scan position 539)
    rc, out, err = cli("budget", "vsync", "--set", "scanout.direction=bottom-to-top", "--camera-fps", "240",
                       "--camera-line", line, "--json", "--frames", "120")
    assert rc == 0, err
    cam = json.loads(out)["camera"]
    assert cam["line"] == line
    assert cam["view_latency_ms"] == pytest.approx(view_ms, abs=2e-4)
    assert cam["measured_latency_ms"]["mean"] == pytest.approx(view_ms + 8, abs=2e-4)


def test_camera_line_in_the_tables(cli):
    rc, out, _ = cli("budget", "timewarp", "--headset", "cv1", "--camera-fps", "240", "--frames", "120")
    assert rc == 0 and "240 fps camera at the middle line" in out
    rc, out, _ = cli("budget", "vsync", "timewarp", "--camera-fps", "120", "--markdown", "--frames", "60")
    assert rc == 0 and "* vsync: a 120 fps camera" in out and "* timewarp: a 120 fps camera" in out
    rc, out, _ = cli("budget", "vsync", "--frames", "60")
    assert rc == 0 and "camera" not in out


@pytest.mark.parametrize("argv, where", [
    (["--camera-fps", "0"], "--camera-fps"), (["--camera-fps", "nan"], "--camera-fps"),
    (["--camera-line", "first"], "--camera-line"), (["--camera-fps", "240", "--camera-line", "top"], "--camera-line"),
])
def test_bad_camera_arguments_are_one_line(cli, argv, where):
    rc, out, err = cli("budget", "vsync", "--frames", "30", *argv)
    assert rc == 2 and out == "" and err.startswith(f"error: ") and where in err and err.count("\n") == 1


def test_budget_camera_is_the_api_on_the_same_run_and_works_beside_csv(cli, tmp_path):
    from latency.measure_model import measured_latency

    csv = tmp_path / "frames.csv"
    rc, out, err = cli("budget", "timewarp", "--headset", "dk2", "--seed", "4", "--frames", "300",
                       "--camera-fps", "240", "--camera-line", "last", "--csv", str(csv), "--json")
    assert rc == 0, err
    api = measured_latency("timewarp", "last", 240, headset="dk2", seed=4, frames=300)
    assert json.loads(out)["camera"] == json.loads(json.dumps(api.camera_json()))
    assert len(csv.read_text().splitlines()) == 301
