"""Registration points in sweeps: with ``trace = FILE`` every point also runs the closed loop, and
its row holds exactly the figures of ``vr-latency registration PIPELINE --trace FILE ... --json``
for that point (on a LocalCluster started here); bad trace keys are one line naming the key."""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from latency.sweep import REGISTRATION_INPUTS, load_spec, registration_figures, run_sweep

TRACE = str(Path(__file__).resolve().parents[2] / "data/head/mmsys18-user1-quaternion.txt")
SPEC = f"""\
pipelines = ["carmack/vsync", "carmack/timewarp"]
headsets = ["cv1"]
frames = 30
seed = 3
trace = "{TRACE}"
predict = "constant-velocity"
start = 10.0
seconds = 1.5
[grid]
"display.refresh_hz" = [60, 90]
"""


def _spec(tmp_path: Path, text: str = SPEC) -> Path:
    p = tmp_path / "s.toml"
    p.write_text(text)
    return p


@pytest.fixture(scope="module")
def cluster():
    from distributed import LocalCluster

    c = LocalCluster(n_workers=1, threads_per_worker=1, processes=True, dashboard_address="127.0.0.1:0", host="127.0.0.1")
    yield c
    c.close()


def _registration_json(cli, p) -> dict:
    r = p.registration
    argv = ["registration", p.pipeline, "--trace", r.trace, "--predict", r.predict, "--headset", p.headset,
            "--start", repr(r.start_s), "--seconds", repr(r.seconds), "--seed", str(p.seed), "--json"]
    for s in p.sets():
        argv += ["--set", s]
    rc, text, err = cli(*argv)
    assert rc == 0, err
    return json.loads(text)["pipelines"][0]


def test_rows_hold_the_registration_commands_figures(tmp_path, cli, cluster):
    spec = load_spec(str(_spec(tmp_path)))
    out = tmp_path / "r.parquet"
    run_sweep(spec, str(out), scheduler=cluster.scheduler_address)
    table = pq.read_table(out)
    assert {"registration_error_deg.all.p99", "registration_error_px.all.p99", "registration.view_latency_ms.all.mean",
            "view_latency_ms.all.mean", *REGISTRATION_INPUTS} <= set(table.column_names)
    rows = table.to_pylist()
    assert len(rows) == 4
    assert all(r["registration.trace"] == TRACE and r["registration.predict"] == "constant-velocity"
               and r["registration.seconds"] == 1.5 for r in rows)
    figures = {}
    for p in spec.points:
        expected = registration_figures(_registration_json(cli, p))
        assert {k: rows[p.index][k] for k in expected} == expected, p.registration_command()
        figures[p.index] = expected
    # the check can fail: another point's command gives other figures
    assert figures[0] != figures[1] and figures[0] != figures[2]
    # the budget figures are still the budget's (not the registration run's view latency)
    assert rows[0]["view_latency_ms.all.mean"] != rows[0]["registration.view_latency_ms.all.mean"]


def test_resume_reruns_points_when_the_trace_inputs_change(tmp_path, cluster):
    out = tmp_path / "r.parquet"
    plain = load_spec(str(_spec(tmp_path, SPEC.replace("seconds = 1.5", "seconds = 1.0"))))
    run_sweep(plain, str(out), scheduler=cluster.scheduler_address)
    calls = []
    rows = run_sweep(load_spec(str(_spec(tmp_path))), str(out), scheduler=cluster.scheduler_address, resume=True,
                     progress=lambda done, total: calls.append(done))
    assert min(calls) < 4                                # nothing kept: the stretch replayed differs
    assert all(r["registration.seconds"] == 1.5 for r in rows)
    calls.clear()
    before = out.read_bytes()
    run_sweep(load_spec(str(_spec(tmp_path))), str(out), scheduler=cluster.scheduler_address, resume=True,
                      progress=lambda done, total: calls.append(done))
    assert calls == [4] and out.read_bytes() == before    # the same inputs: every row kept, none rerun


@pytest.mark.parametrize("change, line", [
    ((TRACE, TRACE + ".missing"), "trace: "),                 # wherever the clone lives
    (("predict = \"constant-velocity\"", "predict = \"kalman\""), "predict: unknown predictor 'kalman'"),
    (("seconds = 1.5", "seconds = 1000.0"), "seconds: "),
    (("seconds = 1.5", "seconds = -1"), "seconds: must be a number > 0"),
    (("seconds = 1.5", "seconds = 0.01"), "seconds: 0.01 s replayed is shorter than one refresh of point 0"),
    (("start = 10.0", "start = 5000.0"), "start: 5000 s is past the end of"),
    ((f'trace = "{TRACE}"\n', ""), "predict: is for the registration runs: give trace"),
    ((f'trace = "{TRACE}"', "trace = 3"), "trace: must be a head trace file name"),
])
def test_bad_trace_keys_are_one_line_naming_the_key(tmp_path, cli, change, line):
    spec = _spec(tmp_path, SPEC.replace(*change))
    rc, out, err = cli("sweep", str(spec), "--workers", "1")
    assert rc == 2 and out == ""
    assert err.count("\n") == 1 and err.startswith(f"error: {spec}: {line}"), err
    assert sorted(os.listdir(tmp_path)) == ["s.toml"]


def test_a_file_that_is_not_a_trace_names_the_trace_key(tmp_path, cli):
    bad = tmp_path / "bad.txt"
    shutil.copy(Path(__file__), bad)
    spec = _spec(tmp_path, SPEC.replace(TRACE, str(bad)))
    rc, out, err = cli("sweep", str(spec), "--workers", "1")
    assert rc == 2 and out == "" and err.count("\n") == 1
    assert err.startswith(f"error: {spec}: trace: "), err
    assert sorted(os.listdir(tmp_path)) == ["bad.txt", "s.toml"]


@pytest.mark.parametrize("name", sorted(p.name for p in (Path(__file__).resolve().parents[2] / "configs/sweeps").glob("*.toml")))
def test_shipped_sweep_specs_load(name, monkeypatch):
    root = Path(__file__).resolve().parents[2]
    monkeypatch.chdir(root)                     # their traces are named from the repository root
    spec = load_spec(str(root / "configs/sweeps" / name))
    assert spec.points
    if name.startswith("registration"):
        assert all(p.registration is not None and p.registration.seconds == 20.0 for p in spec.points)
