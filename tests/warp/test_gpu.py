"""warp.gpu: the one origin flip (upload and read-back), scissor in displayed pixels, sRGB
filtering in linear light, and the shader loader."""

import re
from pathlib import Path

import moderngl
import numpy as np
import pytest

from devices.pose import Pose
from warp.errors import WarpError
from warp.eye import EyeBuffer, Fov
from warp.gpu import DisplayTarget, EyeTextures, expand_includes, fullscreen_vao, load_program, read_float, release_framebuffer, shader_source
from warp.reference import linear_to_srgb, srgb_to_linear

FOV = Fov.from_degrees(-45, 45, 40, -40)


def blit(ctx, tex: EyeTextures, target: DisplayTarget, scissor=None) -> None:
    prog = load_program(ctx, "blit")
    tex.color.use(0)
    prog["u_color"].value = 0
    target.use(scissor)
    fullscreen_vao(ctx, prog).render(moderngl.TRIANGLES, vertices=3)


def test_upload_and_readback_round_trip_exactly(ctx, pattern):
    img = pattern(96, 80)
    tex = EyeTextures(ctx, EyeBuffer(img, Pose(), FOV))
    target = DisplayTarget(ctx, 96, 80)
    target.clear()
    blit(ctx, tex, target)
    np.testing.assert_array_equal(target.read(), img)


def test_top_row_of_the_array_is_the_top_of_the_gl_image(ctx):
    """Pins the convention: array row 0 goes to texture v = 1 (GL's top)."""
    img = np.zeros((8, 4, 4), np.uint8)
    img[0] = (255, 0, 0, 255)  # top row red
    img[1:] = (0, 0, 255, 255)
    tex = EyeTextures(ctx, EyeBuffer(img, Pose(), FOV))
    raw = np.frombuffer(tex.color.read(), np.uint8).reshape(8, 4, 4)  # GL order: first row = bottom
    np.testing.assert_array_equal(raw[-1, 0], (255, 0, 0, 255))
    np.testing.assert_array_equal(raw[0, 0], (0, 0, 255, 255))


def test_depth_is_uploaded_flipped_as_float_metres(ctx):
    depth = np.arange(12, dtype=np.float32).reshape(3, 4) + 0.5
    tex = EyeTextures(ctx, EyeBuffer(np.zeros((3, 4, 4), np.uint8), Pose(), FOV, depth))
    raw = np.frombuffer(tex.depth.read(), np.float32).reshape(3, 4)
    np.testing.assert_array_equal(raw[::-1], depth)


@pytest.mark.parametrize("components", [1, 2, 4])
def test_read_float_returns_row_0_top_as_stored(ctx, components):
    """A float attachment written bottom-up in GL order reads back top row first, unchanged."""
    w, h = 5, 3
    values = (np.arange(h * w * components, dtype=np.float32).reshape(h, w, components) - 7.25) * 1.5
    tex = ctx.texture((w, h), components, values.tobytes(), dtype="f4")  # GL order: first row = bottom
    fbo = ctx.framebuffer([tex])
    try:
        out = read_float(fbo, (w, h), components=components)
    finally:
        release_framebuffer(ctx, fbo)
        tex.release()
    expected = values[::-1] if components > 1 else values[::-1, :, 0]
    assert out.dtype == np.float32
    np.testing.assert_array_equal(out, expected)


@pytest.mark.parametrize("rect", [(0, 0, 10, 5), (20, 30, 7, 11), (90, 75, 6, 5)])
def test_scissor_is_given_in_displayed_pixels_row_0_top(ctx, rect):
    target = DisplayTarget(ctx, 96, 80)
    target.clear()
    target.clear((1.0, 1.0, 1.0, 1.0), scissor=rect)
    out = target.read()
    x, y, w, h = rect
    expected = np.zeros((80, 96), bool)
    expected[y : y + h, x : x + w] = True
    np.testing.assert_array_equal(out[..., 0] == 255, expected)


def test_scissor_outside_the_display_is_an_error(ctx):
    with pytest.raises(WarpError, match="outside"):
        DisplayTarget(ctx, 16, 16).gl_rect((20, 0, 4, 4))


def test_colour_is_filtered_in_linear_light(ctx):
    """Sampling halfway between a black and a white texel gives linear 0.5 (sRGB 188), not 128."""
    img = np.zeros((1, 2, 4), np.uint8)
    img[0, 1] = 255
    img[..., 3] = 255
    tex = EyeTextures(ctx, EyeBuffer(img, Pose(), FOV))
    target = DisplayTarget(ctx, 3, 1)  # centre pixel samples u = 0.5: halfway between the texels
    target.clear()
    blit(ctx, tex, target)
    expected = round(float(linear_to_srgb(0.5)) * 255)
    assert expected == 188
    np.testing.assert_allclose(target.read()[0, 1, :3], [expected] * 3, atol=1)


def test_srgb_helpers_invert_each_other():
    v = np.linspace(0, 1, 257)
    np.testing.assert_allclose(linear_to_srgb(srgb_to_linear(v)), v, atol=1e-12)


def test_defines_reach_the_shader(ctx):
    prog = load_program(ctx, "rotation_warp", INTERP=1, SLERP_TERMS=1, BLUR_SAMPLES=1, EDGE_CLAMP=False)
    assert "u_m1" in prog  # only declared-and-used in the lerp variant
    prog0 = load_program(ctx, "rotation_warp", INTERP=0, SLERP_TERMS=2, BLUR_SAMPLES=1, EDGE_CLAMP=False)
    assert "u_m1" not in prog0 and "u_axis" in prog0


