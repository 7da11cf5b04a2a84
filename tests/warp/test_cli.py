"""``warpd``: the one-shot warp command line end to end (real files, real EGL), its JSON
report, its one-line errors, and the help that teaches."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from devices.pose import Pose, angle_between_deg
from warp.cli import main, parse_pose
from warp.errors import WarpError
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
    # a quaternion more than 1 % from unit length is refused, as OpenXR does (XR_ERROR_POSE_INVALID)
    ({"--render-pose": "0,0,0,2"}, "--render-pose: the quaternion must have unit length within 1% (as OpenXR requires of a pose: XR_ERROR_POSE_INVALID), got norm 2"),
    ({"--display-pose": "0,0,0,0.98"}, "--display-pose: the quaternion must have unit length within 1%"),
    ({"--display-pose-end": "0,0,1e300,1e300"}, "--display-pose-end: the quaternion must have unit length within 1%"),
    ({"--display-pose": "1,2,x,4"}, "--display-pose: expected 4 or 7"),
    ({"--display-size": "12by4"}, "--display-size: expected WIDTHxHEIGHT"),
    ({"--color": "MISSING.png"}, "MISSING.png: no such file"),
    ({"--mode": "reverse-depth"}, "--depth: --mode reverse-depth needs a depth map"),
    ({"--scan": "diagonal"}, "invalid choice"),
    ({"--blur-samples": "0"}, "--blur-samples"),
    ({"--out": None}, "required: --out"),
    # positions are bounded (metres), so a huge one is refused rather than overflowing in numpy
    ({"--render-pose": "0,0,0,1,1e300,0,0"}, "--render-pose: position components must be within +-1000 m"),
    ({"--display-pose": "0,0,0,1,0,0,-1000.5", "--mode": "reverse-depth", "--depth": "{tmp}/in.npy"}, "--display-pose: position components must be within +-1000 m"),
    # sizes beyond the GL context's limits ({over} = its largest side + 1): checked before GL allocates
    ({"--color": "{tmp}/wide.png"}, "wide.png: image is {over}x1 pixels; this GL driver takes at most"),
    ({"--display-size": "{over}x4"}, "--display-size: {over}x4 pixels is more than this GL driver allows: at most"),
    # not a regular file: refused before opening (a FIFO would block forever)
    ({"--color": "{tmp}/fifo"}, "fifo: not a regular file (a FIFO)"),
    ({"--color": "{tmp}/folder"}, "folder: is a directory"),
    ({"--color": "/dev/null"}, "/dev/null: not a regular file (a device)"),
    ({"--color": "{tmp}/float.tiff"}, "float.tiff: 32-bit float images are not supported"),
    ({"--mode": "reverse-depth", "--depth": "{tmp}/fifo"}, "fifo: not a regular file (a FIFO)"),
    ({"--mode": "reverse-depth", "--depth": "{tmp}/folder"}, "folder: is a directory"),
    ({"--mode": "reverse-depth", "--depth": "{tmp}/random.npy"}, "random.npy: not an .npy file (no NumPy header)"),
    ({"--mode": "reverse-depth", "--depth": "{tmp}/in.png"}, "in.png: not an .npy file (no NumPy header)"),
    ({"--mode": "reverse-depth", "--depth": "{tmp}/arrays.npz"}, "arrays.npz: not an .npy file (no NumPy header)"),
    ({"--mode": "reverse-depth", "--depth": "{tmp}/truncated.npy"}, "truncated.npy: not a readable .npy array"),
]


@pytest.fixture(scope="session")
def over_limit(gl_session):
    """One pixel more than the largest image side the GL context takes."""
    from warp.gl_limits import max_image_size

    gl_session.__enter__()
    return max(max_image_size(gl_session)) + 1


@pytest.fixture
def odd_inputs(frame, over_limit):
    """Files that are not what --color or --depth expect, beside the good frame."""
    from PIL import Image

    tmp, _ = frame
    os.mkfifo(tmp / "fifo")
    (tmp / "folder").mkdir()
    Image.new("RGB", (over_limit, 1)).save(tmp / "wide.png")
    Image.fromarray(np.ones((4, 5), np.float32)).save(tmp / "float.tiff")
    (tmp / "random.npy").write_bytes(np.random.default_rng(3).bytes(300))
    np.savez(tmp / "arrays.npz", depth=np.ones((80, 96), np.float32))
    (tmp / "truncated.npy").write_bytes((tmp / "in.npy").read_bytes()[:200])
    return tmp, over_limit


@pytest.mark.parametrize("override,message", BAD)
def test_bad_arguments_are_one_line_and_exit_2(odd_inputs, capsys, override, message):
    tmp, over = odd_inputs
    options = {"--color": str(tmp / "in.png"), "--fov": "-50,50,40,-40", "--render-pose": "0,0,0,1", "--display-pose": "0,0,0,1", "--out": str(tmp / "bad.png")}
    options.update({k: v if v is None else v.format(tmp=tmp, over=over) for k, v in override.items()})
    message = message.format(tmp=tmp, over=over)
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


def test_no_command_is_a_usage_error(capsys):
    """Like vr-latency and vr-trace: a missing subcommand is a usage error (exit 2), not help."""
    assert main([]) == 2
    err = capsys.readouterr().err.strip()
    assert err == "error: warpd: the following arguments are required: COMMAND"


@pytest.mark.parametrize("text,orientation", [
    ("0,0,0,1.0099", (0.0, 0.0, 0.0, 1.0)),          # within 1 % of unit length: normalised
    ("0,0.705,0,0.705", (0.0, 0.5 ** 0.5, 0.0, 0.5 ** 0.5)),   # norm 0.99702
    ("0,0.0871557,0,0.9961947", (0.0, 0.0871557, 0.0, 0.9961947)),
])
def test_nearly_unit_quaternions_are_normalised(text, orientation):
    np.testing.assert_allclose(parse_pose(text, "--pose").orientation, orientation, rtol=1e-6)


@pytest.mark.parametrize("text, norm", [
    ("0,0,0,1.0101", "1.0101"), ("0,0,0,0.9899", "0.9899"), ("0,0,0,2", "2"),
    ("0,0,0,1e300", "1e+300"),                        # no overflow on the way to the message
    ("1.7e308,1.7e308,-1.7e308,1.7e308", "inf"),
    ("0,2e-5,0,1e-5", "2.23607e-05"),
])
def test_non_unit_quaternions_are_refused_naming_the_option(text, norm):
    with pytest.raises(WarpError) as err:
        parse_pose(text, "--render-pose")
    assert err.value.where == "--render-pose"
    assert f"got norm {norm} in" in err.value.what and "XR_ERROR_POSE_INVALID" in err.value.what


@pytest.mark.parametrize("orientation", [(0, 0, 0, 0), (0, 1e-12, 0, 0), (float("inf"), 0, 0, 1), (0, float("nan"), 0, 1), (0, 0, 1)])
def test_pose_rejects_zero_or_non_finite_quaternions(orientation):
    with pytest.raises(ValueError, match="orientation"):
        Pose(orientation)


def test_angle_between_huge_quaternions():
    assert angle_between_deg((0, 0, 0, 1e300), (0, 1e300, 0, 1e300)) == pytest.approx(90.0)


def test_16_bit_png_is_scaled_to_8_bits_not_clamped(tmp_path):
    """The review's gradient: Pillow writes it as a 16-bit greyscale PNG; the identity warp must
    give v / 257 (the sRGB encoding kept), not 255 wherever v > 255."""
    from PIL import Image

    v = np.linspace(0, 65535, 3000).reshape(50, 60).astype(np.uint16)
    Image.fromarray(v).save(tmp_path / "g16.png")
    with Image.open(tmp_path / "g16.png") as im:
        assert im.mode.startswith("I")  # a real 16-bit file
    assert main(["warp", "--color", str(tmp_path / "g16.png"), "--fov=-45,45,45,-45", "--render-pose", "0,0,0,1",
                 "--display-pose", "0,0,0,1", "--out", str(tmp_path / "o.png")]) == 0
    out = read_png(tmp_path / "o.png")
    want = np.round(v / 257.0)
    for c in range(3):
        np.testing.assert_allclose(out[..., c].astype(float), want, atol=0)
    assert len(np.unique(out[..., 0])) == 256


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
    (["--pose", "0,0,0,1,0,1e300,0"], "--pose: position components must be within +-1000 m"),
    # within the side limits of llvmpipe, but its 4x multisampled colour buffer would be 4 GiB
    (["--size", "16384x16384"], "--size: 16384x16384 pixels needs a 4096 MiB 4x multisampled colour buffer; at most 2048 MiB"),
    (["--size", "{over}x4"], "--size: {over}x4 pixels is more than this GL driver allows: at most"),
    # --out and --depth-out are written both or neither: s.png must not appear when the depth fails
    (["--size", "8x6", "--depth-out", "{tmp}/no/such/d.npy"], "d.npy: cannot write here"),
    (["--size", "8x6", "--depth-out", "{tmp}/folder"], "folder: cannot write: is a directory"),
    (["--size", "8x6", "--depth-out", "{tmp}/s.png"], "s.png: named twice among the outputs"),
])
def test_scene_bad_arguments_are_one_line(tmp_path, capsys, over_limit, args, message):
    (tmp_path / "folder").mkdir()
    args = [a.format(tmp=tmp_path, over=over_limit) for a in args]
    assert main(["scene", "--out", str(tmp_path / "s.png"), *args]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: ") and message.format(tmp=tmp_path, over=over_limit) in err and "\n" not in err, err
    assert not (tmp_path / "s.png").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["folder"] and list((tmp_path / "folder").iterdir()) == []


@pytest.mark.parametrize("args,message", [
    (["--repeats", "0"], "--repeats: must be >= 1"),
    (["--size", "0x4"], "--size: expected WIDTHxHEIGHT"),
    (["--size", "{over}x4"], "--size: {over}x4 pixels is more than this GL driver allows: at most"),
    (["--size", "16384x16384"], "--size: 16384x16384 pixels needs a 4096 MiB 4x multisampled colour buffer"),
])
def test_bench_bad_arguments_are_one_line(capsys, over_limit, args, message):
    assert main(["bench", *[a.format(over=over_limit) for a in args]]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: ") and message.format(over=over_limit) in err and "\n" not in err, err
