"""``warpd``: the one-shot warp command line end to end (real files, real EGL), its JSON
report, its one-line errors, and the help that teaches."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from devices.pose import Pose
from warp.cli import main
from warp.eye import DisplaySpec, EyeBuffer, Fov
from warp.image_io import read_png, write_depth, write_png
from warp.reference import reference_rotation_warp

FOV = Fov.from_degrees(-50, 50, 40, -40)


def q(yaw_deg: float, pitch_deg: float = 0.0) -> str:
    return ",".join(f"{v:.9f}" for v in Rotation.from_euler("YX", [yaw_deg, pitch_deg], degrees=True).as_quat())


@pytest.fixture
def frame(tmp_path, pattern):
    img = pattern(96, 80)
    write_png(tmp_path / "in.png", img)
    write_depth(tmp_path / "in.npy", np.full((80, 96), 3.0, np.float32))
    return tmp_path, img


def test_warp_matches_the_reference_and_reports_json(frame, capsys):
    tmp, img = frame
    args = ["warp", "--color", str(tmp / "in.png"), "--fov=-50,50,40,-40", "--render-pose", "0,0,0,1",
            "--display-pose", q(6, 2), "--display-pose-end", q(-4, -1), "--scan", "left-to-right", "--out", str(tmp / "out.png"), "--json"]
    assert main(args) == 0
    report = json.loads(capsys.readouterr().out)
    out = read_png(tmp / "out.png")
    start = Pose(tuple(float(v) for v in q(6, 2).split(",")))
    end = Pose(tuple(float(v) for v in q(-4, -1).split(",")))
    ref, has = reference_rotation_warp(EyeBuffer(img, Pose(), FOV), DisplaySpec(96, 80, FOV, "left-to-right"), start, end)
    np.testing.assert_allclose(out.astype(int), ref.astype(int), atol=1)
    assert report["mode"] == "rotation" and report["display"]["scan"] == "left-to-right"
    assert report["display"]["size"] == [96, 80] and report["input"]["fov_deg"] == pytest.approx([-50, 50, 40, -40])
    assert report["warp_deg"] == pytest.approx(np.hypot(6, 2), abs=0.05)
    assert report["black_fraction"] == pytest.approx(float((~has).mean()), abs=0.01)
    assert "renderer" in report and report["out"] == str(tmp / "out.png")


def test_display_size_and_fov_and_space_separated_negative_fov(frame):
    tmp, _ = frame
    args = ["warp", "--color", str(tmp / "in.png"), "--fov", "-50,50,40,-40", "--display-fov", "-30,30,25,-25",
            "--display-size", "40x30", "--render-pose", "0,0,0,1", "--display-pose", "0,0,0,1", "--edge", "clamp", "--out", str(tmp / "o.png")]
    assert main(args) == 0
    assert read_png(tmp / "o.png").shape == (30, 40, 4)


@pytest.mark.parametrize("mode", ["forward-depth", "reverse-depth"])
def test_depth_modes_run_from_the_command_line(frame, mode):
    tmp, img = frame
    args = ["warp", "--color", str(tmp / "in.png"), "--depth", str(tmp / "in.npy"), "--fov=-50,50,40,-40",
            "--render-pose", "0,0,0,1", "--display-pose", "0,0,0,1,0,0,0", "--mode", mode, "--out", str(tmp / "o.png")]
    assert main(args) == 0
    assert np.abs(read_png(tmp / "o.png")[..., :3].astype(float) - img[..., :3]).mean() < 1.0


BAD = [
    ({"--fov": "-50,50,40"}, "--fov: expected 4"),
    ({"--fov": "50,-50,40,-40"}, "--fov: need -90 < left < right"),
    ({"--render-pose": "0,0,0,0"}, "--render-pose"),
    ({"--display-pose": "1,2,x,4"}, "--display-pose: expected 4 or 7"),
    ({"--display-size": "12by4"}, "--display-size: expected WIDTHxHEIGHT"),
    ({"--color": "MISSING.png"}, "MISSING.png: no such file"),
    ({"--mode": "reverse-depth"}, "--depth: --mode reverse-depth needs a depth map"),
    ({"--scan": "diagonal"}, "invalid choice"),
    ({"--blur-samples": "0"}, "--blur-samples"),
    ({"--out": None}, "required: --out"),
]


@pytest.mark.parametrize("override,message", BAD)
def test_bad_arguments_are_one_line_and_exit_2(frame, capsys, override, message):
    tmp, _ = frame
    options = {"--color": str(tmp / "in.png"), "--fov": "-50,50,40,-40", "--render-pose": "0,0,0,1", "--display-pose": "0,0,0,1", "--out": str(tmp / "bad.png")}
    options.update(override)
    args = ["warp"] + [f"{k}={v}" for k, v in options.items() if v is not None]
    assert main(args) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ") and message in err[0], err
    assert not (tmp / "bad.png").exists()


def test_the_installed_command_prints_no_traceback(tmp_path):
    warpd = Path(sys.executable).with_name("warpd")
    r = subprocess.run([str(warpd), "warp", "--color", str(tmp_path / "none.png"), "--fov=-50,50,40,-40", "--render-pose", "0,0,0,1",
                        "--display-pose", "0,0,0,1", "--out", str(tmp_path / "o.png")], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "Traceback" not in r.stderr
    assert r.stderr.startswith(f"error: {tmp_path / 'none.png'}: no such file")


@pytest.mark.parametrize("argv", [["--help"], ["warp", "--help"]])
def test_help_teaches_with_examples(capsys, argv):
    with pytest.raises(SystemExit) as exit_:
        main(argv)
    assert exit_.value.code == 0
    text = capsys.readouterr().out
    assert "--fov=-50,50,40,-40" in text or "--fov=-45,45,45,-45" in text
    assert "world-from-eye" in text and "examples:" in text


def test_no_command_prints_help(capsys):
    assert main([]) == 0
    assert "warp " in capsys.readouterr().out


def test_scene_writes_the_ground_truth_frame(ctx, tmp_path, capsys):
    """`warpd scene` writes exactly what warp.scene renders, ready as `warpd warp` input."""
    from warp.image_io import read_depth
    from warp.scene import render_scene

    pose = q(10, -5) + ",0.1,0,0"
    assert main(["scene", "--out", str(tmp_path / "s.png"), "--depth-out", str(tmp_path / "s.npy"),
                 "--fov=-50,50,40,-40", "--size", "96x80", "--pose", pose]) == 0
    ctx.__enter__()  # warpd made and released a context of its own: make the session's current again
    want = render_scene(ctx, Pose(tuple(float(v) for v in q(10, -5).split(",")), (0.1, 0.0, 0.0)), FOV, 96, 80)
    np.testing.assert_allclose(read_png(tmp_path / "s.png").astype(int), want.color.astype(int), atol=1)
    np.testing.assert_allclose(read_depth(tmp_path / "s.npy"), want.depth, rtol=1e-5)
    assert "wrote" in capsys.readouterr().err


@pytest.mark.parametrize("args,message", [
    (["--size", "0x4"], "--size"),
    (["--fov=-50,50"], "--fov"),
    (["--pose", "0,0,0"], "--pose"),
])
def test_scene_bad_arguments_are_one_line(tmp_path, capsys, args, message):
    assert main(["scene", "--out", str(tmp_path / "s.png"), *args]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: ") and message in err and "\n" not in err
    assert not (tmp_path / "s.png").exists()
