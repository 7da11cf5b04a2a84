"""devices.atomic: output is complete or absent, with ordinary permissions."""

import os
import stat

import pytest

from devices.atomic import OutputError, atomic_write, atomic_write_many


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


def _fail(f):
    f.write(b"half")
    raise OSError(28, "No space left on device")


@pytest.mark.parametrize("second, match", [
    ("no/such/folder.npy", "cannot write here"),  # the second temporary cannot be created
    ("fail", "No space left"),  # the second writer fails midway
    ("a-folder", "is a directory"),  # the second destination is a folder: refused before any rename
])
def test_many_files_are_written_all_or_none(tmp_path, second, match):
    (tmp_path / "a-folder").mkdir()
    old = tmp_path / "image.png"
    old.write_bytes(b"old image")
    write = _fail if second == "fail" else (lambda f: f.write(b"depth"))
    target = tmp_path / ("d.npy" if second == "fail" else second)
    with pytest.raises(OutputError, match=match) as err:
        atomic_write_many([(old, lambda f: f.write(b"new image"), True), (target, write, True)])
    assert err.value.where == str(target)
    assert old.read_bytes() == b"old image"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a-folder", "image.png"]
    assert list((tmp_path / "a-folder").iterdir()) == []


def test_many_files_all_appear_on_success(tmp_path):
    atomic_write_many([(tmp_path / "a.png", lambda f: f.write(b"A"), True), (tmp_path / "b.csv", lambda f: f.write("b\n"), False)])
    assert (tmp_path / "a.png").read_bytes() == b"A" and (tmp_path / "b.csv").read_text() == "b\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.png", "b.csv"]


def test_the_same_path_twice_is_refused_before_writing(tmp_path):
    with pytest.raises(OutputError, match="named twice"):
        atomic_write_many([(tmp_path / "x", lambda f: f.write(b"1"), True), (tmp_path / "." / "x", lambda f: f.write(b"2"), True)])
    assert list(tmp_path.iterdir()) == []


def test_a_rename_that_fails_late_removes_the_files_already_placed(tmp_path, monkeypatch):
    """The second rename fails (as on a file system that turned read-only between the two):
    the first new file, already in place, is removed again, so neither output is left."""
    real = os.replace
    calls = []

    def replace(src, dst):
        calls.append(dst)
        if len(calls) == 2:
            raise OSError(30, "Read-only file system")
        return real(src, dst)

    monkeypatch.setattr(os, "replace", replace)
    with pytest.raises(OutputError, match="Read-only"):
        atomic_write_many([(tmp_path / "a.png", lambda f: f.write(b"A"), True), (tmp_path / "b.npy", lambda f: f.write(b"B"), True)])
    assert list(tmp_path.iterdir()) == []
