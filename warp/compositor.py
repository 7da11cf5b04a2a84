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
