"""Speed work must not move a figure: what ``vr-latency budget --json`` prints and what
``registration`` measures, byte for byte, for a few pipelines, headsets and seeds, against the
outputs of the code before the model was made faster (pinned in golden/pinned-figures.json).

Each budget case pins the command's JSON and a digest of the model's whole event log (every
field of every frame and warp record, to the nanosecond: the JSON rounds to 0.1 us); each
registration case pins its JSON and a digest of the per-line error array (float64 bytes).

A change that means to change figures regenerates the file with the code it wants pinned and says
why in its commit: ``python tests/latency/test_figures_pinned.py --write`` (with PYTHONPATH at the
tree whose outputs are wanted).
"""

from __future__ import annotations

import dataclasses
import hashlib
import io
import json
import sys
from contextlib import redirect_stdout
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]
GOLDEN = Path(__file__).parent / "golden" / "pinned-figures.json"
TRACE = ROOT / "data" / "head" / "mmsys18-user1-quaternion.txt"

# vr-latency budget argv (--json added): the bench's hour command in two chunks of refreshes,
# bands, two GPUs, tearing, a sequentially scanned right-to-left panel, jittered stages drawn from
# the one generator (so the draws' order counts), and the daemon's adaptive pacer
BUDGET = {
    "timewarp-cv1-90": ["timewarp", "--headset", "cv1", "--set", "display.refresh_hz=90", "--frames", "4200"],
    "continuous-cv1-16": ["continuous-warp", "--headset", "cv1", "--set", "warp.bands=16", "--frames", "700", "--seed", "7"],
    "vsync-dk2-jittered": ["vsync", "--headset", "dk2", "--frames", "1000", "--seed", "3",
                           "--set", 'gpu.draw_ms={dist="normal",mean_ms=9,sd_ms=0.5}',
                           "--set", 'cpu.simulation_ms={dist="lognormal",median_ms=3.5,sigma=0.2}'],
    "afr-cv1": ["afr", "--headset", "cv1", "--frames", "800", "--seed", "11"],
    "unsynchronized": ["unsynchronized", "--frames", "500"],
    "late-input-dk2": ["late-input-view-bypass", "--headset", "dk2", "--frames", "800", "--seed", "5"],
    "warpd-adaptive": [str(ROOT / "configs" / "pipelines" / "warpd.toml"), "--frames", "500"],
}

# registration(pipeline, TRACE, **kwargs)
REGISTRATION = {
    "continuous-cv1-16-cv": ("carmack/continuous-warp", {"headset": "cv1", "sets": ["warp.bands=16"], "start_s": 38.0,
                                                         "seconds": 2.0, "predict": "constant-velocity"}),
    "timewarp-dk2": ("carmack/timewarp", {"headset": "dk2", "start_s": 10.0, "seconds": 1.5, "seed": 4}),
}


def _digest(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def budget_outputs(argv: list[str]) -> dict[str, str]:
    """The command's JSON text and the digest of the same config's full event log."""
    from latency.cli import main
    from latency.config import load_pipeline
    from latency.pipeline import simulate

    out = io.StringIO()
    with redirect_stdout(out):
        rc = main(["budget", *argv, "--json"])
    assert rc == 0
    name, rest = argv[0], argv[1:]
    opts = dict(zip(rest[::2], rest[1::2]))
    sets = [v for k, v in zip(rest[::2], rest[1::2]) if k == "--set"]
    cfg = load_pipeline(name, headset=opts.get("--headset"), sets=sets, frames=int(opts["--frames"]),
                        seed=int(opts["--seed"]) if "--seed" in opts else None)
    log = simulate(cfg)
    rows = repr([dataclasses.astuple(f) for f in log.frames]) + repr([dataclasses.astuple(w) for w in log.warps])
    return {"json": out.getvalue(), "log_sha256": _digest(rows.encode())}


def registration_outputs(pipeline: str, kwargs: dict) -> dict[str, str]:
    """The registration's JSON object and the digest of its per-line error (degrees, float64)."""
    from latency.registration import registration

    r = registration(pipeline, TRACE, **kwargs)
    assert r.error_deg_lines is not None
    return {"json": json.dumps(r.to_json(), indent=2),
            "lines_sha256": _digest(np.ascontiguousarray(r.error_deg_lines, dtype=np.float64).tobytes())}


def _pinned() -> dict:
    return json.loads(GOLDEN.read_text())


@pytest.mark.parametrize("case", sorted(BUDGET))
def test_budget_json_and_log_are_the_pinned_ones(case):
    assert budget_outputs(BUDGET[case]) == _pinned()["budget"][case]


@pytest.mark.parametrize("case", sorted(REGISTRATION))
def test_registration_figures_are_the_pinned_ones(case):
    assert registration_outputs(*REGISTRATION[case]) == _pinned()["registration"][case]


def test_a_one_microsecond_change_is_seen():
    """Negative control: the warp 1 us earlier moves the JSON and the log."""
    argv = BUDGET["timewarp-cv1-90"][:-2] + ["--frames", "300", "--set", "warp.lead_ms=2.001"]
    moved = budget_outputs(argv)
    same = budget_outputs(BUDGET["timewarp-cv1-90"][:-2] + ["--frames", "300"])
    assert moved["json"] != same["json"] and moved["log_sha256"] != same["log_sha256"]


def test_another_order_of_draws_is_seen(monkeypatch):
    """Negative control: the same distributions drawn from the one generator in another order
    (each sampler refilling 256 draws at a time instead of 512, as a batching change might)
    give other figures: the pinned jittered case catches a change of the draws' order."""
    import latency.distributions as d

    monkeypatch.setattr(d, "_BLOCK", 256)
    got = budget_outputs(BUDGET["vsync-dk2-jittered"])
    pinned = _pinned()["budget"]["vsync-dk2-jittered"]
    assert got["json"] != pinned["json"] and got["log_sha256"] != pinned["log_sha256"]


def _write() -> None:
    data = {"budget": {k: budget_outputs(v) for k, v in BUDGET.items()},
            "registration": {k: registration_outputs(*v) for k, v in REGISTRATION.items()}}
    tmp = GOLDEN.with_suffix(".tmp")
    tmp.write_text(json.dumps(data, indent=1, sort_keys=True) + "\n")
    tmp.replace(GOLDEN)
    print(f"wrote {GOLDEN}")


if __name__ == "__main__":
    if sys.argv[1:] != ["--write"]:
        raise SystemExit("usage: python tests/latency/test_figures_pinned.py --write")
    _write()
