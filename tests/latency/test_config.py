"""Config loading: defaults, headset merge, --set, unit conversion, and docs for every key."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

import configs
from latency.config import load_pipeline
from latency.schema import SCHEMA

DOCS = Path(__file__).resolve().parents[2] / "docs" / "config.md"


def test_every_key_is_documented_with_unit_and_default():
    text = DOCS.read_text()
    rows = {m.group(1): m.group(0) for m in re.finditer(r"^\| `([a-z_.]+)` \|.*$", text, re.M)}
    assert set(rows) == set(SCHEMA)
    for key, row in rows.items():
        cells = [c.strip() for c in row.split("|")[1:-1]]
        assert len(cells) == 4 and all(cells), row       # key, unit, default, meaning


def test_the_twelve_strategies_and_five_headsets_are_shipped():
    assert len([n for n in configs.names("pipelines") if n.startswith("carmack/")]) == 12
    assert {"dk1", "dk2", "cv1", "generic-lcd-60", "crt-desktop"} <= set(configs.names("headsets"))


def test_headset_replaces_sensor_scanout_and_display():
    plain = load_pipeline("timewarp")
    cfg = load_pipeline("timewarp", headset="dk2")
    assert cfg.headset == "Oculus Rift DK2"
    assert float(cfg.display.refresh_hz) == 75.0 and cfg.display.persistence == "low"
    assert cfg.scanout.direction == "right-to-left" and cfg.scanout.eyes == "sequential"
    assert cfg.sensor.rate_hz == 1000.0 and cfg.sensor.poll_hz == 1000.0
    assert cfg.warp == plain.warp and cfg.cpu == plain.cpu          # the pipeline's own sections stay
    assert cfg.scan_lines == 2 * 960


def test_units_are_converted_once_to_integer_ns():
    cfg = load_pipeline("late-frame-scheduling", sets=["display.switching_ms=0.25", "scanout.vblank_ms=1.5"])
    assert cfg.input.late_lead_ns == 2_000_000
    assert cfg.display.switching_ns == 250_000 and cfg.scanout.vblank_ns == 1_500_000
    assert cfg.cpu.simulation.kind == "fixed" and cfg.cpu.simulation.a == 9_000_000


def test_set_reads_toml_values_and_bare_strings():
    cfg = load_pipeline("vsync", sets=["warp.mode=late", 'cpu.render_ms={dist="uniform", low_ms=1, high_ms=3}', "gpu.sync_after_swap=true"])
    assert cfg.warp.mode == "late" and cfg.gpu.sync_after_swap is True
    assert cfg.cpu.render.kind == "uniform" and cfg.cpu.render.mean_ns == pytest.approx(2e6)


def test_a_later_set_wins_and_frames_seed_override():
    cfg = load_pipeline("vsync", sets=["display.refresh_hz=90", "display.refresh_hz=120"], frames=7, seed=3)
    assert float(cfg.display.refresh_hz) == 120.0 and cfg.frames == 7 and cfg.seed == 3


def test_a_pipeline_file_from_any_folder(tmp_path, monkeypatch):
    p = tmp_path / "mine.toml"
    p.write_text('headset = "cv1"\n[cpu]\nthreads = 2\n')
    monkeypatch.chdir(tmp_path)
    cfg = load_pipeline("mine.toml")
    assert cfg.name == "mine" and cfg.headset == "Oculus Rift CV1" and cfg.cpu.threads == 2
