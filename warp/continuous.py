"""Continuous warp: the display is warped in B bands across the scan direction, each with the
poses a callback supplies for that band's own photon times, into the same (scissored) image.

A caller racing the beam makes the callback block until just before scanout reaches the band
and then return the newest poses; offline, the callback simply looks poses up in a trace.

The callback gets a :class:`warp.scan.Band` and returns ``(pose_first, pose_last)`` (world
from eye at the photon time of the band's first and last scanline; ``pose_last`` may be None)
or ``(pose_first, pose_last, age_first_ns, age_last_ns)`` when the compositor should apply
warp-age limits. Any warp of the common interface (warp.compositor) can be driven: the band's
poses are turned into the whole-display poses whose per-scanline interpolation passes through
them at the band's scanlines (geodesic extension of the band's slerp), so a band is rendered
exactly as its own poses say.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from devices.pose import Pose, slerp
from warp.errors import WarpError
from warp.scan import Band, bands

__all__ = ["BandPoses", "BandView", "band_views", "frame_poses_for_band", "warp_bands", "render_band", "ContinuousWarp"]

BandPoses = Callable[[Band], tuple]
"""Band → (pose_first, pose_last | None[, age_first_ns, age_last_ns])."""


@dataclass(frozen=True, slots=True)
class BandView:
    """What one band was warped with: the band, its poses and ages as the callback gave them."""

    band: Band
    pose_first: Pose
    pose_last: Pose
    age_first_ns: int | None = None
    age_last_ns: int | None = None


def _view(band: Band, supplied: tuple) -> BandView:
    if not isinstance(supplied, tuple) or len(supplied) not in (2, 4) or not isinstance(supplied[0], Pose):
        raise WarpError(f"band {band.index}", "the pose callback must return (pose_first, pose_last) or (pose_first, pose_last, age_first_ns, age_last_ns)")
    first, last = supplied[0], supplied[1] if supplied[1] is not None else supplied[0]
    if not isinstance(last, Pose):
        raise WarpError(f"band {band.index}", f"pose_last must be a Pose or None, got {type(last).__name__}")
    if len(supplied) == 4:
        a0, a1 = int(supplied[2]), int(supplied[3] if supplied[3] is not None else supplied[2])
        return BandView(band, first, last, a0, a1)
    return BandView(band, first, last)


def frame_poses_for_band(view: BandView) -> tuple[Pose, Pose]:
    """Whole-display (first, last scanline) poses whose interpolation at the band's scanline
    fractions gives the band's own poses."""
    b = view.band
    if b.t_last <= b.t_first:
        return view.pose_first, view.pose_first
    span = b.t_last - b.t_first
    return slerp(view.pose_first, view.pose_last, -b.t_first / span), slerp(view.pose_first, view.pose_last, (1.0 - b.t_first) / span)


def band_views(width: int, height: int, direction: str, count: int, band_poses: BandPoses) -> "list[tuple[Band, Callable[[], BandView]]]":
    """The bands in scan order, each with a thunk that calls the callback when it is due."""
    return [(b, (lambda b=b: _view(b, band_poses(b)))) for b in bands(width, height, direction, count)]


def warp_bands(width: int, height: int, direction: str, count: int, band_poses: BandPoses,
               render_band: Callable[[BandView], None]) -> list[BandView]:
    """The one band loop: the ``count`` bands of a ``width`` x ``height`` display in scan order,
    each one's poses asked of ``band_poses`` just before it is due and handed to ``render_band``
    (which warps that band into its scissor: :meth:`ContinuousWarp.render` plainly, the
    compositor with limits, fade and layers). Returns the views as the callback gave them."""
    used = []
    for _band, due in band_views(width, height, direction, count, band_poses):
        view = due()
        render_band(view)
        used.append(view)
    return used


def render_band(warp: object, source, display, view: BandView, target) -> None:
    """Warp one band: the whole-display poses that pass through the band's own, scissored to it."""
    start, end = frame_poses_for_band(view)
    warp.render(source, display, start, end, target, scissor=view.band.rect)


class ContinuousWarp:
    """Drives ``warp`` (any warp of the common interface) band by band.

    Without limits or layers; :meth:`warp.compositor.Compositor.composite_continuous` adds them.
    """

    def __init__(self, warp: object, bands: int = 16) -> None:
        if int(bands) != bands or bands < 1:
            raise WarpError("bands", f"must be a positive integer, got {bands!r}")
        self.warp, self.bands = warp, int(bands)

    def render(self, source, display, band_poses: BandPoses, target) -> list[BandView]:
        """Warp every band in scan order, calling ``band_poses`` just before each; returns what was used."""
        return warp_bands(target.width, target.height, display.scan_direction, self.bands, band_poses,
                          lambda view: render_band(self.warp, source, display, view, target))
