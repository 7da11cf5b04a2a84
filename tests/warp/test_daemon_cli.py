"""The daemon's command lines: bad options are one line and exit 2 before anything is created;
the sinks write what the display showed (PNG files, an MP4 read back with PyAV); the demo client
with stalls is carried through by re-warps."""

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from warp.cli import main

sys.path.insert(0, str(Path(__file__).resolve().parent))
from daemon_helpers import SMALL, ServeProcess  # noqa: E402


@pytest.fixture(autouse=True)
def _in_process_serve(serve_keeps_mesa_environment):
    """Every test here may run ``serve`` in this process."""


@pytest.mark.parametrize("args, where", [
    (["--frames", "0"], "--frames"),
    (["--continuous", "-2"], "--continuous"),
    (["--stats-out", "/no/such/folder/s.json"], "--stats-out"),
    (["--stats-out", "s.txt"], "--stats-out"),
    (["--sink", "jpeg:x"], "--sink jpeg:x"),
    (["--sink", "video:x.avi"], "--sink video:x.avi"),
    (["--tracker", "bogus"], "--tracker bogus"),
    (["--tracker", "synthetic:yaw_deg=500"], "--tracker synthetic:yaw_deg=500"),
    (["--tracker", "replay:"], "--tracker replay:"),
    (["--metrics", "localhost"], "--metrics"),
    (["--set", "display.width_px=0"], "--set: display.width_px"),
    (["--set", "display.colour=1"], "--set: display.colour"),
    (["--headset", "no-such-headset"], "no-such-headset"),
])
def test_bad_serve_options_are_one_line(tmp_path, capsys, args, where):
    sock = tmp_path / "run" / "warpd.sock"
    assert main(["serve", "--socket", str(sock), *SMALL, *args]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"error: {where}") and err.count("\n") == 1 and "Traceback" not in err, err
    assert not sock.exists()


def test_config_file_options_and_its_errors(tmp_path, capsys):
    good = tmp_path / "serve.toml"
    good.write_text('[serve]\nframes = 20\nset = ["display.width_px=48", "display.height_px=54"]\n'
                    f'stats-out = "{tmp_path / "s.json"}"\n')
    assert main(["serve", "--socket", str(tmp_path / "run" / "a.sock"), "--config", str(good)]) == 0
    import json

    s = json.loads((tmp_path / "s.json").read_text())
    assert s["refreshes"] == 20 and s["size"] == [48, 54]
    bad = tmp_path / "bad.toml"
    bad.write_text("[serve]\nspeed = 3\n")
    assert main(["serve", "--config", str(bad)]) == 2
    assert "serve.speed: unknown option" in capsys.readouterr().err


def test_png_and_video_sinks_show_what_was_displayed(tmp_path):
    import av

    d = ServeProcess(tmp_path, "--sink", f"png:{tmp_path / 'png'}", frames=12).wait_ready()
    assert d.wait() == 0, d.stderr
    pngs = sorted((tmp_path / "png").glob("refresh-*.png"))
    assert len(pngs) == 12
    from PIL import Image

    assert Image.open(pngs[0]).size == (2 * 64, 72)
    video = tmp_path / "seen.mp4"
    d = ServeProcess(tmp_path / "v", "--sink", f"video:{video}", frames=30).wait_ready()
    assert d.wait() == 0, d.stderr
    assert video.exists() and not video.with_name("seen.mp4.partial").exists()
    with av.open(str(video)) as f:
        stream = f.streams.video[0]
        frames = [fr.to_ndarray(format="rgb24") for fr in f.decode(stream)]
        assert float(stream.average_rate) == pytest.approx(75.0, rel=1e-3)
    assert len(frames) == 30 and frames[0].shape == (72, 128, 3)


def test_demo_client_stalls_are_rewarped(tmp_path):
    # the daemon runs until the client is done (a fixed --frames ran out under load before the
    # client had started: 0 new frames), then is stopped
    d = ServeProcess(tmp_path).wait_ready()
    client = subprocess.run([sys.executable, "-m", "warp", "demo-client", "--socket", str(d.sock), "--stall-every", "10",
                             "--stall-ms", "60", "--frames", "60"], capture_output=True, text=True, timeout=300)
    assert client.returncode == 0, client.stderr
    assert d.stop() == 0, d.stderr
    s = d.stats()
    r = d.records()
    assert s["new_frames"] > 10 and s["rewarped"] > 10 and s["clients_dropped"] == 0
    # during a 60 ms stall the display kept going: runs of re-warped refreshes of one frame
    shown = r["frame"] >= 0
    rewarped = shown & (r["new"] == 0)
    longest = max((len(run) for run in np.split(rewarped, np.where(~rewarped)[0]) if len(run)), default=0)
    assert longest >= 4


def test_a_shared_socket_directory_is_refused_and_left_alone(tmp_path, capsys):
    """``--socket DIR/warpd.sock`` in an existing directory open to others (as /tmp is) is one
    line and exit 2, and the directory keeps its mode (the daemon once chmod-ed it to 0700)."""
    shared = tmp_path / "shared"
    shared.mkdir()
    os.chmod(shared, 0o1777)
    assert main(["serve", "--socket", str(shared / "warpd.sock"), *SMALL, "--frames", "2"]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"error: {shared}: is open to other users (mode 1777)") and err.count("\n") == 1, err
    assert (shared.stat().st_mode & 0o7777) == 0o1777 and not (shared / "warpd.sock").exists()
    fresh = tmp_path / "fresh" / "run"                 # a directory the daemon creates is made private
    assert main(["serve", "--socket", str(fresh / "warpd.sock"), *SMALL, "--frames", "2"]) == 0
    assert (fresh.stat().st_mode & 0o777) == 0o700


def test_serve_in_process_sets_lp_num_threads_and_the_fixture_restores_it(tmp_path):
    """What the fixture above guards against happens: an in-process ``serve`` sets LP_NUM_THREADS."""
    os.environ.pop("LP_NUM_THREADS", None)
    assert main(["serve", "--socket", str(tmp_path / "run" / "warpd.sock"), *SMALL, "--frames", "2"]) == 0
    assert os.environ.get("LP_NUM_THREADS") == "0"


def test_stats_table_wraps_a_long_value_within_80_columns():
    """Every miss cause at once (a loaded machine) is one long value: it wraps, nothing is cut."""
    from warp.daemon_cli import _table

    causes = {"late_wakeup": 300, "warp_overran": 4000, "client_slack": 10, "tracker": 20, "other": 50}
    none = {"mean": None}
    s = {"refreshes": 9, "new_frames": 1, "rewarped": 1, "missed": 4380, "miss_causes": causes, "faded": 0, "shown": {},
         "clients_dropped": 0, "warp_ms": none, "wake_jitter_ms": none, "pose_to_photon_ms": none}
    text = _table(s)
    assert max(len(line) for line in text.splitlines()) <= 80
    assert " ".join(text.split()).count("late_wakeup 300, warp_overran 4000, client_slack 10, tracker 20, other 50") == 1
