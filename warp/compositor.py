"""The compositor: one warp, then the limits (fade), then the layers, into one display target.

The warp interface (every warp class follows it)
================================================

``RotationWarp`` (warp/rotation.py), ``ForwardDepthWarp`` (warp/depth_forward.py) and
``ReverseDepthWarp`` (warp/depth_reverse.py) are classes with exactly::

    __init__(self, ctx: moderngl.Context, **options)
    render(self, source: EyeTextures, display: DisplaySpec,
           pose_start: Pose, pose_end: Pose | None,
           target: DisplayTarget, *, scissor: Rect | None = None) -> None

* ``source``: the eye buffer on the GPU (warp.gpu.EyeTextures): colour, optional depth, the
  pose it was rendered at (world from eye) and its fov.
* ``display``: the panel (warp.eye.DisplaySpec): its fov (may be narrower than the source's:
  overscan), its scan direction. Its pixel size is the target's.
* ``pose_start``, ``pose_end``: the display poses (world from eye, OpenXR axes) at the photon
  time of the FIRST and of the LAST scanline along ``display.scan_direction``
  (top-to-bottom: first = top row; left-to-right: first = left column; ...). Scanline i of N
  uses fraction t = i / (N - 1) between them. ``pose_end=None``: one pose for all scanlines.
* ``target``: warp.gpu.DisplayTarget. ``render`` binds it itself with ``target.use(scissor)``
  and draws every pixel inside ``scissor`` (the whole target when None), black (or clamped,
  per ``edge``) where the source has nothing; it never touches pixels outside the scissor and
  never clears. The caller clears colour (opaque black) and depth (1.0) before the frame
  (``target.clear()``); the continuous warp calls ``render`` once per band.
* ``scissor``: (x, y, w, h) in displayed pixels, x from the left, y from the TOP row.
* Common option: ``edge="black" | "clamp"`` (no source → black, or the nearest source edge texel).
  Options are keyword-only and validated in ``__init__`` (WarpError naming the option).
* Warps do not apply time limits: the compositor clamps the poses it passes (warp.limits)
  and fades the result afterwards.

Layers (warp/layers.py) are composited after the warp, in order, by any object with
``render(self, display, pose_start, pose_end, target, *, scissor=None) -> None`` that blends
into the bound target (linear light; the target is sRGB).
"""

from __future__ import annotations

import importlib
from collections.abc import Sequence

import moderngl

from devices.pose import Pose
from warp.continuous import BandPoses, BandView, frame_poses_for_band, render_band, warp_bands
from warp.errors import WarpError
from warp.eye import DisplaySpec
from warp.gpu import DisplayTarget, EyeTextures, Rect, fullscreen_vao, load_program
from warp.limits import DEFAULT_LIMITS, WarpLimits, fade_gain, limit_pose
from warp.scan import gl_scan_coefficients

__all__ = ["MODES", "warp_class", "Compositor"]

MODES: dict[str, tuple[str, str]] = {
    "rotation": ("warp.rotation", "RotationWarp"),
    "forward-depth": ("warp.depth_forward", "ForwardDepthWarp"),
    "reverse-depth": ("warp.depth_reverse", "ReverseDepthWarp"),
}
"""Warp mode name → (module, class), imported only when the mode is used."""


def warp_class(mode: str) -> type:
    """The warp class of ``mode`` (imported lazily; WarpError for an unknown or missing mode)."""
    if mode not in MODES:
        raise WarpError("mode", f"must be one of {', '.join(MODES)}, got {mode!r}")
    module, name = MODES[mode]
    try:
        return getattr(importlib.import_module(module), name)
    except (ImportError, AttributeError) as err:
        raise WarpError("mode", f"{mode} is not available ({module}.{name}: {err})") from None


