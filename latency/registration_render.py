"""``vr-latency registration --render --out DIR``: the real compositor in the closed loop.

For every measured refresh of every pipeline, per eye:

* the app stand-in (:class:`warp.scene.Scene`) renders the eye buffer of each frame shown at
  that frame's render pose (the pose the closed loop says the frame was drawn for), wider than the
  display (``OVERSCAN_DEG`` more on every side) so that warps have pixels to show;
* the compositor (:class:`warp.compositor.Compositor`) warps it as ``warpd`` would: a late warp
  with the warp's first- and last-scanline poses (one pose when ``warp.interpolate_scanlines`` is
  false) and their ages, so the compositor applies its own warp-age limits and fade; continuous
  warp band by band (``composite_continuous``) with each band's poses; no warp: the frame as
  rendered, each scanline from the frame it shows (torn frames included);
* the ground truth is the scene rendered independently, band by band (``TRUTH_BANDS`` bands along
  the scan), at the true head orientation at each band's middle photon time: for the comparison,
  only the ``COMPARE_LINES`` scanlines at the middle of each band (the lines whose photon time
  the band's truth pose is exactly), all bands drawn in one pass (``Scene.render_windows``); the
  whole image, band by band, only for the refreshes that go into the strip and the video;
* image error per refresh: mean absolute difference of RGB (0–255, ``mae_255``) and PSNR (dB)
  over those compared scanlines of both eyes (``TRUTH_BANDS x COMPARE_LINES`` lines per eye).

The app's frames are rendered once per frame (not per refresh) straight into the textures the
compositor warps (``Scene.render_texture``: no read-back, no upload). Renders are not
multisampled by default (``samples``): on llvmpipe 4x multisampling makes a render about five
times dearer, and the checker is box-filtered in the shader, so only the boxes' silhouettes
alias, in the app's frames and the truth alike (``samples=4`` is there for comparison).

The display is the pipeline's panel scaled to fit ``MAX_SIZE`` per eye (even sizes; a panel
without ``display.fov_deg`` is assumed to span 90° across). Each eye turns about its own centre,
32 mm left and right of the head's (no neck model), so a rotation warp can be exact and what is
left is registration error plus resampling.

Files written to DIR when the run ends (nothing before; a failed run leaves none of them):
``image-error.json`` (per pipeline, per refresh: refresh, time in the trace, mae_255, psnr_db,
the mean analytic registration error), ``strip-<pipeline>.png`` (``STRIP_REFRESHES`` refreshes
of the left eye: shown | truth | difference × 4, labelled, each row with its refresh, time and
error), ``video-<pipeline>.mp4`` (PyAV, H.264: the first ``VIDEO_SECONDS`` s at the display's
rate, shown beside truth, both eyes, each panel named in a bar over it).
"""

from __future__ import annotations

import json
import math
import os
from fractions import Fraction
from pathlib import Path

import numpy as np

from devices.atomic import atomic_write_many
from devices.pose import Pose, from_rotvec, multiply
from latency.config import PipelineConfig
from latency.errors import LatencyError
from latency.registration import ASSUMED_FOV_DEG, Chunk, Loop, Result
from latency.trace_input import predict
from warp.compositor import Compositor
from warp.context import create_context
from warp.eye import DisplaySpec, EyeBuffer, Fov
from warp.gpu import EyeTextures
from warp.scan import bands as scan_bands, scanline_count
from warp.scene import Scene

__all__ = ["Renderer", "check_out_dir", "render_display", "MAX_SIZE", "TRUTH_BANDS", "COMPARE_LINES", "SAMPLES", "image_error"]

MAX_SIZE = (540, 600)
"""Largest rendered image per eye (width, height), px."""
TRUTH_BANDS = 16
COMPARE_LINES = 4
"""Scanlines compared per truth band, centred on the band's middle scanline."""
SAMPLES = 0
"""Multisampling of the closed loop's scene renders (app frames and truth alike)."""
OVERSCAN_DEG = 10.0
EYE_OFFSET_M = 0.032
STRIP_REFRESHES = 4
VIDEO_SECONDS = 5.0


