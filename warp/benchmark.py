"""The compositor benchmark: each warp's cost as a ratio to a plain textured copy of the same
size, measured in one run on one GL context (``warpd bench``, ``bench/warp_compositor.py``).

Every case renders a stereo frame (two eyes of ``width`` x ``height``) and ends with
``ctx.finish()``, so the GPU work (llvmpipe: the CPU rasteriser threads) is inside the timed
interval; each case is repeated and the median reported. GL timer queries are recorded too,
but only reported when the driver gives real numbers (llvmpipe answers ~1 ns). Read-back of
the displayed images is timed separately, and the same per-scanline rotation warp is done on
the CPU with ``cv2.remap`` on maps built with numpy (OpenCV is a dev-only dependency).
"""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable

import moderngl
import numpy as np

from devices.pose import Pose, slerp
from warp.continuous import ContinuousWarp
from warp.eye import DisplaySpec, EyeBuffer, Fov
from warp.gpu import DisplayTarget, EyeTextures, fullscreen_vao, load_program
from warp.reference import display_rays
from warp.rotation import RotationWarp

__all__ = ["run_benchmark", "format_results", "verdict", "cpu_remap_maps", "TARGETS"]

TARGETS = {"rotation_per_scanline": 1.15, "forward_depth": 2.0, "continuous_16_vs_single": 1.5}
"""The issue's ceilings: ratio to the blit (continuous: to the single-pass warp)."""


def _yaw(deg: float, pitch: float = 0.0) -> Pose:
    from scipy.spatial.transform import Rotation

    return Pose(tuple(Rotation.from_euler("YX", [deg, pitch], degrees=True).as_quat()))


def _time(fn: Callable[[], None], ctx: moderngl.Context, repeats: int, baseline: Callable[[], None] | None = None) -> dict:
    """Median wall time of ``fn()`` + ``ctx.finish()``. With ``baseline``, each repeat times the
    baseline right before and after ``fn`` and the median of the per-repeat ratios is kept too:
    on a shared machine the load drifts, and neighbouring timings see the same load."""

    def once(f: Callable[[], None]) -> float:
        t0 = time.perf_counter()
        f()
        ctx.finish()
        return time.perf_counter() - t0

    for _ in range(3):  # warm-up: shader compile, llvmpipe's JIT variants, first-use allocations
        fn()
        ctx.finish()
        if baseline:
            once(baseline)
    wall, base, ratios, gpu = [], [], [], []
    query = ctx.query(time=True)
    for _ in range(repeats):
        before = once(baseline) if baseline else 0.0
        t0 = time.perf_counter()
        with query:
            fn()
        ctx.finish()
        wall.append(time.perf_counter() - t0)
        gpu.append(query.elapsed)
        if baseline:
            after = once(baseline)
            base += [before, after]
            ratios.append(wall[-1] / (0.5 * (before + after)))
    med_gpu = statistics.median(gpu)
    out = {"ms": statistics.median(wall) * 1e3, "min_ms": min(wall) * 1e3, "gpu_ms": med_gpu / 1e6 if med_gpu > 1000 else None}
    if baseline:
        # Primary: the median of the per-repeat ratios to the neighbouring baselines (load that
        # drifts hits both alike); the ratio of the fastest runs is kept to show the spread.
        out["ratio"] = statistics.median(ratios)
        out["ratio_fastest"] = min(wall) / min(base)
    return out


def cpu_remap_maps(eye: EyeBuffer, display: DisplaySpec, start: Pose, end: Pose) -> tuple[np.ndarray, np.ndarray]:
    """float32 (H, W) source x/y pixel maps (row 0 top) of the per-scanline rotation warp
    (top-to-bottom, slerp per row), built with numpy; off-image pixels map outside."""
    h = display.height_px
    rays = display_rays(display)
    src_from_world = eye.pose.rotation.as_matrix().T
    mats = np.stack([src_from_world @ slerp(start, end, i / max(h - 1, 1)).rotation.as_matrix() for i in range(h)])
    r = np.einsum("hij,hwj->hwi", mats, rays)
    z = np.where(r[..., 2] < 0, -r[..., 2], np.nan)
    sl, sr, su, sd = eye.fov.tangents()
    sh, sw = eye.color.shape[:2]
    mx = ((r[..., 0] / z - sl) / (sr - sl) * sw - 0.5).astype(np.float32)
    my = ((su - r[..., 1] / z) / (su - sd) * sh - 0.5).astype(np.float32)
    return np.nan_to_num(mx, nan=-1e4), np.nan_to_num(my, nan=-1e4)


