"""`warpd serve` checks every path it will write before the GL context, the tracker or the first
refresh: a sink, --stats-out (and the CSV beside it), --socket, a replayed trace. Each is one line
and exit status 2, nothing created; the control: the same command with a good path runs."""

import os
import sys
from pathlib import Path

import pytest

from warp.cli import main
from warp.sinks import check_output_file, check_sink
from warp.errors import WarpError

sys.path.insert(0, str(Path(__file__).resolve().parent))
from daemon_helpers import SMALL  # noqa: E402


def _bad_paths(tmp: Path) -> list[tuple[list[str], str]]:
    (tmp / "a-file").write_text("x")
    (tmp / "taken.json").mkdir()
    (tmp / "csvdir.json").write_text("{}")
    (tmp / "csvdir.csv").mkdir()
    (tmp / "notsock").write_text("x")
    (tmp / "movie.mp4").mkdir()
    return [
        (["--sink", "video:/nonexistent/x.mp4"], "--sink video:/nonexistent/x.mp4: the folder '/nonexistent' does not exist"),
        (["--sink", f"video:{tmp}/a-file/x.mp4"], f"--sink video:{tmp}/a-file/x.mp4: '{tmp}/a-file' is not a folder"),
        (["--sink", f"video:{tmp}/movie.mp4"], f"--sink video:{tmp}/movie.mp4: is a directory, not a file"),
        (["--sink", f"png:{tmp}/a-file"], f"--sink png:{tmp}/a-file: '{tmp}/a-file' is not a folder"),
        (["--sink", f"png:{tmp}/a-file/deeper/x"], f"--sink png:{tmp}/a-file/deeper/x: '{tmp}/a-file' is not a folder"),
        (["--sink", "shm:../etc"], "--sink shm:../etc: the name must be"),
        (["--stats-out", f"{tmp}/taken.json"], f"--stats-out {tmp}/taken.json: is a directory, not a file"),
        (["--stats-out", f"{tmp}/csvdir.json"], f"--stats-out {tmp}/csvdir.json: {tmp}/csvdir.csv: is a directory, not a file"),
        (["--stats-out", f"{tmp}/no/such/s.json"], f"--stats-out {tmp}/no/such/s.json: the folder '{tmp}/no/such' does not exist"),
        (["--tracker", f"replay:{tmp}/none.csv"], f"--tracker replay:{tmp}/none.csv: no such file"),
        (["--tracker", f"replay:{tmp}"], f"--tracker replay:{tmp}: is a directory"),
    ]


def test_bad_paths_are_one_line_before_anything_runs(tmp_path, capsys):
    sock = tmp_path / "run" / "warpd.sock"
    for args, want in _bad_paths(tmp_path):
        assert main(["serve", "--socket", str(sock), *SMALL, "--frames", "5", *args]) == 2, args
        err = capsys.readouterr().err
        assert err.startswith(f"error: {want}") and err.count("\n") == 1 and "Traceback" not in err, (args, err)
        assert not sock.exists() and not (tmp_path / "run").exists(), args     # nothing was started
    assert main(["serve", "--socket", str(tmp_path / "notsock"), *SMALL, "--frames", "5"]) == 2
    err = capsys.readouterr().err
    assert err == f"error: --socket {tmp_path}/notsock: exists and is not a socket; remove it or choose another --socket\n"
    assert not list(tmp_path.glob("**/*.partial"))


def test_the_same_paths_done_right_run(tmp_path, capsys, serve_keeps_mesa_environment):
    """The control: the checks pass good paths (a video into an existing folder, a PNG folder to
    be created, stats beside them), and the run writes them."""
    sock = tmp_path / "run" / "warpd.sock"
    args = ["--sink", f"video:{tmp_path}/seen.mp4", "--stats-out", f"{tmp_path}/s.json", "--frames", "5"]
    assert main(["serve", "--socket", str(sock), *SMALL, *args]) == 0, capsys.readouterr().err
    assert (tmp_path / "seen.mp4").stat().st_size > 0 and (tmp_path / "s.csv").exists()
    check_sink(f"png:{tmp_path}/new/folder")          # created at open, its nearest parent is writable
    assert not (tmp_path / "new").exists()


def test_check_output_file_and_sink_kinds(tmp_path):
    assert check_output_file(tmp_path / "x.json") is None
    assert check_output_file(tmp_path) == "is a directory, not a file"
    assert check_output_file("/dev/null") == "exists and is not a regular file"
    for spec in ("jpeg:x", "video:", "png:", "nothing"):
        with pytest.raises(WarpError, match=f"--sink {spec}: must be null"):
            check_sink(spec)
    check_sink("null")
    check_sink(f"shm:m2p-test-{os.getpid()}")
