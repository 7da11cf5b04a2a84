"""The benchmark runs end to end on a tiny frame and reports every case (no timing asserted)."""

import numpy as np

from devices.pose import Pose
from warp.benchmark import TARGETS, cpu_remap_maps, format_results, run_benchmark
from warp.eye import DisplaySpec, EyeBuffer, Fov
from warp.reference import reference_rotation_warp


def test_benchmark_reports_every_case_and_target(ctx):
    r = run_benchmark((48, 40), repeats=1, ctx=ctx, bands=4)
    expected = {"blit", "rotation_per_scanline", "rotation_per_scanline_slerp", "rotation_blur_4", "forward_depth", "forward_depth_uniform_8px", "reverse_depth", "continuous_4", "readback", "cpu_maps_numpy", "cpu_remap_cv2"}
    assert set(r["cases"]) == expected
    assert all(r["cases"][c]["ms"] > 0 for c in expected), r["cases"]
    assert set(r["targets"]) == {"rotation_per_scanline", "forward_depth", "continuous_4_vs_single"}
    assert r["targets"]["rotation_per_scanline"]["max"] == TARGETS["rotation_per_scanline"]
    text = format_results(r)
    assert "renderer: " in text and "target rotation_per_scanline" in text


def test_forward_cell_sweep_adds_cases_and_their_errors(ctx):
    r = run_benchmark((48, 40), repeats=1, ctx=ctx, bands=4, forward_cells=(4, 16))
    assert {"forward_depth_4px", "forward_depth_16px"} <= set(r["cases"])
    assert all(r["ratios_to_blit"][f"forward_depth_{c}px"] > 0 for c in (4, 16))
    errors = r["forward_cell_error"]
    assert set(errors) == {"4px", "8px", "16px"}
    assert all(0.0 < e < 255.0 for e in errors.values())


def test_cpu_maps_are_the_same_warp_as_the_reference(euler_pose, pattern):
    """The CPU baseline does the same work: its maps, fed to a bilinear remap, give the
    reference image (sampled in sRGB bytes instead of linear light, hence the tolerance)."""
    import cv2
    fov = Fov.from_degrees(-45, 45, 40, -40)
    eye = EyeBuffer(pattern(96, 80), Pose(), fov)
    display = DisplaySpec(96, 80, fov, "top-to-bottom")
    start, end = euler_pose(3, 1), euler_pose(-2)
    mx, my = cpu_remap_maps(eye, display, start, end)
    out = cv2.remap(eye.color, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
    ref, has = reference_rotation_warp(eye, display, start, end, interp="slerp")
    inner = has & np.roll(has, 1, 0) & np.roll(has, -1, 0) & np.roll(has, 1, 1) & np.roll(has, -1, 1)
    assert np.abs(out[..., :3].astype(float) - ref[..., :3])[inner].mean() < 2.0


def test_quick_runs_print_no_verdicts(ctx):
    r = run_benchmark((48, 40), repeats=1, ctx=ctx, bands=4)
    judged, quick = format_results(r), format_results(r, judged=False)
    assert ("met" in judged or "MISSED" in judged) and "not judged" not in judged
    assert "MISSED" not in quick and " met" not in quick
    assert sum(line.startswith("target ") and line.endswith("not judged") for line in quick.splitlines()) == len(r["targets"])


def test_warpd_bench_quick_says_not_judged(capsys):
    from warp.cli import main

    assert main(["bench", "--quick", "--size", "48x40", "--repeats", "1"]) == 0
    out = capsys.readouterr().out
    assert "MISSED" not in out and "not judged" in out
