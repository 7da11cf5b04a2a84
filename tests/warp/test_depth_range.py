"""GL window depth (a depth buffer with near and far planes) → linear metres: against the
projection maths, against a real GL depth buffer, through image_io and `warpd warp --depth-range`."""

import json

import moderngl
import numpy as np
import pytest

from warp.cli import main
from warp.errors import WarpError
from warp.eye import Fov, linear_depth_from_window
from warp.gpu import read_float, release_framebuffer
from warp.image_io import read_png, read_window_depth, write_depth, write_png
from warp.scene import projection_matrix

FOV = Fov.from_degrees(-45, 45, 40, -40)
RANGES = [(0.05, 100.0), (0.1, 50.0), (1.0, 2.0)]


def window_depth(points: np.ndarray, near: float, far: float) -> np.ndarray:
    """Window depth (glDepthRange 0..1) of eye-space points (N, 3) under warp.scene's projection."""
    clip = np.c_[points, np.ones(len(points))] @ projection_matrix(FOV, near, far).T
    return 0.5 * clip[:, 2] / clip[:, 3] + 0.5


@pytest.mark.parametrize("near, far", RANGES)
def test_window_depth_of_the_projection_converts_back_to_distance(near, far):
    rng = np.random.default_rng(4)
    dist = np.geomspace(near, far, 41)
    rays = np.c_[rng.uniform(-1, 1, (41, 2)), -np.ones(41)]  # off-axis points: depth is along -Z only
    window = window_depth(rays * dist[:, None], near, far)
    np.testing.assert_allclose(linear_depth_from_window(window, near, far), dist, rtol=1e-5)


@pytest.mark.parametrize("near, far", RANGES)
def test_near_and_far_planes_are_0_and_1(near, far):
    out = linear_depth_from_window(np.array([[0.0, 1.0]]), near, far)
    assert out.dtype == np.float32 and out.shape == (1, 2)
    np.testing.assert_allclose(out[0], [near, far], rtol=1e-6)


def test_a_real_gl_depth_buffer_converts_to_the_plane_it_holds(ctx):
    """A tilted plane (-z = 3 + 0.5 x) drawn with the projection into a GL depth buffer:
    the converted read-back equals its analytic distance at every pixel centre."""
    near, far, w, h = 0.1, 50.0, 64, 48
    corners = np.array([(-1.5, -1.5), (1.5, -1.5), (-1.5, 1.5), (1.5, 1.5)])
    dist = 3.0 / (1.0 - 0.5 * corners[:, 0])  # ray (tx, ty, -1) meets the plane at this depth
    verts = np.c_[corners, -np.ones(4)] * dist[:, None]
    prog = ctx.program(
        vertex_shader="#version 330 core\nuniform mat4 u_p; in vec3 in_pos; void main() { gl_Position = u_p * vec4(in_pos, 1.0); }",
        fragment_shader="#version 330 core\nout vec4 f; void main() { f = vec4(1.0); }",
    )
    prog["u_p"].write(projection_matrix(FOV, near, far).T.astype("f4").tobytes())
    vbo = ctx.buffer(verts[[0, 1, 2, 2, 1, 3]].astype("f4").tobytes())
    vao = ctx.vertex_array(prog, [(vbo, "3f", "in_pos")])
    color, depth = ctx.renderbuffer((w, h)), ctx.depth_renderbuffer((w, h))
    fbo = ctx.framebuffer([color], depth)
    try:
        fbo.use()
        fbo.viewport = (0, 0, w, h)
        fbo.clear(depth=1.0)
        ctx.enable(moderngl.DEPTH_TEST)
        vao.render(moderngl.TRIANGLES)
        ctx.disable(moderngl.DEPTH_TEST)
        raw = read_float(fbo, (w, h), attachment=-1)
    finally:
        release_framebuffer(ctx, fbo)
        for obj in (color, depth, vao, vbo, prog):
            obj.release()
    tl, tr, _, _ = FOV.tangents()
    tx = tl + (np.arange(w) + 0.5) / w * (tr - tl)
    expected = np.broadcast_to(3.0 / (1.0 - 0.5 * tx), (h, w))
    np.testing.assert_allclose(linear_depth_from_window(raw, near, far), expected, rtol=1e-4)


