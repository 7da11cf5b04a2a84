"""m2p's own trace format: round trips, malformed files, time-order checks and repair."""

from pathlib import Path

import numpy as np
import pytest

from devices.readers import load_trace
from devices.trace_format import (
    IMU_COLUMNS, Trace, TimeOrderError, TraceError, check_time_order, empty_rows, write_trace,
)


def _imu_trace(n: int = 50, mag: bool = True) -> Trace:
    rng = np.random.default_rng(1)
    rows = empty_rows("imu", n)
    rows["t_ns"] = 1_000_000_000 + np.arange(n) * 1_000_000
    for c in ("gx", "gy", "gz", "ax", "ay", "az") + (("mx", "my", "mz") if mag else ()):
        rows[c] = rng.normal(size=n)
    return Trace("imu", rows, {"device": "test rig"})


def _pose_trace(n: int = 50, pos: bool = True) -> Trace:
    rng = np.random.default_rng(2)
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    rows = empty_rows("pose", n)
    rows["t_ns"] = np.arange(n) * 11_111_111
    for j, c in enumerate(("qx", "qy", "qz", "qw")):
        rows[c] = q[:, j]
    if pos:
        rows["px"], rows["py"], rows["pz"] = rng.normal(size=(3, n))
    return Trace("pose", rows, {})


@pytest.mark.parametrize("make", [lambda: _imu_trace(mag=True), lambda: _imu_trace(mag=False),
                                  lambda: _pose_trace(pos=True), lambda: _pose_trace(pos=False)])
@pytest.mark.parametrize("suffix", [".csv", ".npz"])
def test_round_trip_is_exact(tmp_path: Path, make, suffix: str) -> None:
    trace = make()
    out = tmp_path / f"t{suffix}"
    write_trace(trace, out)
    back = load_trace(out)
    assert back.kind == trace.kind
    np.testing.assert_array_equal(back.t_ns, trace.t_ns)
    for c in trace.data.dtype.names:
        np.testing.assert_allclose(back.data[c], trace.data[c], rtol=0, atol=1e-15, equal_nan=True)
    assert back.meta.get("device", "") == trace.meta.get("device", "")
    assert not list(tmp_path.glob(".*tmp")), "temporary file left behind"


def test_csv_has_metadata_and_header(tmp_path: Path) -> None:
    write_trace(_imu_trace(3, mag=False), tmp_path / "a.csv")
    lines = (tmp_path / "a.csv").read_text().splitlines()
    meta = [ln for ln in lines if ln.startswith("#")]
    assert any(ln.startswith("# units:") for ln in meta)
    assert "# device: test rig" in meta
    assert lines[len(meta)] == ",".join(IMU_COLUMNS)
    assert len(lines) == len(meta) + 1 + 3


HEADER = "t_ns,gx,gy,gz,ax,ay,az"
GOOD = "1000,0,0,0,0,9.8,0"


@pytest.mark.parametrize("text, line, what", [
    ("# only metadata\n", None, "no header"),
    ("t_ns,foo,bar\n1,2,3\n", 1, "unknown header"),
    (f"# m\n{HEADER}\n{GOOD}\n2000,0,0,0,0,9.8\n", 4, "expected 7 fields, found 6"),
    (f"{HEADER}\n{GOOD}\n2000,0,x,0,0,9.8,0\n", 3, "not a number: 'x'"),
    (f"{HEADER}\n{GOOD}\n2000.5,0,0,0,0,9.8,0\n", 3, "timestamp is not a number"),
    (f"{HEADER}\n{GOOD}\n2000,0,nan,0,0,9.8,0\n", 3, "non-finite"),
    (f"{HEADER}\n{GOOD}\n1000,0,0,0,0,9.8,0\n", 3, "timestamp repeats"),
    (f"{HEADER}\n{GOOD}\n\n999,0,0,0,0,9.8,0\n", 4, "timestamp goes backwards"),
    ("t_ns,qx,qy,qz,qw\n1,0,0,0,0\n", 2, "zero length"),
    (f"{HEADER}\n{GOOD}\n99999999999999999999999,0,0,0,0,9.8,0\n", 3, "timestamp out of range"),
    (f"{HEADER}\n{GOOD}\n-9223372036854775808,0,0,0,0,9.8,0\n", 3, "timestamp out of range"),  # int64 min

    (f"{HEADER}\n", None, "no samples"),
    ("", None, "empty file"),
    ("\n\n", None, "empty file"),
])
def test_malformed_files_name_file_and_line(tmp_path: Path, text: str, line: int | None, what: str) -> None:
    p = tmp_path / "bad.csv"
    p.write_text(text)
    with pytest.raises(TraceError) as exc:
        load_trace(p)
    where = f"{p}:{line}" if line is not None else str(p)
    assert exc.value.where == where
    assert what in exc.value.what


