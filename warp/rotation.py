"""Rotation-only reverse time warp, interpolated per scanline (the article's "waggle" fix).

For every displayed pixel the display ray (display fov) is rotated from the display eye at that
scanline's pose into the eye the frame was rendered at, and the source is read there. All terms
that do not depend on the scanline are linear in the pixel position and interpolated exactly by
the rasteriser; per pixel only the scanline's weights are evaluated (see rotation_warp.glsl),
so the warp costs little more than a textured copy. Positions are ignored: this warp corrects
orientation only.

Two ways to get the rotation of scanline ``t`` (0 = first scanline, 1 = last) from the poses
of the first and last scanline (see :func:`interpolation_error_deg` for how far apart they are):

* ``interp="lerp"`` (default): a lerp of the two warp matrices, ``M(t) = (1-t) M0 + t M1``, as
  the article describes. Exact at the first and last scanline, off mid-frame by at most
  0.003 / 0.012 / 0.027 degrees for a head turning 100 / 200 / 300 deg/s over a 60 Hz frame
  (:func:`interpolation_error_deg`; a third of a pixel at 300 deg/s on a 12 px/deg panel, a
  few hundredths at 100 deg/s), and the cheapest warp: one multiply-add per pixel.
* ``interp="slerp"``: per-row slerp, ``R(t) = R0 · exp(t · log(R0ᵀ R1))``, exact
  constant-angular-velocity interpolation (Rodrigues with Taylor polynomials of sin and cos
  accurate to float precision); on llvmpipe about 0.3-0.5 of a textured copy dearer than
  the lerp (bench/RESULTS-warp.md).

Options: ``interp``, ``edge="black"|"clamp"``, ``blur_samples`` (N >= 1 motion-blur samples
along the line from the warped to the unwarped source position) and ``blur_extent`` (the
fraction of that line the samples cover, 0..1).
"""

from __future__ import annotations

import math

import moderngl
import numpy as np
from scipy.spatial.transform import Rotation

from devices.pose import Pose
from warp.errors import WarpError
from warp.eye import DisplaySpec
from warp.gpu import DisplayTarget, EyeTextures, Rect, fullscreen_vao, load_program
from warp.scan import gl_scan_coefficients

__all__ = ["RotationWarp", "INTERPOLATIONS", "EDGES", "warp_matrix", "interpolated_matrix", "interpolation_error_deg", "slerp_terms", "slerp_coefficients", "SLERP_TOLERANCE"]

INTERPOLATIONS = ("slerp", "lerp")
EDGES = ("black", "clamp")


def warp_matrix(source_pose: Pose, display_pose: Pose) -> np.ndarray:
    """3x3 rotation taking a ray in the display eye to the same world ray in the source eye."""
    return source_pose.rotation.as_matrix().T @ display_pose.rotation.as_matrix()


def _relative_rotvec(pose_start: Pose, pose_end: Pose) -> np.ndarray:
    """Rotation vector of R0ᵀ R1 (short arc), in the frame of the first scanline's eye."""
    return (pose_start.rotation.inv() * pose_end.rotation).as_rotvec()


def interpolated_matrix(source_pose: Pose, pose_start: Pose, pose_end: Pose, t: float, interp: str = "lerp") -> np.ndarray:
    """The warp matrix of scanline fraction ``t`` the way the shader builds it (float64)."""
    m0 = warp_matrix(source_pose, pose_start)
    if interp == "slerp":
        return m0 @ Rotation.from_rotvec(t * _relative_rotvec(pose_start, pose_end)).as_matrix()
    if interp == "lerp":
        return (1.0 - t) * m0 + t * warp_matrix(source_pose, pose_end)
    raise WarpError("interp", f"must be one of {', '.join(INTERPOLATIONS)}, got {interp!r}")


def interpolation_error_deg(speed_deg_s: float, frame_s: float, fov_half_deg: float = 45.0, samples: int = 33) -> float:
    """Largest angle (degrees) between the rays the lerp and the slerp give, over the frame's
    scanlines and a grid of display rays within ±``fov_half_deg``, for a head turning at
    ``speed_deg_s`` about an oblique axis during ``frame_s`` seconds; source = first pose."""
    axis = np.array([0.3, 1.0, 0.2]) / np.linalg.norm([0.3, 1.0, 0.2])
    start = Pose()
    end = Pose(tuple(Rotation.from_rotvec(axis * np.radians(speed_deg_s * frame_s)).as_quat()))
    g = np.tan(np.radians(np.linspace(-fov_half_deg, fov_half_deg, 9)))
    rays = np.stack([*np.meshgrid(g, g), -np.ones((9, 9))], axis=-1).reshape(-1, 3)
    worst = 0.0
    for t in np.linspace(0.0, 1.0, samples):
        a = rays @ interpolated_matrix(start, start, end, t, "slerp").T
        b = rays @ interpolated_matrix(start, start, end, t, "lerp").T
        cos = np.sum(a * b, axis=1) / (np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1))
        worst = max(worst, float(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))).max()))
    return worst


SLERP_TOLERANCE = 6e-8
"""Truncation error allowed in the shader's sin/cos polynomials: float32's half ulp at 1."""


