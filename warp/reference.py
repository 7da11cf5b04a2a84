"""An independent numpy implementation of the rotation-only warp, for small images.

It shares no code path with the shader: poses are interpolated per scanline with
devices.pose.slerp (quaternions) or by lerping scipy matrices, rays go through the poses'
world matrices, sampling is GL-style bilinear (texel centres at +0.5, clamp to edge) done in
linear light, and everything is indexed as displayed (row 0 top), so a test that compares it
with the shader pins the scan direction and the image-origin convention at once.
"""

from __future__ import annotations

import numpy as np

from devices.pose import Pose, slerp
from warp.color import linear_to_srgb, srgb_to_linear
from warp.eye import DisplaySpec, EyeBuffer
from warp.errors import WarpError
from warp.scan import scanline_count, scanline_of

__all__ = ["srgb_to_linear", "linear_to_srgb", "reference_rotation_warp", "display_rays"]  # the first two from warp.color


def display_rays(display: DisplaySpec) -> np.ndarray:
    """(H, W, 3) rays (tan x, tan y, -1) through the displayed pixel centres, row 0 top."""
    tl, tr, tu, td = display.fov.tangents()
    w, h = display.width_px, display.height_px
    tx = tl + (np.arange(w) + 0.5) / w * (tr - tl)
    ty = tu - (np.arange(h) + 0.5) / h * (tu - td)  # row 0 is the top: largest tan y
    gx, gy = np.meshgrid(tx, ty)
    return np.stack([gx, gy, -np.ones_like(gx)], axis=-1)


def _bilinear(lin: np.ndarray, col: np.ndarray, row: np.ndarray) -> np.ndarray:
    """GL LINEAR filtering with CLAMP_TO_EDGE at continuous texel coordinates (centre = i)."""
    h, w = lin.shape[:2]
    c0, r0 = np.floor(col).astype(int), np.floor(row).astype(int)
    fc, fr = (col - c0)[..., None], (row - r0)[..., None]
    ci = [np.clip(c0, 0, w - 1), np.clip(c0 + 1, 0, w - 1)]
    ri = [np.clip(r0, 0, h - 1), np.clip(r0 + 1, 0, h - 1)]
    top = lin[ri[0], ci[0]] * (1 - fc) + lin[ri[0], ci[1]] * fc
    bot = lin[ri[1], ci[0]] * (1 - fc) + lin[ri[1], ci[1]] * fc
    return top * (1 - fr) + bot * fr


def reference_rotation_warp(
    eye: EyeBuffer,
    display: DisplaySpec,
    pose_start: Pose,
    pose_end: Pose | None = None,
    *,
    interp: str = "lerp",
    edge: str = "black",
    blur_samples: int = 1,
    blur_extent: float = 1.0,
) -> tuple[np.ndarray, np.ndarray]:
    """Warp ``eye`` to ``display``: returns (image (H, W, 4) uint8 sRGB row 0 top, has_source (H, W) bool).

    ``blur_samples`` > 1 averages (in linear light) that many samples on the source-image line
    from the warped position toward the unwarped one (the same display ray read in the source
    eye without rotation), covering ``blur_extent`` of it; samples with no source count black."""
    if interp not in ("slerp", "lerp") or edge not in ("black", "clamp"):
        raise WarpError("reference", f"bad interp {interp!r} or edge {edge!r}")
    w, h = display.width_px, display.height_px
    end = pose_start if pose_end is None else pose_end
    n = scanline_count(w, h, display.scan_direction)
    line = scanline_of(w, h, display.scan_direction)
    src_from_world = eye.pose.inverse_matrix()[:3, :3]
    mats = np.empty((n, 3, 3))
    for i in range(n):
        ti = i / max(n - 1, 1)
        if interp == "slerp":
            mats[i] = src_from_world @ slerp(pose_start, end, ti).matrix()[:3, :3]
        else:
            mats[i] = (1 - ti) * (src_from_world @ pose_start.matrix()[:3, :3]) + ti * (src_from_world @ end.matrix()[:3, :3])
    rays = np.einsum("hwij,hwj->hwi", mats[line], display_rays(display))
    ahead = rays[..., 2] < 0
    sl, sr, su, sd = eye.fov.tangents()
    sh, sw = eye.color.shape[:2]

    def source_uv(r: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        z = np.where(r[..., 2] < 0, -r[..., 2], 1.0)
        u = (r[..., 0] / z - sl) / (sr - sl)
        v_top = (su - r[..., 1] / z) / (su - sd)  # 0 at the top row of the source image
        return u, v_top

    lin = srgb_to_linear(eye.color[..., :3] / 255.0)

    def sample(u: np.ndarray, v_top: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        inside = ahead & (u >= 0) & (u <= 1) & (v_top >= 0) & (v_top <= 1)
        ok = inside if edge == "black" else ahead
        return np.where(ok[..., None], _bilinear(lin, u * sw - 0.5, v_top * sh - 0.5), 0.0), ok

    u, v = source_uv(rays)
    rgb, has_source = sample(u, v)
    if blur_samples > 1:
        u0, v0 = source_uv(display_rays(display))
        acc = np.zeros_like(rgb)
        for i in range(blur_samples):
            k = i * blur_extent / (blur_samples - 1)
            acc += sample(u + k * (u0 - u), v + k * (v0 - v))[0]
        rgb = acc / blur_samples
    out = np.empty((h, w, 4), dtype=np.uint8)
    out[..., :3] = np.round(linear_to_srgb(rgb) * 255.0).astype(np.uint8)
    out[..., 3] = 255
    return out, has_source