@pytest.mark.parametrize("name", ["no_such_program", "../gpu"])
def test_missing_shader_is_one_warp_error(ctx, name):
    with pytest.raises(WarpError, match="no such shader"):
        load_program(ctx, name)


def test_compile_error_names_the_file(ctx):
    with pytest.raises(WarpError, match=r"rotation_warp\.glsl: does not compile"):
        load_program(ctx, "rotation_warp", INTERP=0, SLERP_TERMS=1, BLUR_SAMPLES="(", EDGE_CLAMP=0)


SHADERS = Path(__file__).resolve().parents[2] / "warp" / "shaders"
# what load_program can load: warp/shaders/<letters, digits, _>.glsl (included *.inc.glsl are not programs)
PROGRAMS = sorted(p.stem for p in SHADERS.glob("*.glsl") if re.fullmatch(r"[A-Za-z0-9_]+\.glsl", p.name))


def test_program_listing_is_the_loaders():
    """The listing below covers every program: 8 today, each readable by the loader, and the
    included files are not loadable as programs."""
    assert len(PROGRAMS) == 8, PROGRAMS
    for name in PROGRAMS:
        assert shader_source(name)
    for inc in SHADERS.glob("*.inc.glsl"):
        with pytest.raises(WarpError):
            shader_source(inc.name[: -len(".glsl")])


@pytest.mark.parametrize("name", PROGRAMS)
def test_every_shader_file_has_stage_guards(name):
    """Every program file the loader can load has both stage guards, in its own text or in a
    file it includes (the loader compiles exactly the stages whose guard it finds)."""
    text, _ = expand_includes(shader_source(name), f"warp/shaders/{name}.glsl")
    for stage in ("VERTEX_SHADER", "FRAGMENT_SHADER"):
        assert re.search(rf"#\s*(?:el)?if\s+defined\s*\(?\s*{stage}\b", text), f"{name}.glsl has no {stage} guard"


def test_include_expands_shared_files_once_and_keeps_line_origins():
    text, origins = expand_includes('a\n#include "fullscreen_vertex.inc.glsl"\n  #include "fullscreen_triangle.inc.glsl"\nb', "prog.glsl")
    # fullscreen_vertex includes fullscreen_triangle itself; the second #include is dropped.
    assert text.count("vec2 fullscreen_triangle_ndc()") == 1 and "void main()" in text
    lines = text.split("\n")
    assert len(origins) == len(lines)
    assert origins[0] == ("prog.glsl", 1) and origins[-1] == ("prog.glsl", 4) and lines[-1] == "b"
    assert origins[1] == ("warp/shaders/fullscreen_vertex.inc.glsl", 1)
    ndc = lines.index("vec2 fullscreen_triangle_ndc() {")
    assert origins[ndc][0] == "warp/shaders/fullscreen_triangle.inc.glsl"
    assert lines[-2] == "// fullscreen_triangle.inc.glsl already included" and origins[-2] == ("prog.glsl", 3)


def test_compile_error_in_a_program_with_includes_gives_the_program_line(ctx, monkeypatch):
    """Errors after an include (inside another stage's skipped block) point at the right line."""
    import warp.gpu as gpu

    broken = gpu.shader_source("fade").replace("uniform vec2 u_gain;", "uniform vec2 u_gain")
    line = next(i for i, text in enumerate(broken.split("\n"), start=1) if text.startswith("out vec4 f_color"))
    monkeypatch.setattr(gpu, "shader_source", lambda name: broken)
    with pytest.raises(WarpError, match=rf"fade\.glsl: does not compile: .*\bfade\.glsl:{line}:"):
        load_program(ctx, "fade")


@pytest.mark.parametrize(
    "line, message",
    [
        ('#include "no_such.inc.glsl"', r"prog\.glsl:2: #include: no such file warp/shaders/no_such\.inc\.glsl"),
        ("#include <rotate.inc.glsl>", r"prog\.glsl:2: #include needs a quoted"),
        ('#include "../gpu.py"', r"prog\.glsl:2: #include needs a quoted"),
        ('#include "blit.glsl"', r"prog\.glsl:2: #include needs a quoted"),
    ],
)
def test_bad_include_is_one_warp_error_naming_file_and_line(line, message):
    with pytest.raises(WarpError, match=message):
        expand_includes(f"x\n{line}\n", "prog.glsl")


def test_every_program_compiles_with_its_includes(ctx):
    """Every program file that includes shared code links (the shared files resolve)."""
    programs = {
        "blit": {},
        "fade": {},
        "layer_near_field": {},
        "depth_reverse": {"STEPS": 4, "REFINE": 2, "EDGE_CLAMP": 0, "MAX_DEPTH_M": "5000.0"},
        "depth_forward": {"EDGE_CLAMP": 0, "MAX_DEPTH_M": "5000.0"},
        "rotation_warp": {"INTERP": 1, "SLERP_TERMS": 1, "BLUR_SAMPLES": 1, "EDGE_CLAMP": 0},
    }
    for name, defines in programs.items():
        assert "#include" in shader_source(name)
        load_program(ctx, name, **defines).release()
