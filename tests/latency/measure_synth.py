"""Recordings and videos with a known delay, for the measure-rig and measure-video tests (and
bench/measure.py): sudden head movements (minimum-jerk turns from rest to rest), a rig's gyro
and photodiode, a camera's frames with exposure and rolling shutter."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Moves:
    """Turns of ``amp_deg`` (alternating sign, each scaled by 0.6-1.0) lasting ``dur_s``, one
    starting every ``every_s`` (jittered by up to a quarter of it), from ``first_s``."""

    starts_s: np.ndarray
    amps_deg: np.ndarray
    dur_s: float

    @classmethod
    def make(cls, seconds: float, rng: np.random.Generator, amp_deg: float = 15.0, dur_s: float = 0.2,
             every_s: float = 0.8, first_s: float = 0.5) -> Moves:
        base = np.arange(first_s, seconds - every_s, every_s)
        starts = base + rng.uniform(0, every_s / 4, base.size)
        scale = amp_deg * rng.uniform(0.6, 1.0, base.size)
        amps = np.empty(base.size)
        at = 0.0
        for k in range(base.size):          # each turn heads back across zero: the angle stays within +-amp
            amps[k] = scale[k] if at <= 0 else -scale[k]
            at += amps[k]
        return cls(starts, amps, dur_s)

    def _where(self, t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(index of the last turn started, -1 before any; the angle before it; its fraction u)."""
        t = np.asarray(t_s, dtype=np.float64)
        k = np.searchsorted(self.starts_s, t, side="right") - 1
        before = np.concatenate([[0.0], np.cumsum(self.amps_deg)])[np.maximum(k, 0)]
        kk = np.maximum(k, 0)
        u = np.where(k >= 0, (t - self.starts_s[kk] if self.starts_s.size else t) / self.dur_s, 0.0)
        return k, before, u

    def angle(self, t_s: np.ndarray) -> np.ndarray:
        """Degrees at ``t_s`` (seconds); the turns do not overlap."""
        if self.starts_s.size == 0:
            return np.zeros_like(np.asarray(t_s, dtype=np.float64))
        k, before, u = self._where(t_s)
        u = np.clip(u, 0.0, 1.0)
        a = self.amps_deg[np.maximum(k, 0)]
        return np.where(k >= 0, before + a * u ** 3 * (10 - 15 * u + 6 * u * u), 0.0)

    def rate(self, t_s: np.ndarray) -> np.ndarray:
        """Deg/s at ``t_s``."""
        if self.starts_s.size == 0:
            return np.zeros_like(np.asarray(t_s, dtype=np.float64))
        k, _before, u = self._where(t_s)
        a = self.amps_deg[np.maximum(k, 0)]
        inside = (k >= 0) & (u > 0) & (u < 1)
        return np.where(inside, a / self.dur_s * 30 * u * u * (1 - u) ** 2, 0.0)

    def crossing_s(self, k: int, threshold_deg: float) -> float:
        """When turn ``k`` has covered ``threshold_deg`` from its rest (closed form inverted by bisection)."""
        a = abs(self.amps_deg[k])
        lo, hi = 0.0, 1.0
        for _ in range(60):
            mid = 0.5 * (lo + hi)
            if a * mid ** 3 * (10 - 15 * mid + 6 * mid * mid) < threshold_deg:
                lo = mid
            else:
                hi = mid
        return float(self.starts_s[k] + 0.5 * (lo + hi) * self.dur_s)


