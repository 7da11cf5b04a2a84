"""devices.atomic: output is complete or absent, with ordinary permissions."""

import os
import stat

import pytest

from devices.atomic import OutputError, atomic_write


@pytest.mark.parametrize("binary, payload", [(False, "a,b\n1,2\n"), (True, b"\x89PNG\x00\xff")])
def test_writes_whole_file_with_umask_permissions(tmp_path, binary, payload):
    out = tmp_path / "out.bin"
    old = os.umask(0o022)
    try:
        atomic_write(out, lambda f: f.write(payload), binary=binary)
    finally:
        os.umask(old)
    assert (out.read_bytes() if binary else out.read_text()) == payload
    assert stat.S_IMODE(out.stat().st_mode) == 0o644
    assert [p.name for p in tmp_path.iterdir()] == ["out.bin"]


def test_failure_leaves_the_old_file_and_no_temporary(tmp_path):
    out = tmp_path / "trace.csv"
    out.write_text("old\n")

    def half_then_fail(f):
        f.write("new, half")
        raise RuntimeError("writer died")

    with pytest.raises(RuntimeError, match="writer died"):
        atomic_write(out, half_then_fail)
    assert out.read_text() == "old\n"
    assert [p.name for p in tmp_path.iterdir()] == ["trace.csv"]


def test_missing_folder_is_one_line_error_naming_the_path(tmp_path):
    out = tmp_path / "no" / "such" / "x.png"
    with pytest.raises(OutputError) as err:
        atomic_write(out, lambda f: f.write(b""), binary=True)
    assert err.value.where == str(out) and "cannot write" in err.value.what