def slerp_terms(angle_rad: float, tolerance: float = SLERP_TOLERANCE) -> int:
    """How many terms beyond the first the shader's Taylor polynomials of sin(t·angle) and
    1 - cos(t·angle) (t in 0..1) need to be within ``tolerance`` (absolute). The series
    alternate with shrinking terms, so the first omitted one, angle^(2n+2)/(2n+2)! at most,
    bounds the error."""
    a, n = abs(float(angle_rad)), 0
    while a ** (2 * n + 3) / math.factorial(2 * n + 3) > tolerance or a ** (2 * n + 4) / math.factorial(2 * n + 4) > tolerance:
        n += 1
    return max(n, 1)


def slerp_coefficients(angle_rad: float, terms: int) -> tuple[list[float], list[float]]:
    """(sin, cos) coefficients: sin(t a) = t Σ s_k t^(2k), 1 - cos(t a) = t² Σ c_k t^(2k), k = 0..terms."""
    a = float(angle_rad)
    sin_c = [(-1) ** k * a ** (2 * k + 1) / math.factorial(2 * k + 1) for k in range(terms + 1)]
    cos_c = [(-1) ** k * a ** (2 * k + 2) / math.factorial(2 * k + 2) for k in range(terms + 1)]
    return sin_c, cos_c


def _mat3(m: np.ndarray) -> bytes:
    return np.ascontiguousarray(m.T, dtype="f4").tobytes()  # GLSL mat3 is column-major


class RotationWarp:
    """The rotation-only reverse warp (see the module docstring for the options)."""

    def __init__(self, ctx: moderngl.Context, *, interp: str = "lerp", edge: str = "black", blur_samples: int = 1, blur_extent: float = 1.0) -> None:
        if interp not in INTERPOLATIONS:
            raise WarpError("interp", f"must be one of {', '.join(INTERPOLATIONS)}, got {interp!r}")
        if edge not in EDGES:
            raise WarpError("edge", f"must be one of {', '.join(EDGES)}, got {edge!r}")
        if int(blur_samples) != blur_samples or not 1 <= blur_samples <= 64:
            raise WarpError("blur_samples", f"must be an integer 1..64, got {blur_samples!r}")
        if not 0.0 <= blur_extent <= 1.0:
            raise WarpError("blur_extent", f"must be within 0..1, got {blur_extent!r}")
        self.ctx = ctx
        self.interp, self.edge = interp, edge
        self.blur_samples, self.blur_extent = int(blur_samples), float(blur_extent)
        self._programs: dict[int, tuple[moderngl.Program, moderngl.VertexArray]] = {}
        self._program(1)  # compile now, so a broken shader fails at construction

    def _program(self, terms: int) -> tuple[moderngl.Program, moderngl.VertexArray]:
        """The program variant for ``terms`` Taylor terms (slerp) — compiled once, kept."""
        key = terms if self.interp == "slerp" else 0
        if key not in self._programs:
            prog = load_program(self.ctx, "rotation_warp", INTERP=INTERPOLATIONS.index(self.interp), SLERP_TERMS=max(key, 1), BLUR_SAMPLES=self.blur_samples, EDGE_CLAMP=self.edge == "clamp")
            self._programs[key] = prog, fullscreen_vao(self.ctx, prog)
        return self._programs[key]

    def render(self, source: EyeTextures, display: DisplaySpec, pose_start: Pose, pose_end: Pose | None, target: DisplayTarget, *, scissor: Rect | None = None) -> None:
        """Warp ``source`` into ``target`` (inside ``scissor``); see warp.compositor for the contract."""
        if target.size != (display.width_px, display.height_px):
            raise WarpError("display", f"target is {target.width}x{target.height}, display spec {display.width_px}x{display.height_px}")
        end = pose_start if pose_end is None else pose_end
        if self.interp == "slerp":
            rv = _relative_rotvec(pose_start, end)
            angle = float(np.linalg.norm(rv))
            axis = rv / angle if angle > 0.0 else np.array([0.0, 0.0, 1.0])
            terms = slerp_terms(angle)
            p, vao = self._program(terms)
            sin_c, cos_c = slerp_coefficients(angle, terms)
            p["u_axis"].value = tuple(axis.tolist())
            p["u_sin_c"].value = sin_c
            p["u_cos_c"].value = cos_c
        else:
            p, vao = self._program(0)
            p["u_m1"].write(_mat3(warp_matrix(source.pose, end)))
        p["u_display_tan"].value = display.fov.tangents()
        p["u_source_tan"].value = source.fov.tangents()
        p["u_scan"].value = gl_scan_coefficients(target.width, target.height, display.scan_direction)
        p["u_m0"].write(_mat3(warp_matrix(source.pose, pose_start)))
        if self.blur_samples > 1:
            p["u_blur_extent"].value = self.blur_extent
        source.color.use(0)
        p["u_color"].value = 0
        target.use(scissor)
        self.ctx.disable(moderngl.BLEND | moderngl.DEPTH_TEST)
        vao.render(moderngl.TRIANGLES, vertices=3)

    def release(self) -> None:
        for prog, vao in self._programs.values():
            vao.release()
            prog.release()
        self._programs.clear()