def check_out_dir(out: str) -> Path:
    """``out`` as a folder that exists or can be made (its parent exists), checked before running."""
    p = Path(out)
    if p.exists() and not p.is_dir():
        raise LatencyError(out, "--out must be a folder, this is a file")
    if not p.exists() and not p.resolve().parent.is_dir():
        raise LatencyError(out, f"--out: its parent folder {p.resolve().parent} does not exist")
    try:                                        # made now: a folder that cannot be made fails before the run
        p.mkdir(exist_ok=True)
    except OSError as err:
        raise LatencyError(out, f"--out: cannot make the folder ({err.strerror or err})") from None
    if not os.access(p, os.W_OK | os.X_OK):
        raise LatencyError(out, "--out: the folder is not writable")
    return p


LABEL_PX = 18
"""Height of a label bar over the strip's columns, its rows and the video's panels (even: H.264)."""
DIFF_GAIN = 4
"""The strip's difference column: |shown - truth| times this."""


def label_bar(spans: list[tuple[int, int, str]], width: int, height: int = LABEL_PX) -> np.ndarray:
    """A dark (height, width, 3) uint8 bar with each text centred over its span of columns (x0, x1)."""
    from PIL import Image, ImageDraw, ImageFont

    img = Image.new("RGB", (width, height), (32, 32, 32))
    draw = ImageDraw.Draw(img)
    font = ImageFont.load_default(size=max(8, height - 6))
    for x0, x1, text in spans:
        box = draw.textbbox((0, 0), text, font=font)
        x = x0 + max(2, (x1 - x0 - (box[2] - box[0])) // 2) if x1 - x0 > box[2] - box[0] else x0 + 2
        draw.text((x, (height - (box[3] - box[1])) // 2 - box[1]), text, fill=(235, 235, 235), font=font)
    return np.asarray(img)


def strip_image(strip: list[tuple[np.ndarray, np.ndarray, dict]], title: str) -> np.ndarray:
    """The strip PNG: a title bar, "shown", "truth", "difference (xN)" over the columns, and over
    each row its refresh, time in the trace, image error and mean registration error."""
    h, w = strip[0][0].shape[:2]
    width = 3 * w
    parts = [label_bar([(0, width, title)], width),
             label_bar([(0, w, "shown"), (w, 2 * w, "truth"), (2 * w, 3 * w, f"difference (x{DIFF_GAIN})")], width)]
    for a, b, rec in strip:
        text = (f"refresh {rec['refresh']} at {rec['t_s']:.3f} s: image error {rec['mae_255']:.1f}/255, "
                f"PSNR {rec['psnr_db']:.1f} dB; registration error {rec['registration_error_deg_mean']:.2f}° (mean)")
        diff = np.clip(DIFF_GAIN * np.abs(a.astype(int) - b.astype(int)), 0, 255).astype(np.uint8)
        parts += [label_bar([(0, width, text)], width), np.concatenate([a, b, diff], axis=1)]
    return np.concatenate(parts, axis=0)


def _even(x: float) -> int:
    return max(2, int(round(x / 2)) * 2)


def render_display(cfg: PipelineConfig, max_size: tuple[int, int] = MAX_SIZE) -> DisplaySpec:
    """The pipeline's panel (one eye), scaled to fit ``max_size``, with its fov and scan direction."""
    d = cfg.display
    scale = min(1.0, max_size[0] / d.width_px, max_size[1] / d.height_px)
    w, h = _even(d.width_px * scale), _even(d.height_px * scale)
    if d.fov_deg is not None:
        f = d.fov_deg
        fov = Fov.from_degrees(f["left"], f["right"], f["up"], f["down"])
    else:
        t = math.tan(math.radians(ASSUMED_FOV_DEG / 2))
        v = math.degrees(math.atan(t * d.height_px / d.width_px))
        fov = Fov.from_degrees(-ASSUMED_FOV_DEG / 2, ASSUMED_FOV_DEG / 2, v, -v)
    return DisplaySpec(w, h, fov, cfg.scanout.direction, float(d.refresh_hz), name=cfg.name)


def _source(display: DisplaySpec) -> tuple[Fov, int, int]:
    """Eye-buffer fov (the display's plus OVERSCAN_DEG on every side) and size (the display's
    pixel density at the centre)."""
    lo, hi = -80.0, 80.0
    l, r, u, d = display.fov.degrees()
    fov = Fov.from_degrees(max(lo, l - OVERSCAN_DEG), min(hi, r + OVERSCAN_DEG), min(hi, u + OVERSCAN_DEG), max(lo, d - OVERSCAN_DEG))
    dt, st = display.fov.tangents(), fov.tangents()
    w = round(display.width_px * (st[1] - st[0]) / (dt[1] - dt[0]))
    h = round(display.height_px * (st[2] - st[3]) / (dt[2] - dt[3]))
    return fov, w, h


def image_error(shown: np.ndarray, truth: np.ndarray) -> tuple[float, float]:
    """(mean absolute error of RGB in 0..255, PSNR in dB: :func:`warp.codec.psnr_of_mse`) between
    two uint8 images."""
    from warp.codec import psnr_of_mse

    d = shown[..., :3].astype(np.int32) - truth[..., :3].astype(np.int32)
    n = d.size
    flat = d.reshape(-1).astype(np.float32)
    mse = float(np.dot(flat, flat)) / n           # BLAS sum of squares
    return float(np.abs(d).sum(dtype=np.int64)) / n, psnr_of_mse(mse)


def _yaw(q: np.ndarray, deg: float) -> np.ndarray:
    """``q`` turned by ``deg`` about the world's +Y (the negative control's wrong warp pose)."""
    return multiply(from_rotvec(np.array([0.0, math.radians(deg), 0.0])), q)


class _Codec:
    """One eye's H.264 stream (:mod:`warp.codec`) at half a streamed config's bitrate, its
    slices and the display's rate; each frame through it once, in frame order, timed by the
    monotonic clock (a measurement, nothing decided by it)."""

    def __init__(self, width: int, height: int, cfg: PipelineConfig) -> None:
        import time
        from warp.codec import Decoder, Encoder
        s = cfg.stream
        assert s is not None
        clock = time.monotonic_ns
        self.width, self.height = width, height       # 4:2:0 needs even sizes: odd ones padded by their edge
        self.enc = Encoder(width + width % 2, height + height % 2, bitrate_mbps=max(0.01, s.bitrate_bps / 2e6), rate_hz=float(cfg.display.refresh_hz),
                           slices=max(1, min(s.slices, height // 2)), clock=clock)
        self.dec = Decoder(clock=clock)

    def through(self, rgba: np.ndarray, frame: int, records: list[dict]) -> np.ndarray:
        """``rgba`` encoded and decoded (RGBA, alpha opaque); a record of the times and PSNR."""
        from warp.codec import psnr_db
        rgb = rgba[..., :3]
        pad = ((0, self.height % 2), (0, self.width % 2), (0, 0))
        packet = self.enc.encode(np.ascontiguousarray(np.pad(rgb, pad, mode="edge") if any(p[1] for p in pad) else rgb))
        out = self.dec.decode(packet.data)
        image = out.image[:self.height, :self.width]
        records.append({"frame": int(frame), "encode_ns": packet.encode_ns, "decode_ns": out.decode_ns,
                        "bytes": len(packet.data), "psnr_db": psnr_db(rgb, image)})
        colour = np.empty(rgba.shape, dtype=np.uint8)
        colour[..., :3], colour[..., 3] = image, 255
        return colour


class _Run:
    """One pipeline's rendering state."""

    def __init__(self, r: "Renderer", cfg: PipelineConfig) -> None:
        self.r, self.cfg = r, cfg
        self.display = render_display(cfg, r.max_size)
        self.comp = Compositor(r.ctx, self.display)
        self.src_fov, self.src_w, self.src_h = _source(self.display)
        d = self.display
        n = scanline_count(d.width_px, d.height_px, d.scan_direction)
        self.n_lines = n
        lines = cfg.scan_lines
        # model scan position of each rendered scanline (scan order)
        self.positions = np.rint(np.arange(n) * (lines - 1) / max(n - 1, 1)).astype(np.int64)
        self.truth_bands = scan_bands(d.width_px, d.height_px, d.scan_direction, min(TRUTH_BANDS, n))
        # the compared scanlines: COMPARE_LINES at the middle of each truth band (scan order)
        self.compare = []
        for b in self.truth_bands:
            k = min(COMPARE_LINES, b.last_line - b.first_line + 1)
            a = (b.first_line + b.last_line + 1 - k) // 2
            ys, xs = self._line_slices(a, a + k - 1)
            y0, y1 = (ys.start or 0, ys.stop if ys.stop is not None else d.height_px)
            x0, x1 = (xs.start or 0, xs.stop if xs.stop is not None else d.width_px)
            self.compare.append((x0, y0, x1 - x0, y1 - y0))
        self.warp_bands = scan_bands(d.width_px, d.height_px, d.scan_direction, cfg.warp.bands) if cfg.warp.mode == "continuous" else None
        self.eyes = [np.array([-EYE_OFFSET_M, 0.0, 0.0]), np.array([EYE_OFFSET_M, 0.0, 0.0])][: r.eyes]
        self.frames: dict[int, list] = {}      # frame id -> per eye: EyeTextures (warped) or colour array (no warp)
        self.records: list[dict] = []
        self.strip: list[tuple[np.ndarray, np.ndarray, dict]] = []
        self.strip_at: set[int] = set()
        self.video = None
        self.video_left = 0
        self.video_path: Path | None = None
        self.r_log = None                       # the run's event log, set by the hook
        # a streamed pipeline: the codec between the server's render and the client (one
        # stream per eye, each at half the config's bitrate), and the client's own warp limit
        self.stream = cfg.stream
        self.unwarped = cfg.warp.mode == "none" or (cfg.stream is not None and cfg.stream.client_warp == "none")
        self.codec: list | None = None
        self.codec_records: list[dict] = []
        if cfg.stream is not None:
            from latency.streaming import limits_of
            self.comp = Compositor(r.ctx, self.display, limits=limits_of(cfg.stream))
            w, h = (self.display.width_px, self.display.height_px) if self.unwarped else (self.src_w, self.src_h)
            self.codec = [_Codec(w, h, cfg) for _ in self.eyes]

    # -- helpers ----------------------------------------------------------------------------------
    def _pose(self, q: np.ndarray, eye: np.ndarray) -> Pose:
        return Pose(tuple(float(v) for v in q), tuple(float(v) for v in eye))

    def _frame_images(self, f: int, q: np.ndarray) -> list:
        got = self.frames.get(f)
        if got is None:
            scene, ctx = self.r.scene, self.r.ctx
            if self.codec is not None:       # rendered, encoded, decoded: what the client receives
                d = self.display
                fov, w, h = (d.fov, d.width_px, d.height_px) if self.unwarped else (self.src_fov, self.src_w, self.src_h)
                got = []
                for e, codec in zip(self.eyes, self.codec):
                    eb = scene.render(self._pose(q, e), fov, w, h, depth=False)
                    colour = codec.through(eb.color, f, self.codec_records)
                    got.append(colour if self.unwarped else EyeTextures(ctx, EyeBuffer(colour, eb.pose, eb.fov)))
            elif self.cfg.warp.mode == "none":
                d = self.display
                got = [scene.render(self._pose(q, e), d.fov, d.width_px, d.height_px, depth=False).color for e in self.eyes]
            else:
                got = [scene.render_texture(self._pose(q, e), self.src_fov, self.src_w, self.src_h) for e in self.eyes]
            self.frames[f] = got
        return got

    def _forget_frames_before(self, f: int) -> None:
        for k in [k for k in self.frames if k < f]:
            for x in self.frames.pop(k):
                if isinstance(x, EyeTextures):
                    x.release()

    def _rows(self, band) -> tuple[slice, slice]:
        x, y, w, h = band.rect
        return slice(y, y + h), slice(x, x + w)

    def _line_slices(self, i0: int, i1: int) -> tuple[slice, slice]:
        """Pixels of scanlines i0..i1 (scan order, inclusive)."""
        d = self.display
        if d.scan_direction == "top-to-bottom":
            return slice(i0, i1 + 1), slice(None)
        if d.scan_direction == "bottom-to-top":
            return slice(d.height_px - 1 - i1, d.height_px - i0), slice(None)
        if d.scan_direction == "left-to-right":
            return slice(None), slice(i0, i1 + 1)
        return slice(None), slice(d.width_px - 1 - i1, d.width_px - i0)

    # -- one chunk ---------------------------------------------------------------------------------
    def chunk(self, loop: Loop, c: Chunk) -> None:
        cfg, r = self.cfg, self.r
        s = loop.showing.refreshes(int(c.shown.refresh[0]), len(c.shown.refresh), self.positions)
        mode = cfg.warp.mode
        o = loop.origin
        for i, n in enumerate(s.refresh.tolist()):
            row = n - cfg.warmup_frames
            frames_i = s.frame[i]
            self._forget_frames_before(int(frames_i.min()))
            # render pose of each frame shown (the analysis has it for frames on its sampled lines)
            poses = {}
            for f in np.unique(frames_i).tolist():
                k = int(np.searchsorted(c.frames, f))
                if k < len(c.frames) and c.frames[k] == f:
                    poses[f] = c.frame_pose[k]
                else:     # a frame torn in between two sampled lines: aimed at its own lines' mean photon time
                    target = int(s.photon[i][frames_i == f].mean())
                    m = loop.log.frame_array("view_measured")[f]
                    poses[f] = predict(loop.ti.sensed(np.array([o + m]), loop.period_ns), np.array([o + target]), loop.method)[0]
            truth_q = loop.ti.truth(np.array([o + int(s.photon[i][(b.first_line + b.last_line) // 2]) for b in self.truth_bands]))
            picture = row in self.strip_at or (self.video is not None and self.video_left > 0)
            shown_eyes, truth_eyes, pairs = [], [], []
            for e_i, eye in enumerate(self.eyes):
                d = self.display
                if self.unwarped:
                    img = np.zeros((d.height_px, d.width_px, 4), dtype=np.uint8)
                    for f in poses:
                        colour = self._frame_images(f, poses[f])[e_i]
                        sel = np.flatnonzero(frames_i == f)
                        for a, b in _runs(sel):
                            ys, xs = self._line_slices(a, b)
                            img[ys, xs] = colour[ys, xs]
                else:
                    img = self._warped(c, s, i, e_i, eye, poses)
                poses_eye = [self._pose(q, eye) for q in truth_q]
                lines = r.scene.render_windows(d.fov, d.width_px, d.height_px, list(zip(poses_eye, self.compare)))
                for (x, y, w, h), t in zip(self.compare, lines):
                    pairs.append((img[y:y + h, x:x + w], t))
                shown_eyes.append(img)
                if picture:       # the whole truth, band by band, for the strip and the video
                    truth = np.zeros_like(img)
                    parts = r.scene.render_windows(d.fov, d.width_px, d.height_px, [(p, b.rect) for p, b in zip(poses_eye, self.truth_bands)])
                    for b, t in zip(self.truth_bands, parts):
                        x, y, w, h = b.rect
                        truth[y:y + h, x:x + w] = t
                    truth_eyes.append(truth)
            mae, psnr = image_error(np.concatenate([a.reshape(-1, 4) for a, _ in pairs]), np.concatenate([t.reshape(-1, 4) for _, t in pairs]))
            rec = {"refresh": int(n), "t_s": round((o + int(s.vsync[i])) / 1e9 - loop.ti.first_ns / 1e9, 6),
                   "mae_255": round(mae, 4), "psnr_db": round(psnr, 3),
                   "registration_error_deg_mean": round(float(np.degrees(c.error[i]).mean()), 5)}
            self.records.append(rec)
            if row in self.strip_at:
                self.strip.append((shown_eyes[0][..., :3].copy(), truth_eyes[0][..., :3].copy(), rec))
            if self.video is not None and self.video_left > 0:
                self._encode(np.concatenate([self._video_labels,
                                             np.concatenate([*shown_eyes, *truth_eyes], axis=1)[..., :3]], axis=0))

    def _warped(self, c: Chunk, s, i: int, e_i: int, eye: np.ndarray, poses: dict) -> np.ndarray:
        cfg, log = self.cfg, self.r_log
        k_of = lambda w: int(np.searchsorted(c.warps, w))   # noqa: E731
        wrong = self.r.wrong_warp_deg

        def band_pose(w: int):
            k = k_of(w)
            if k >= len(c.warps) or c.warps[k] != w:
                raise LatencyError("--render", f"warp {w} is not among the analysed chunk's warps")
            p0, p1 = c.pose_first_unlimited[k], c.pose_last_unlimited[k]
            if wrong:
                p0, p1 = _yaw(p0, wrong), _yaw(p1, wrong)
            a0, a1 = int(c.age_first[k]), int(c.age_last[k])
            return self._pose(p0, eye), (self._pose(p1, eye) if cfg.warp.interpolate_scanlines else None), a0, a1

        if cfg.warp.mode == "late":
            w = int(s.warp[i][0])
            f = int(log.warp_array("frame")[w])
            src = self._frame_images(f, poses[f])[e_i]
            p0, p1, a0, a1 = band_pose(w)
            return self.comp.composite(src, p0, p1, age_ns=a0, age_end_ns=a1 if p1 is not None else None).read()
        # continuous: the warp of each band's middle scanline; one pass per frame the bands show
        mids = [(b.first_line + b.last_line) // 2 for b in self.warp_bands]
        band_warp = [int(s.warp[i][m]) for m in mids]
        band_frame = [int(log.warp_array("frame")[w]) for w in band_warp]
        img = None
        for f in sorted(set(band_frame)):
            src = self._frame_images(f, poses[f])[e_i]

            def cb(band, f=f):
                p0, p1, a0, a1 = band_pose(band_warp[band.index])
                return (p0, p1, a0, a1 if p1 is not None else a0)

            target, _used = self.comp.composite_continuous(src, cb, bands=cfg.warp.bands)
            out = target.read()
            if img is None:
                img = out.copy()
            for b, bf in zip(self.warp_bands, band_frame):
                if bf == f:
                    ys, xs = self._rows(b)
                    img[ys, xs] = out[ys, xs]
        return img

    # -- video ------------------------------------------------------------------------------------
    def open_video(self, out: Path, refreshes: int) -> None:
        import av
        d = self.display
        self.video_path = out / f".video-{_safe(self.cfg.name)}.mp4.partial"
        self._container = av.open(str(self.video_path), mode="w", format="mp4")
        rate = Fraction(self.cfg.display.refresh_hz).limit_denominator(1000)
        stream = self._container.add_stream("libx264", rate=rate)
        panels = ([f"shown, {e} eye" for e in ("left", "right")] + [f"truth, {e} eye" for e in ("left", "right")]
                  if len(self.eyes) == 2 else ["shown", "truth"])
        self._video_labels = label_bar([(i * d.width_px, (i + 1) * d.width_px, t) for i, t in enumerate(panels)],
                                       len(panels) * d.width_px)
        stream.width, stream.height = len(panels) * d.width_px, d.height_px + LABEL_PX
        stream.pix_fmt = "yuv420p"
        stream.options = {"crf": "18"}
        self.video = stream
        self.video_left = min(refreshes, int(VIDEO_SECONDS * float(self.cfg.display.refresh_hz)))

    def _encode(self, rgb: np.ndarray) -> None:
        import av
        frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(rgb), format="rgb24")
        for packet in self.video.encode(frame):
            self._container.mux(packet)
        self.video_left -= 1

    def close_video(self) -> None:
        if self.video is not None:
            for packet in self.video.encode():
                self._container.mux(packet)
            self._container.close()
            self.video = None

    def release(self) -> None:
        self._forget_frames_before(1 << 62)
        self.comp.release()


def _runs(idx: np.ndarray):
    """Consecutive runs (first, last) of sorted indices."""
    if idx.size == 0:
        return []
    cut = np.flatnonzero(np.diff(idx) > 1)
    starts = np.concatenate([[idx[0]], idx[cut + 1]])
    ends = np.concatenate([idx[cut], [idx[-1]]])
    return list(zip(starts.tolist(), ends.tolist()))


def _safe(name: str) -> str:
    return "".join(ch if ch.isalnum() or ch in "-_." else "_" for ch in name)


class Renderer:
    """Renders every pipeline of a ``vr-latency registration --render`` run (see the module
    docstring). ``eyes``: 1 or 2; ``samples``: multisampling of every scene render; ``wrong_warp_deg``: turn every warp pose by this much about +Y
    (a deliberately wrong warp, the negative control of the image-error tests); ``video``:
    write the MP4s."""

    def __init__(self, out: str | os.PathLike, *, eyes: int = 2, max_size: tuple[int, int] = MAX_SIZE,
                 wrong_warp_deg: float = 0.0, video: bool = True, samples: int = SAMPLES) -> None:
        self.out = check_out_dir(str(out))
        self.ctx = create_context()
        self.scene = Scene(self.ctx, samples=samples)
        self.eyes, self.max_size, self.wrong_warp_deg, self.want_video = eyes, max_size, wrong_warp_deg, video
        self.runs: list[_Run] = []
        self._current: _Run | None = None
        self._written = False

    def begin(self, cfg: PipelineConfig):
        """Start a pipeline; returns the ``on_chunk`` hook for :func:`latency.registration`."""
        run = _Run(self, cfg)
        self.runs.append(run)
        self._current = run
        started = [False]

        def hook(loop: Loop, c: Chunk) -> None:
            run.r_log = loop.log
            if not started[0]:
                started[0] = True
                n = loop.refreshes
                run.strip_at = {int(round((j + 1) * (n - 1) / (STRIP_REFRESHES + 1))) for j in range(STRIP_REFRESHES)}
                if self.want_video:
                    self.out.mkdir(exist_ok=True)
                    run.open_video(self.out, n)
            run.chunk(loop, c)
        return hook

    def replay(self, pipeline: str, trace, *, headset: str | None = None, sets=(), seed: int | None = None, **kw) -> Result:
        """:func:`latency.registration` of one pipeline with this renderer in the loop; the result's
        ``image_error`` is filled in."""
        from latency.config import load_pipeline
        from latency.registration import registration
        cfg = load_pipeline(pipeline, headset=headset, sets=list(sets), seed=seed)
        res = registration(pipeline, trace, headset=headset, sets=sets, seed=seed, on_chunk=self.begin(cfg), **kw)
        res.image_error = self.end(res)
        return res

    def end(self, result: Result) -> dict:
        """The ``image_error`` summary of the pipeline just run (and its video finished)."""
        run = self._current
        assert run is not None
        run.close_video()
        mae = np.array([x["mae_255"] for x in run.records])
        psnr = np.array([x["psnr_db"] for x in run.records])

        def s(x: np.ndarray, tail: int) -> dict:
            """p50, the bad tail (``p95`` of an error, ``p5`` of PSNR, whose worst is its low end), mean."""
            return {"p50": round(float(np.percentile(x, 50)), 4), f"p{tail}": round(float(np.percentile(x, tail)), 4),
                    "mean": round(float(x.mean()), 4)}
        out = {"mae_255": s(mae, 95), "psnr_db": s(psnr, 5), "refreshes": len(run.records),
               "size_px": [run.display.width_px, run.display.height_px], "eyes": len(run.eyes)}
        if run.codec is not None and run.codec_records:
            recs = run.codec_records
            enc = np.array([x["encode_ns"] for x in recs]) / 1e6
            dec = np.array([x["decode_ns"] for x in recs]) / 1e6
            cst = run.cfg.stream
            out["codec"] = {"codec": "H.264 (libx264 zero latency, FFmpeg h264)", "frames": len(recs),
                            "bitrate_mbps_per_eye": round(cst.bitrate_bps / 2e6, 4), "slices": run.codec[0].enc.slices,
                            "size_px": [run.codec[0].enc.width, run.codec[0].enc.height],
                            "encode_ms": s(enc, 95), "decode_ms": s(dec, 95),
                            "psnr_db": s(np.array([x["psnr_db"] for x in recs]), 5),
                            "bytes_per_frame_mean": round(float(np.mean([x["bytes"] for x in recs])), 1)}
        return out

    def write(self, results: list[Result]) -> list[Path]:
        """Write image-error.json and the PNG strips, and move the finished videos into place;
        returns the files written."""
        from io import BytesIO
        from PIL import Image

        self.out.mkdir(exist_ok=True)
        files = []
        doc = {"pipelines": [{"pipeline": res.pipeline, "trace": res.trace, "predictor": res.predictor,
                              "image_error": res.image_error, "refreshes": run.records}
                             for res, run in zip(results, self.runs)]}
        files.append((self.out / "image-error.json", lambda f, doc=doc: f.write(json.dumps(doc, indent=1) + "\n"), False))
        for run in self.runs:
            if not run.strip:
                continue
            png = BytesIO()
            Image.fromarray(strip_image(run.strip, f"{run.cfg.name}, left eye")).save(png, format="PNG")
            files.append((self.out / f"strip-{_safe(run.cfg.name)}.png", lambda f, data=png.getvalue(): f.write(data), True))
        atomic_write_many(files, error=LatencyError)
        written: list[Path] = []
        for run in self.runs:
            if run.video_path is not None and run.video_path.exists():
                os.replace(run.video_path, self.out / f"video-{_safe(run.cfg.name)}.mp4")
                run.video_path = None
                written.append(self.out / f"video-{_safe(run.cfg.name)}.mp4")
        self._written = True
        return [path for path, _w, _b in files] + written

    def close(self) -> None:
        """Release GL resources; remove unfinished videos (nothing is left half-written)."""
        for run in self.runs:
            try:
                if run.video is not None:
                    run._container.close()
            except Exception:     # the container may be broken by the very error we are unwinding
                pass
            if run.video_path is not None and run.video_path.exists():
                run.video_path.unlink()
            run.release()
        self.scene.release()
        self.ctx.release()