class Compositor:
    """One display (one eye): warp the eye buffer, apply the warp-age limits, composite layers.

    ``mode`` picks the warp (``rotation``, ``forward-depth``, ``reverse-depth``), the remaining
    keywords are that warp's options (``edge``, ``interp``, ``blur_samples`` ...). ``layers`` are
    drawn after the warp in order (see the module docstring).
    """

    def __init__(self, ctx: moderngl.Context, display: DisplaySpec, *, mode: str = "rotation", limits: WarpLimits = DEFAULT_LIMITS, layers: Sequence[object] = (), **warp_options: object) -> None:
        self.ctx, self.display, self.mode, self.limits = ctx, display, mode, limits
        self.layers = list(layers)
        cls = warp_class(mode)
        try:
            self.warp = cls(ctx, **warp_options)
        except TypeError as err:  # an option this warp does not have
            raise WarpError(f"{mode} options", str(err).replace(f"{cls.__name__}.__init__()", cls.__name__).replace("__init__()", cls.__name__)) from None
        self._fade = load_program(ctx, "fade")
        self._fade_vao = fullscreen_vao(ctx, self._fade)
        self._target: DisplayTarget | None = None

    def target(self) -> DisplayTarget:
        """The compositor's own display target (created on first use, display-sized)."""
        if self._target is None:
            self._target = DisplayTarget(self.ctx, self.display.width_px, self.display.height_px)
        return self._target

    def _limited(self, source: EyeTextures, pose: Pose, age_ns: int | None) -> Pose:
        return limit_pose(source.pose, pose, 0 if age_ns is None else age_ns, self.limits)

    def _apply_fade(self, target: DisplayTarget, gains: tuple[float, float], t_range: tuple[float, float], scissor: Rect | None) -> None:
        if gains == (1.0, 1.0):
            return
        p = self._fade
        p["u_scan"].value = gl_scan_coefficients(target.width, target.height, self.display.scan_direction)
        p["u_t_range"].value = t_range
        p["u_gain"].value = gains
        target.use(scissor)
        self.ctx.enable(moderngl.BLEND)
        self.ctx.disable(moderngl.DEPTH_TEST)
        self.ctx.blend_func = moderngl.ZERO, moderngl.SRC_COLOR
        self._fade_vao.render(moderngl.TRIANGLES, vertices=3)
        self.ctx.blend_func = moderngl.DEFAULT_BLENDING
        self.ctx.disable(moderngl.BLEND)

    def _layers(self, start: Pose, end: Pose, target: DisplayTarget, scissor: Rect | None) -> None:
        for layer in self.layers:
            layer.render(self.display, start, end, target, scissor=scissor)

    def composite(self, source: EyeTextures, pose_start: Pose, pose_end: Pose | None = None, target: DisplayTarget | None = None, *, age_ns: int | None = None, age_end_ns: int | None = None) -> DisplayTarget:
        """Clear ``target`` (default: the compositor's own), warp ``source`` to the display poses
        of the first and last scanline, fade by pose age, draw the layers; returns the target.

        ``age_ns``/``age_end_ns``: pose age (ns) at the first and last scanline (photon time −
        render pose time); None = no time limit applied (the translation clamp still is)."""
        target = target or self.target()
        end = pose_start if pose_end is None else pose_end
        a1 = age_ns if age_end_ns is None else age_end_ns
        start_l, end_l = self._limited(source, pose_start, age_ns), self._limited(source, end, a1)
        target.clear()
        self.warp.render(source, self.display, start_l, None if pose_end is None else end_l, target)
        if age_ns is not None:
            self._apply_fade(target, (fade_gain(age_ns, self.limits), fade_gain(a1, self.limits)), (0.0, 1.0), None)
        self._layers(start_l, end_l, target, None)
        return target

    def composite_continuous(self, source: EyeTextures, band_poses: BandPoses, bands: int = 16, target: DisplayTarget | None = None) -> tuple[DisplayTarget, list[BandView]]:
        """Continuous warp: ``bands`` bands in scan order, ``band_poses(band)`` called just before
        each is warped (see warp.continuous); limits and layers applied per band."""
        target = target or self.target()
        target.clear()
        used = warp_bands(target.width, target.height, self.display.scan_direction, bands, band_poses,
                          lambda view: self.composite_band(source, view, target))
        return target, used

    def composite_band(self, source: EyeTextures, view: BandView, target: DisplayTarget) -> None:
        """Warp one band (``view.band``, with its poses and ages) into ``target`` without clearing
        anything else: limits, fade and layers applied to the band only."""
        band = view.band
        limited = BandView(band, self._limited(source, view.pose_first, view.age_first_ns),
                           self._limited(source, view.pose_last, view.age_last_ns), view.age_first_ns, view.age_last_ns)
        render_band(self.warp, source, self.display, limited, target)
        if view.age_first_ns is not None:
            gains = (fade_gain(view.age_first_ns, self.limits), fade_gain(view.age_last_ns, self.limits))
            self._apply_fade(target, gains, (band.t_first, band.t_last), band.rect)
        start, end = frame_poses_for_band(limited)
        self._layers(start, end, target, band.rect)

    def release(self) -> None:
        for obj in (self.warp, self._fade_vao, self._fade, self._target):
            if obj is not None and hasattr(obj, "release"):
                obj.release()