@pytest.mark.filterwarnings("error")  # the norm must not overflow on the way
def test_huge_quaternion_components_are_normalised(tmp_path: Path) -> None:
    p = tmp_path / "q.csv"
    p.write_text("t_ns,qx,qy,qz,qw\n0,0,0,0,1e300\n1000000,0,0,1e300,1e300\n")
    q = load_trace(p).quaternions()
    s = np.sqrt(0.5)
    np.testing.assert_allclose(q, [[0, 0, 0, 1], [0, 0, s, s]], atol=1e-12)
    p.write_text("t_ns,qx,qy,qz,qw\n0,0,0,0,1\n1000000,0,0,1e-7,1e-7\n")
    with pytest.raises(TraceError, match="zero length") as exc:
        load_trace(p)
    assert exc.value.where == f"{p}:3"


def test_npz_timestamp_out_of_range_is_refused(tmp_path: Path) -> None:
    trace = _imu_trace(5)
    trace.data["t_ns"][4] = np.iinfo(np.int64).max
    write_trace(trace, tmp_path / "t.npz")
    with pytest.raises(TraceError) as exc:
        load_trace(tmp_path / "t.npz")
    assert exc.value.what.startswith("row 4: timestamp out of range")


def test_npz_time_order_error_names_the_row(tmp_path: Path) -> None:
    trace = _imu_trace(5)
    trace.data["t_ns"][3] = trace.data["t_ns"][2]
    write_trace(trace, tmp_path / "r.npz")
    with pytest.raises(TimeOrderError) as exc:
        load_trace(tmp_path / "r.npz")
    assert exc.value.line().startswith(f"{tmp_path / 'r.npz'}: row 3: timestamp repeats")


def test_time_order_error_is_specific(tmp_path: Path) -> None:
    p = tmp_path / "t.csv"
    p.write_text(f"{HEADER}\n{GOOD}\n1000,0,0,0,0,9.8,0\n")
    with pytest.raises(TimeOrderError):
        load_trace(p)


def test_repair_drops_and_reports(tmp_path: Path) -> None:
    p = tmp_path / "t.csv"
    rows = ["1000", "2000", "2000", "1500", "3000", "2500", "4000"]
    p.write_text(HEADER + "\n" + "".join(f"{t},0,0,0,0,9.8,0\n" for t in rows))
    trace = load_trace(p, repair_time=True)
    np.testing.assert_array_equal(trace.t_ns, [1000, 2000, 3000, 4000])
    assert trace.meta["repaired"].startswith("dropped 3 samples")
    assert f"{p}:4" in trace.meta["repaired"]  # the repeated 2000 is on file line 4


def test_check_time_order_keeps_good_trace_unchanged() -> None:
    trace = _imu_trace(5)
    assert check_time_order(trace, repair=True) is trace


@pytest.mark.parametrize("make, what", [
    (lambda p: np.savez(p, data=np.arange(3)), "not an m2p .npz trace"),
    (lambda p: np.savez(p, data=_imu_trace(5).data, kind="imu", meta="[1, 2]"), "meta is a JSON list"),
    (lambda p: p.write_bytes(np.random.default_rng(3).bytes(300)), "not an .npz file (no zip signature)"),
    (lambda p: np.save(p.with_suffix(".npy"), np.arange(3)) or p.with_suffix(".npy").rename(p),
     "not an .npz file"),
    (lambda p: p.write_bytes(b""), "not an .npz file"),
])
def test_npz_that_is_not_a_trace(tmp_path: Path, make, what: str) -> None:
    p = tmp_path / "x.npz"
    make(p)
    with pytest.raises(TraceError) as exc:
        load_trace(p)
    assert exc.value.where == str(p) and what in exc.value.what
    assert "pickled" not in exc.value.what


def test_binary_garbage_is_one_line_error(tmp_path: Path) -> None:
    p = tmp_path / "x.csv"
    p.write_bytes(b"\xff\xfe\x00garbage")
    with pytest.raises(TraceError) as exc:
        load_trace(p)
    assert "not a text trace" in exc.value.what


def test_npz_with_nan_rows_is_refused(tmp_path: Path) -> None:
    trace = _imu_trace(5)
    trace.data["gy"][3] = np.nan
    write_trace(trace, tmp_path / "n.npz")
    with pytest.raises(TraceError) as exc:
        load_trace(tmp_path / "n.npz")
    assert exc.value.what.startswith("row 3: non-finite")


@pytest.mark.parametrize("name", ["head/mmsys18-user1-quaternion.txt", "imu/xio-fusion-sensor_data.csv"])
def test_the_shipped_traces_read_the_same_at_once_and_row_by_row(name, monkeypatch):
    """The one-conversion fast path gives what the row-by-row parse gives, to the bit."""
    import devices.trace_format as tf

    path = Path(__file__).resolve().parents[2] / "data" / name
    calls = []
    fast = tf._parse_rows_at_once
    def recorded(*a):
        out = fast(*a)
        calls.append(out is not None)
        return out

    monkeypatch.setattr(tf, "_parse_rows_at_once", recorded)
    at_once = load_trace(path)
    monkeypatch.setattr(tf, "_parse_rows_at_once", lambda *a: None)
    by_row = load_trace(path)
    assert calls and all(calls)                    # the fast path read every row itself
    assert np.array_equal(at_once.lines, by_row.lines)
    for col in at_once.data.dtype.names:
        assert np.array_equal(at_once.data[col], by_row.data[col], equal_nan=True), col
