"""The five headsets with the pipelines: what the article says of them."""

from __future__ import annotations

import numpy as np
import pytest


def test_crt_desktop_front_buffer_is_under_four_ms(run_budget):
    b = run_budget("front-buffer")
    assert b.cfg.headset.startswith("180 Hz CRT")
    assert b.summary(b.view)["all"]["max"] < 4.0


def test_generic_lcd_hid_sensor_adds_up_to_eight_ms(run_budget):
    lcd = run_budget("vsync", headset="generic-lcd-60", frames=200)
    sensor = lcd.stages["sensor"] / 1e6
    assert sensor.max() <= 8.0 + 1.0 + 2.0            # HID poll + sampling + OS delay
    assert sensor.max() > 7.0
    # LCD switching: photons when the 10 ms transition is half done
    assert lcd.stages["display"].max() / 1e6 == pytest.approx(5.0)


@pytest.mark.parametrize("headset, refresh_hz", [("dk1", 60), ("dk2", 75), ("cv1", 90), ("generic-lcd-60", 60), ("crt-desktop", 180)])
def test_timewarp_on_each_headset(run_budget, headset, refresh_hz):
    b = run_budget("timewarp", headset=headset, frames=60)
    assert float(b.cfg.display.refresh_hz) == refresh_hz
    v = b.summary(b.view)
    period = 1000 / refresh_hz
    # the warp samples 2 ms before vsync: the first line is at least that old; the last is at most
    # a frame older, plus the sensor's age and the display's own delay
    sensor, display = (b.stages.get(n, np.zeros_like(b.view)) for n in ("sensor", "display"))
    top = (b.view[:, 0] - sensor[:, 0] - display[:, 0]) / 1e6
    assert v["all"]["min"] >= 2.0
    np.testing.assert_allclose(top[b.stages["scanout"][:, 0] == 0], 2.0 + b.cfg.scanout.vblank_ns / 1e6, atol=1e-6)
    worst = (sensor.max() + display.max()) / 1e6 + 2.0 + period
    assert v["all"]["max"] <= worst


def test_low_persistence_measures_to_the_middle_of_the_window(run_budget):
    b = run_budget("vsync", headset="cv1", frames=30)
    assert b.stages["display"].max() / 1e6 == pytest.approx(0.05 + 1.0)    # half switching + half window


def test_dk2_scans_right_to_left_one_eye_after_the_other(run_budget):
    b = run_budget("vsync", headset="dk2", frames=60)
    scan = b.stages["scanout"].mean(axis=0) / 1e6
    assert scan[0] > scan[-1]                      # the leftmost column goes out last
    assert scan[0] == pytest.approx(13.333 - 0.5, abs=0.05)
