"""vr-latency sweep on a real Dask scheduler: a LocalCluster started here, and a ``dask scheduler``
+ ``dask worker`` pair started as a user would (subprocesses on 127.0.0.1); the same Parquet bytes
either way, rows equal to ``budget --json``, resume, bad specs."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from latency.sweep import flatten, load_spec, run_sweep

SPEC = """\
pipelines = ["carmack/vsync", "carmack/timewarp"]
headsets = ["cv1", "dk2"]
frames = 30
seed = 1
[grid]
"display.refresh_hz" = [60, 90]
"gpu.draw_ms" = { from = 2.0, to = 6.0, step = 2.0 }
"""
N_POINTS = 2 * 2 * 2 * 3


def _spec(tmp_path: Path, text: str = SPEC, name: str = "s.toml") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


@pytest.fixture(scope="module")
def local_cluster():
    from distributed import LocalCluster

    cluster = LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address="127.0.0.1:0", host="127.0.0.1")
    yield cluster
    cluster.close()


@pytest.fixture(scope="module")
def user_cluster(tmp_path_factory):
    """``dask scheduler`` and ``dask worker`` as separate processes, the way a user starts them."""
    d = tmp_path_factory.mktemp("dask")
    sched_file = d / "scheduler.json"
    dask = str(Path(sys.executable).with_name("dask"))
    env = dict(os.environ, DASK_DISTRIBUTED__WORKER__DAEMON="False")
    sched = subprocess.Popen([dask, "scheduler", "--host", "127.0.0.1", "--port", "0", "--no-dashboard",
                              "--scheduler-file", str(sched_file)], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)
    worker = None
    try:
        for _ in range(300):
            if sched_file.exists() and sched_file.stat().st_size:
                break
            assert sched.poll() is None, "dask scheduler exited"
            time.sleep(0.1)
        address = json.loads(sched_file.read_text())["address"]
        worker = subprocess.Popen([dask, "worker", address, "--nworkers", "1", "--nthreads", "1", "--no-dashboard",
                                   "--host", "127.0.0.1"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)
        from distributed import Client
        with Client(address, timeout="30s") as c:
            c.wait_for_workers(1, timeout=60)
        yield address
    finally:
        for p in (worker, sched):
            if p is not None:
                p.terminate()
                try:
                    p.wait(10)
                except subprocess.TimeoutExpired:
                    p.kill()


def test_local_cluster_and_user_cluster_give_the_same_bytes(tmp_path, cli, local_cluster, user_cluster):
    spec = _spec(tmp_path)
    a, b = tmp_path / "a.parquet", tmp_path / "b.parquet"
    rows = run_sweep(load_spec(str(spec)), str(a), scheduler=local_cluster.scheduler_address)
    assert len(rows) == N_POINTS
    rc, out, err = cli("sweep", str(spec), "--scheduler", user_cluster, "--out", str(b))
    assert rc == 0, err
    assert f"wrote {N_POINTS} rows to {b}" in err and "best 5 of 24 points" in out
    ta, tb = pq.read_table(a), pq.read_table(b)
    assert ta.equals(tb)                              # worker count and placement change nothing
    ma, mb = ta.schema.metadata, tb.schema.metadata   # only the command line differs: the CLI's is recorded
    assert b"m2p.command" not in ma and mb.pop(b"m2p.command").decode() == f"vr-latency sweep {spec} --scheduler {user_cluster} --out {b}"
    assert ma == mb and ma[b"m2p.spec"] == spec.read_bytes() and ma[b"m2p.version"]


def test_columns_and_rows_equal_budget_json(tmp_path, cli, local_cluster):
    spec = load_spec(str(_spec(tmp_path)))
    out = tmp_path / "r.parquet"
    run_sweep(spec, str(out), scheduler=local_cluster.scheduler_address)
    table = pq.read_table(out)
    assert table.column_names[:5] == ["display.refresh_hz", "gpu.draw_ms", "pipeline", "headset", "seed"]
    assert "view_latency_ms.all.mean" in table.column_names and "stages.gpu.mean_ms" in table.column_names
    rows = table.to_pylist()
    assert [r["pipeline"] for r in rows[:3]] == ["carmack/vsync"] * 3
    assert sorted({r["gpu.draw_ms"] for r in rows}) == [2.0, 4.0, 6.0]
    assert len({r["seed"] for r in rows}) == N_POINTS            # a seed per point
    for p in (spec.points[0], spec.points[-1]):                  # the row is the budget command's JSON
        argv = ["budget", p.pipeline, "--headset", p.headset, "--frames", str(p.frames), "--seed", str(p.seed), "--json"]
        for s in p.sets():
            argv += ["--set", s]
        rc, text, err = cli(*argv)
        assert rc == 0, err
        obj = json.loads(text)
        expected = flatten({k: v for k, v in obj.items() if k not in ("pipeline", "headset", "seed")})
        row = rows[p.index]
        assert {k: row.get(k) for k in expected} == expected     # a null figure of every row: no column
        assert row["overrides"] == ""
        assert all(row[k] is None for k in row if k not in expected and k not in (*spec.keys, "pipeline", "headset", "seed", "overrides"))
    nulls = [c for c in table.column_names if all(v is None for v in table.column(c).to_pylist())]
    assert nulls == []                                # a figure no point has is no column


def test_seeds_do_not_depend_on_the_rest_of_the_grid(tmp_path):
    small = load_spec(str(_spec(tmp_path, SPEC.replace("[60, 90]", "[90]"), "small.toml")))
    full = load_spec(str(_spec(tmp_path)))
    seeds = {(p.pipeline, p.headset, p.values): p.seed for p in full.points}
    assert all(seeds[(p.pipeline, p.headset, p.values)] == p.seed for p in small.points)
    other = load_spec(str(_spec(tmp_path, SPEC.replace("seed = 1", "seed = 2"), "other.toml")))
    assert [p.seed for p in other.points] != [p.seed for p in full.points]


def test_resume_runs_only_the_missing_points(tmp_path, local_cluster):
    part = load_spec(str(_spec(tmp_path, SPEC.replace("seed = 1", "seed = 1\nsample = 5"), "part.toml")))
    full = load_spec(str(_spec(tmp_path)))
    assert {p.seed for p in part.points} <= {p.seed for p in full.points}   # a sample is a subset
    resumed, fresh = tmp_path / "resumed.parquet", tmp_path / "fresh.parquet"
    run_sweep(part, str(resumed), scheduler=local_cluster.scheduler_address)
    calls = []
    run_sweep(full, str(resumed), scheduler=local_cluster.scheduler_address, resume=True,
              progress=lambda done, total: calls.append(done))
    assert calls[-1] == N_POINTS and min(calls) > 5       # the 5 points kept counted as done, never rerun
    run_sweep(full, str(fresh), scheduler=local_cluster.scheduler_address)
    assert resumed.read_bytes() == fresh.read_bytes()


def test_embedded_cluster_by_default(tmp_path, cli, monkeypatch):
    """Results go to the working directory (not the spec's folder), headsets are named ("own":
    the pipeline's own display), --set applies to every point, Dask's scratch space is removed."""
    specs, work, scratch = tmp_path / "specs", tmp_path / "work", tmp_path / "tmp"
    for d in (specs, work, scratch):
        d.mkdir()
    spec = _spec(specs, SPEC.replace('headsets = ["cv1", "dk2"]\n', "").replace("[60, 90]", "[90]"))
    monkeypatch.chdir(work)
    monkeypatch.setattr("tempfile.tempdir", str(scratch))
    rc, out, err = cli("sweep", str(spec), "--workers", "1", "--plot", "s.png", "--set", "report.lines=33")
    assert rc == 0, err
    assert "wrote 6 rows to s.parquet\n" in err and "wrote the plot to s.png\n" in err
    assert sorted(os.listdir(specs)) == ["s.toml"] and sorted(os.listdir(work)) == ["s.parquet", "s.png"]
    assert os.listdir(scratch) == []                  # the cluster's scratch folder went with it
    table = pq.read_table(work / "s.parquet")
    assert table.column("headset").to_pylist() == ["own"] * 6
    assert table.column("overrides").to_pylist() == ["report.lines=33"] * 6
    assert table.column("lines").to_pylist() == [33] * 6            # the override reached every point
    assert (work / "s.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_set_of_a_swept_key_or_a_bad_value_is_one_line(tmp_path, cli):
    spec = _spec(tmp_path)
    rc, out, err = cli("sweep", str(spec), "--set", "gpu.draw_ms=3")
    assert rc == 2 and err == f"error: --set: gpu.draw_ms: is swept by {spec}'s grid; --set applies one value to every point\n"
    rc, out, err = cli("sweep", str(spec), "--set", "report.lines=4")
    assert rc == 2 and err.startswith("error: --set: report.lines: ") and err.count("\n") == 1
    rc, out, err = cli("sweep", str(spec), "--out", str(tmp_path / "no" / "x.parquet"))
    assert rc == 2 and err == f"error: --out: {tmp_path / 'no' / 'x.parquet'}: no such folder '{tmp_path / 'no'}'\n"
    assert sorted(os.listdir(tmp_path)) == ["s.toml"]


@pytest.mark.parametrize("text, line", [
    (SPEC + '"gpu.draw" = [1.0]\n', "grid.gpu.draw: unknown key; did you mean gpu.draw_ms?"),
    (SPEC.replace("frames = 30", "frame = 30"), "frame: unknown key"),
    (SPEC.replace("to = 6.0", "to = 1.0"), "grid.gpu.draw_ms: empty range: to (1.0) is below from (2.0)"),
    (SPEC.replace("[60, 90]", "[]"), "grid.display.refresh_hz: empty range: give at least one value"),
    (SPEC.replace("step = 2.0", "step = 0.0"), "grid.gpu.draw_ms: step must be > 0, got 0.0"),
    (SPEC.replace('"carmack/timewarp"', '"no-such"'), "pipelines: no-such: unknown pipeline"),
    (SPEC.replace('"dk2"', '"no-such"'), "headsets: no-such: unknown headset"),
    (SPEC.replace("[60, 90]", "[60, -1]"), "grid.display.refresh_hz: must be > 0 Hz, got -1.0 (value -1)"),
    (SPEC.replace("frames = 30", "frames = 0"), "frames: must be an integer >= 1, got 0"),
    ("pipelines = [\n", "not valid TOML"),
    ("[grid]\n", "pipelines: missing: name at least one pipeline"),
])
def test_bad_spec_is_one_line_and_writes_nothing(tmp_path, cli, text, line):
    spec = _spec(tmp_path, text)
    rc, out, err = cli("sweep", str(spec), "--workers", "1")
    assert rc == 2 and out == ""
    assert err.count("\n") == 1 and err.startswith(f"error: {spec}: {line}"), err
    assert sorted(os.listdir(tmp_path)) == ["s.toml"]                    # nothing written


def test_missing_spec_and_bad_options(tmp_path, cli):
    assert cli("sweep", str(tmp_path / "none.toml"))[2].startswith(f"error: {tmp_path / 'none.toml'}: no such file")
    spec = _spec(tmp_path)
    assert cli("sweep", str(spec), "--workers", "0")[2] == "error: --workers: must be >= 1, got 0\n"
    assert cli("sweep", str(spec), "--out", "x.csv")[2] == "error: --out: must end in .parquet, got 'x.csv'\n"
    assert sorted(os.listdir(tmp_path)) == ["s.toml"]


def test_unreachable_scheduler_is_one_line_and_writes_nothing(tmp_path, cli, monkeypatch):
    import latency.sweep
    monkeypatch.setattr(latency.sweep, "SCHEDULER_TIMEOUT_S", 1)
    spec = _spec(tmp_path)
    rc, out, err = cli("sweep", str(spec), "--scheduler", "tcp://127.0.0.1:9")
    assert rc == 2 and out == "" and err.count("\n") == 1
    assert err.startswith("error: --scheduler: cannot reach a Dask scheduler at tcp://127.0.0.1:9")
    assert sorted(os.listdir(tmp_path)) == ["s.toml"]


def test_resume_keeps_rows_it_finds(tmp_path, local_cluster):
    """A row already in the file is kept as it is, not rerun: a marked figure survives --resume."""
    import pyarrow as pa

    part = load_spec(str(_spec(tmp_path, SPEC.replace("seed = 1", "seed = 1\nsample = 3"), "part.toml")))
    full = load_spec(str(_spec(tmp_path)))
    out = tmp_path / "r.parquet"
    run_sweep(part, str(out), scheduler=local_cluster.scheduler_address)
    table = pq.read_table(out)
    i = table.column_names.index("frames_dropped")
    pq.write_table(table.set_column(i, "frames_dropped", pa.array([-7] * table.num_rows)), out)
    rows = run_sweep(full, str(out), scheduler=local_cluster.scheduler_address, resume=True)
    assert sum(r["frames_dropped"] == -7 for r in rows) == 3 and len(rows) == N_POINTS