@pytest.mark.parametrize(
    "near, far, values, match",
    [
        (0.0, 10.0, [[0.5]], "need 0 < near < far"),
        (2.0, 1.0, [[0.5]], "need 0 < near < far"),
        (0.1, np.inf, [[0.5]], "need 0 < near < far"),
        (0.1, 10.0, [[0.5, 1.25]], r"\[0, 1\], found 1.25 at index \[0, 1\]"),
        (0.1, 10.0, [[-0.01]], r"found -0.01 at index \[0, 0\]"),
        (0.1, 10.0, [[np.nan]], "found nan"),
    ],
)
def test_bad_range_or_values_are_one_warp_error(near, far, values, match):
    with pytest.raises(WarpError, match=match):
        linear_depth_from_window(np.array(values), near, far)


def test_read_window_depth_names_the_file(tmp_path):
    np.save(tmp_path / "z.npy", np.array([[0.2, 3.0]], np.float32))
    with pytest.raises(WarpError, match=r"z\.npy: GL window depth: values must lie in \[0, 1\]"):
        read_window_depth(tmp_path / "z.npy", 0.1, 10.0)
    np.save(tmp_path / "i.npy", np.zeros((2, 2), np.int32))
    with pytest.raises(WarpError, match=r"i\.npy: depth must be a 2-D float array"):
        read_window_depth(tmp_path / "i.npy", 0.1, 10.0)


@pytest.fixture
def frames(tmp_path, pattern):
    """A colour frame with the same depth twice: linear metres, and as a GL depth buffer."""
    img = pattern(96, 80)
    write_png(tmp_path / "in.png", img)
    yy, xx = np.mgrid[0:80, 0:96]
    metres = (2.0 + 0.02 * xx + 0.01 * yy).astype(np.float32)
    write_depth(tmp_path / "metres.npy", metres)
    pts = np.stack([np.zeros_like(metres), np.zeros_like(metres), -metres], axis=-1).reshape(-1, 3)
    np.save(tmp_path / "window.npy", window_depth(pts, 0.05, 100.0).reshape(80, 96))
    return tmp_path


def _args(tmp, depth, out, *extra):
    return ["warp", "--color", str(tmp / "in.png"), "--depth", str(tmp / depth), "--fov=-45,45,40,-40", "--render-pose", "0,0,0,1",
            "--display-pose", "0,0.0174524,0,0.9998477,0.04,0.01,0", "--out", str(tmp / out), *extra]


@pytest.mark.parametrize("mode", ["forward-depth", "reverse-depth"])
def test_depth_range_option_warps_like_the_same_depth_in_metres(frames, mode, capsys):
    assert main(_args(frames, "metres.npy", "a.png", "--mode", mode)) == 0
    assert main(_args(frames, "window.npy", "b.png", "--mode", mode, "--depth-range", "0.05,100", "--json")) == 0
    report = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert report["input"]["depth_range_m"] == [0.05, 100.0]
    a, b = read_png(frames / "a.png").astype(int), read_png(frames / "b.png").astype(int)
    assert (np.abs(a - b) <= 1).mean() > 0.999  # float32 window depth loses a little near far


@pytest.mark.parametrize(
    "depth, extra, message",
    [
        ("metres.npy", ["--depth-range", "0.05,100"], "metres.npy: GL window depth: values must lie in [0, 1], found 2.0 at index [0, 0]"),
        ("window.npy", ["--depth-range", "5,1"], "--depth-range: need 0 < near < far"),
        ("window.npy", ["--depth-range", "0.05"], "--depth-range: expected 2"),
        (None, ["--depth-range", "0.05,100"], "--depth-range: says how to read --depth, which is missing"),
    ],
)
def test_depth_range_errors_are_one_line_and_exit_2(frames, capsys, depth, extra, message):
    args = _args(frames, depth or "x", "bad.png", "--mode", "reverse-depth", *extra)
    if depth is None:
        i = args.index("--depth")
        del args[i : i + 2]
        args[args.index("--mode") : args.index("--mode") + 2] = []
    assert main(args) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ") and message in err[0], err
    assert not (frames / "bad.png").exists()