def rig_lines(moves: Moves, seconds: float, delay_s: float, rng: np.random.Generator, *, rate_hz: float = 1000.0,
              axis: int = 1, bias_dps: float = 0.8, gyro_noise_dps: float = 0.5, counts_per_deg: float = -12.0,
              rest_count: float = 520.0, adc_noise: float = 1.5, start_us: int = 1_234_567,
              jitter_us: int = 30) -> list[str]:
    """The lines a rig would send: micros (32-bit, wrapping), gyro deg/s (the turn on ``axis``,
    bias and white noise on all three), and a photodiode whose count is affine in the displayed
    angle, the head's angle ``delay_s`` earlier (ADC noise, rounded, clipped to 0-1023)."""
    n = int(seconds * rate_hz)
    t = np.arange(n) / rate_hz + rng.uniform(0, jitter_us * 1e-6, n)
    us = (start_us + np.rint(t * 1e6).astype(np.int64)) % (1 << 32)
    g = rng.normal(0, gyro_noise_dps, (n, 3)) + bias_dps
    g[:, axis] += moves.rate(t)
    b = np.clip(np.rint(rest_count + counts_per_deg * moves.angle(t - delay_s) + rng.normal(0, adc_noise, n)), 0, 1023)
    return [f"{u},{x:.3f},{y:.3f},{z:.3f},{int(c)}" for u, (x, y, z), c in zip(us, g, b)]


def render_video(path: str, moves: Moves, *, fps: float, seconds: float, delay_s: float, size=(160, 96),
                 readout_s: float = 0.0, exposure_s: float | None = None, kind: str = "marker",
                 px_per_deg: float = 2.0, subsamples: int = 6, phase_s: float = 0.0) -> dict:
    """Render a camera's video of a moving marker (rows 0-39, a bright bar 6 px wide moving
    ``px_per_deg`` per degree of ``moves``) and a display (rows 56-95) showing the same motion
    ``delay_s`` later: a bar moving the other way at 0.8 the scale (``marker``), or a uniform
    patch whose luma is affine in the angle (``brightness``). Each row is exposed for
    ``exposure_s`` (default half a frame), starting ``readout_s * row / height`` after the
    frame's start (rolling shutter). H.264 through PyAV. Returns the regions' strings."""
    import av

    w, h = size
    exposure = 0.5 / fps if exposure_s is None else exposure_s
    rows = np.arange(h)
    x = np.arange(w, dtype=np.float64)
    frames = int(seconds * fps)
    out = av.open(path, mode="w")
    st = out.add_stream("libx264", rate=int(round(fps)))
    st.width, st.height, st.pix_fmt = w, h, "yuv420p"
    st.options = {"crf": "8", "preset": "ultrafast"}
    u = (np.arange(subsamples) + 0.5) / subsamples
    try:
        for k in range(frames):
            t = phase_s + k / fps + readout_s * rows[:, None] / h + exposure * u[None, :]      # (h, S)
            img = np.full((h, w), 16.0)
            top = rows < 40
            p = 40.0 + px_per_deg * moves.angle(t[top])                                        # (40, S)
            cover = np.clip(np.minimum(x[None, None, :] + 1, p[..., None] + 6) - np.maximum(x[None, None, :], p[..., None]), 0, 1)
            img[top] = 16 + 219 * cover.mean(axis=1)
            bot = rows >= 56
            if kind == "marker":
                q = 110.0 - 0.8 * px_per_deg * moves.angle(t[bot] - delay_s)
                cover = np.clip(np.minimum(x[None, None, :] + 1, q[..., None] + 6) - np.maximum(x[None, None, :], q[..., None]), 0, 1)
                img[bot] = 16 + 219 * cover.mean(axis=1)
            else:
                lum = 120 + 4.0 * moves.angle(t[bot] - delay_s).mean(axis=1)
                img[bot] = np.clip(lum, 16, 235)[:, None]
            rgb = np.repeat(np.clip(np.rint(img), 0, 255).astype(np.uint8)[..., None], 3, axis=2)
            for pkt in st.encode(av.VideoFrame.from_ndarray(rgb, format="rgb24")):
                out.mux(pkt)
        for pkt in st.encode():
            out.mux(pkt)
    finally:
        out.close()
    return {"motion": f"0,0,{w},40", "display": f"0,56,{w},40"}