def run_benchmark(size: tuple[int, int] = (1080, 1200), repeats: int = 9, ctx: moderngl.Context | None = None, bands: int = 16, forward_cells: tuple[int, ...] = ()) -> dict:
    """Run every case on one context; returns a JSON-able dict of medians and ratios.

    ``forward_cells``: extra cases ``forward_depth_<c>px`` (the forward warp with ``cell_px=c``)
    plus ``forward_cell_error``: for each cell size (and the default 8), the mean absolute error
    (1/255, colour) of the forward warp of the scene moved 10 cm sideways against the scene
    rendered there, over pixels every cell size covers — the cost/accuracy trade-off of the
    cell size at this resolution."""
    from warp.context import create_context
    from warp.scene import render_scene

    own = ctx is None
    ctx = ctx or create_context()
    width, height = size
    fov = Fov.from_degrees(-45, 45, 45, -45)  # display = source fov: the warp reads texels as densely as the copy
    display = DisplaySpec(width, height, fov, "top-to-bottom", 90.0)
    eyes = [render_scene(ctx, _yaw(0.0), fov, width, height), render_scene(ctx, Pose((0, 0, 0, 1), (0.064, 0, 0)), fov, width, height)]
    sources = [EyeTextures(ctx, e) for e in eyes]
    targets = [DisplayTarget(ctx, width, height) for _ in eyes]
    start, end = _yaw(1.0, 0.5), _yaw(3.5, -0.5)  # 300 deg/s over one 90 Hz frame, roughly

    blit = load_program(ctx, "blit")
    blit_vao = fullscreen_vao(ctx, blit)

    def copy() -> None:
        for s, t in zip(sources, targets):
            s.color.use(0)
            blit["u_color"].value = 0
            t.use()
            blit_vao.render(moderngl.TRIANGLES, vertices=3)

    def warp_all(warp) -> Callable[[], None]:
        def run() -> None:
            for s, t in zip(sources, targets):
                warp.render(s, display, start, end, t)
        return run

    results: dict = {"renderer": ctx.info.get("GL_RENDERER", "unknown"), "size": f"2 x {width} x {height}", "repeats": repeats, "cases": {}}
    cases = results["cases"]
    cases["blit"] = _time(copy, ctx, repeats)
    lerp_warp, slerp_warp = RotationWarp(ctx, interp="lerp"), RotationWarp(ctx, interp="slerp")
    cases["rotation_per_scanline"] = _time(warp_all(lerp_warp), ctx, repeats, copy)  # the default
    cases["rotation_per_scanline_slerp"] = _time(warp_all(slerp_warp), ctx, repeats, copy)
    cases["rotation_blur_4"] = _time(warp_all(RotationWarp(ctx, blur_samples=4)), ctx, repeats, copy)
    for mode in ("forward-depth", "reverse-depth"):
        try:
            from warp.compositor import warp_class

            cases[mode.replace("-", "_")] = _time(warp_all(warp_class(mode)(ctx)), ctx, repeats, copy)
        except Exception as err:  # the depth warps are another module; report, do not abort
            cases[mode.replace("-", "_")] = {"ms": None, "error": str(err)}

    from warp.depth_forward import ForwardDepthWarp

    # the forward warp's uniform 8 px grid, the design before the adaptive one (the default now)
    cases["forward_depth_uniform_8px"] = _time(warp_all(ForwardDepthWarp(ctx, cell_px=8, coarse_px=8)), ctx, repeats, copy)
    if forward_cells:
        from warp.depth_forward import ForwardDepthWarp

        for cell in forward_cells:
            cases[f"forward_depth_{cell}px"] = _time(warp_all(ForwardDepthWarp(ctx, cell_px=cell)), ctx, repeats, copy)
        results["forward_cell_error"] = _forward_cell_error(ctx, eyes[0], display, sorted({8, *forward_cells}))

    cont = ContinuousWarp(lerp_warp, bands=bands)

    def continuous() -> None:
        for s, t in zip(sources, targets):
            cont.render(s, display, lambda b: (slerp(start, end, b.t_first), slerp(start, end, b.t_last)), t)

    cases[f"continuous_{bands}"] = _time(continuous, ctx, repeats, copy)
    cont_vs_single = _time(continuous, ctx, repeats, warp_all(lerp_warp))["ratio"]
    cases["readback"] = _time(lambda: [t.read() for t in targets], ctx, repeats, copy)

    import cv2

    maps = [cpu_remap_maps(e, display, start, end) for e in eyes]
    cases["cpu_maps_numpy"] = {"ms": statistics.median(_wall(lambda: [cpu_remap_maps(e, display, start, end) for e in eyes], max(1, repeats // 3))) * 1e3, "gpu_ms": None}
    cases["cpu_remap_cv2"] = {
        "ms": statistics.median(_wall(lambda: [cv2.remap(e.color, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT) for e, (mx, my) in zip(eyes, maps)], repeats)) * 1e3,
        "gpu_ms": None,
    }

    base = cases["blit"]["ms"]
    ratios = {name: c.get("ratio", c["ms"] / base if c.get("ms") else None) for name, c in cases.items()}
    ratios["blit"] = 1.0
    single = cases["rotation_per_scanline"]["ms"]
    ratios[f"continuous_{bands}_vs_single"] = cont_vs_single
    ratios["cpu_remap_vs_rotation"] = cases["cpu_remap_cv2"]["ms"] / single
    results["ratios_to_blit"] = ratios
    results["targets"] = {
        "rotation_per_scanline": {"ratio": ratios["rotation_per_scanline"], "max": TARGETS["rotation_per_scanline"]},
        "forward_depth": {"ratio": ratios.get("forward_depth"), "max": TARGETS["forward_depth"]},
        f"continuous_{bands}_vs_single": {"ratio": ratios[f"continuous_{bands}_vs_single"], "max": TARGETS["continuous_16_vs_single"]},
    }
    for t in targets:
        t.release()
    for s in sources:
        s.release()
    if own:
        ctx.release()
    return results


def _forward_cell_error(ctx: moderngl.Context, eye: EyeBuffer, display: DisplaySpec, cells: list[int]) -> dict:
    """Mean absolute colour error (1/255) of the forward warp per cell size, eye moved 10 cm
    to the right, against the scene rendered there; pixels every cell size covers."""
    from warp.depth_forward import ForwardDepthWarp
    from warp.scene import render_scene

    moved = Pose(eye.pose.orientation, tuple(np.asarray(eye.pose.position) + (0.1, 0.0, 0.0)))
    truth = render_scene(ctx, moved, eye.fov, display.width_px, display.height_px).color[..., :3].astype(np.float64)
    source, target = EyeTextures(ctx, eye), DisplayTarget(ctx, display.width_px, display.height_px)
    outs = {}
    for cell in cells:
        warp = ForwardDepthWarp(ctx, cell_px=cell)
        target.clear()
        warp.render(source, display, moved, None, target)
        outs[cell] = target.read()[..., :3].astype(np.float64)
        warp.release()
    source.release()
    target.release()
    covered = np.all([o.max(axis=2) > 0 for o in outs.values()], axis=0)
    return {f"{c}px": float(np.abs(o - truth)[covered].mean()) for c, o in outs.items()}


def _wall(fn: Callable[[], object], repeats: int) -> list[float]:
    fn()
    out = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t0)
    return out


def verdict(target: dict, judged: bool = True) -> str:
    """'met', 'MISSED', or, for a run whose ratios say nothing about the targets (a smoke test on
    a small frame, where fixed per-draw costs dominate), 'not judged'."""
    if not judged or target["ratio"] is None:
        return "not judged"
    return "met" if target["ratio"] <= target["max"] else "MISSED"


def format_results(r: dict, judged: bool = True) -> str:
    """A plain-text table of the benchmark results; ``judged=False`` (``warpd bench --quick``)
    prints the targets without met/MISSED verdicts."""
    lines = [f"renderer: {r['renderer']}", f"frame: {r['size']} (stereo), median of {r['repeats']}", "", f"{'case':32} {'ms/frame':>10} {'x blit':>8}"]
    for name, c in r["cases"].items():
        ms = c.get("ms")
        ratio = r["ratios_to_blit"].get(name)
        lines.append(f"{name:32} {ms:10.2f} {ratio:8.2f}" if ms else f"{name:32} {'n/a':>10}   {c.get('error', '')}")
    lines.append("")
    for name, t in r["targets"].items():
        got = "n/a" if t["ratio"] is None else f"{t['ratio']:.2f}"
        lines.append(f"target {name}: {got} (<= {t['max']}) {verdict(t, judged)}")
    if not judged:
        lines.append("(a quick run on a small frame: fixed costs dominate, so the targets are not judged; run without --quick)")
    return "\n".join(lines)
