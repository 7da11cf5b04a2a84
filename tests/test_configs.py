"""configs: shipped names resolve from any folder; every bad file is one ConfigError naming it."""

import os

import pytest

import configs


@pytest.mark.parametrize("kind, name, stem", [
    ("headsets", "dk2", "dk2"),
    ("pipelines", "carmack/vsync", "vsync"),
    ("pipelines", "timewarp", "timewarp"),      # searched recursively
])
def test_shipped_names_resolve_from_any_folder(tmp_path, monkeypatch, kind, name, stem):
    monkeypatch.chdir(tmp_path)
    path, table = configs.load(kind, name)
    assert path.stem == stem and path.is_file() and table


def make_fifo(p):
    os.mkfifo(p)


@pytest.mark.parametrize("make, what", [
    (None, "no such file"),
    (lambda p: p.mkdir(), "is a directory"),
    (make_fifo, "not a regular file"),
    (lambda p: p.write_bytes(b"name = \"x\"\n\xff\xfe\n"), "not UTF-8 text (byte 0xff at offset 11)"),
    (lambda p: p.write_text("[display\n"), "malformed TOML"),
])
def test_bad_files_are_one_line_errors(tmp_path, make, what):
    p = tmp_path / "bad.toml"
    if make:
        make(p)
    with pytest.raises(configs.ConfigError) as err:
        configs.load("headsets", str(p))
    assert what in err.value.what and str(p) in err.value.where and "\n" not in err.value.line()


def test_unknown_name_lists_the_known_ones():
    with pytest.raises(configs.ConfigError) as err:
        configs.find("headsets", "dk9")
    assert err.value.where == "dk9" and "dk1, dk2" in err.value.what
