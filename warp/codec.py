"""H.264 for streamed frames: a zero-latency encoder, its decoder, and PSNR.

The streaming codec of m2p (``warpd stream-server`` and the closed loop's ``--render``), through
PyAV's libx264 and FFmpeg's h264 decoder. The encoder is tuned for latency the way streaming
runtimes run it: no B-frames, no lookahead, one thread, so each frame in gives exactly one
packet (an Annex B access unit) out at once; ``slices`` is x264's slices per frame (1 = the
whole frame in one slice); the bitrate is held per frame by a one-frame VBV buffer. The decoder
is single-threaded with FFmpeg's low-delay flag, so each packet in gives its frame out at once.

Each call returns the time it took, measured with the clock the caller passes in (an int of
nanoseconds, e.g. ``time.monotonic_ns``); nothing here reads a clock of its own or decides
anything from one.

Images are RGB or RGBA ``uint8`` arrays ``(height, width, 3|4)``, row 0 the top scanline; the
width and height must be even (4:2:0 chroma). Decoded images are RGB.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from fractions import Fraction

import numpy as np

from warp.errors import WarpError

__all__ = ["CodecError", "Encoder", "Decoder", "EncodedFrame", "DecodedFrame", "psnr_db", "psnr_of_mse", "slice_count"]

Clock = Callable[[], int]
"""A monotonic clock in int nanoseconds (``time.monotonic_ns`` or a test's fake)."""

MAX_SIDE_PX = 8192
MAX_SLICES = 64


class CodecError(WarpError):
    """The codec was given something it cannot encode or decode (bad size, corrupt packet)."""


@dataclass(frozen=True)
class EncodedFrame:
    """One encoded frame: ``data`` (an H.264 Annex B access unit), whether it is a keyframe
    (decodable alone), and the clock's readings around the encode (int ns)."""

    data: bytes
    keyframe: bool
    start_ns: int
    end_ns: int

    @property
    def encode_ns(self) -> int:
        """Time the encode took, ns."""
        return self.end_ns - self.start_ns


@dataclass(frozen=True)
class DecodedFrame:
    """One decoded frame: ``image`` (RGB uint8, ``(height, width, 3)``) and the clock's
    readings around the decode (int ns)."""

    image: np.ndarray
    start_ns: int
    end_ns: int

    @property
    def decode_ns(self) -> int:
        """Time the decode took, ns."""
        return self.end_ns - self.start_ns


def _av():
    import av  # PyAV: the streaming codec (libx264, FFmpeg's h264 decoder)

    return av


class Encoder:
    """H.264 encoder of ``width`` × ``height`` frames at ``bitrate_mbps`` (Mbit/s) and
    ``rate_hz`` frames a second, in ``slices`` slices a frame.

    ``encode(image, keyframe=False)`` returns an :class:`EncodedFrame`; ``keyframe=True`` forces
    an IDR frame (after a loss, so a receiver can start again). The first frame is always one.
    """

    def __init__(self, width: int, height: int, *, bitrate_mbps: float, slices: int = 1,
                 rate_hz: float = 90.0, clock: Clock) -> None:
        for name, v in (("width", width), ("height", height)):
            if not isinstance(v, int) or not 2 <= v <= MAX_SIDE_PX or v % 2:
                raise CodecError("codec", f"{name} must be an even integer in 2..{MAX_SIDE_PX}, not {v!r}")
        if not isinstance(slices, int) or not 1 <= slices <= min(MAX_SLICES, height // 2):
            raise CodecError("codec", f"slices must be an integer in 1..{min(MAX_SLICES, height // 2)}, not {slices!r}")
        if not (isinstance(bitrate_mbps, (int, float)) and math.isfinite(bitrate_mbps) and 0.01 <= bitrate_mbps <= 10_000):
            raise CodecError("codec", f"bitrate must be 0.01..10000 Mbit/s, not {bitrate_mbps!r}")
        if not (isinstance(rate_hz, (int, float)) and math.isfinite(rate_hz) and 1 <= rate_hz <= 1000):
            raise CodecError("codec", f"rate must be 1..1000 Hz, not {rate_hz!r}")
        av = _av()
        if "libx264" not in av.codecs_available:
            raise CodecError("codec", "PyAV was built without libx264")
        self.width, self.height, self.slices = width, height, slices
        self.bitrate_mbps, self.rate_hz = float(bitrate_mbps), float(rate_hz)
        self._clock = clock
        self._av = av
        rate = Fraction(rate_hz).limit_denominator(1001)
        ctx = av.CodecContext.create("libx264", "w")
        ctx.width, ctx.height, ctx.pix_fmt = width, height, "yuv420p"
        ctx.time_base, ctx.framerate = 1 / rate, rate
        kbps = max(1, round(bitrate_mbps * 1000))
        ctx.bit_rate = kbps * 1000
        frame_kbit = max(1, round(kbps / rate_hz))     # a one-frame VBV buffer: each frame ~ bitrate / rate
        ctx.options = {
            "preset": "ultrafast", "tune": "zerolatency",
            "x264-params": (f"slices={slices}:bframes=0:rc-lookahead=0:sync-lookahead=0:threads=1"
                            f":keyint=infinite:vbv-maxrate={kbps}:vbv-bufsize={frame_kbit}:repeat-headers=1"),
        }
        ctx.open()
        self._ctx = ctx
        self._pts = 0

    def encode(self, image: np.ndarray, *, keyframe: bool = False) -> EncodedFrame:
        """Encode one frame (RGB or RGBA uint8 of this encoder's size)."""
        if (not isinstance(image, np.ndarray) or image.dtype != np.uint8 or image.ndim != 3
                or image.shape[:2] != (self.height, self.width) or image.shape[2] not in (3, 4)):
            shape = getattr(image, "shape", None)
            raise CodecError("codec", f"expected a uint8 image {self.height}x{self.width}x3 or x4, not {shape}")
        av = self._av
        start = self._clock()
        frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(image), format="rgb24" if image.shape[2] == 3 else "rgba")
        frame.pts = self._pts
        if keyframe or self._pts == 0:
            frame.pict_type = av.video.frame.PictureType.I
        self._pts += 1
        packets = self._ctx.encode(frame)
        end = self._clock()
        if len(packets) != 1:               # zero-latency: one in, one out; anything else is a bug
            raise CodecError("codec", f"the encoder gave {len(packets)} packets for one frame")
        p = packets[0]
        return EncodedFrame(bytes(p), bool(p.is_keyframe), start, end)


class Decoder:
    """H.264 decoder: ``decode(data)`` of one access unit returns a :class:`DecodedFrame`.

    A packet that does not decode (corrupt, or not H.264), or one that gives no frame, raises
    :class:`CodecError`; the decoder stays usable (the next keyframe decodes).
    """

    def __init__(self, *, clock: Clock) -> None:
        av = _av()
        self._av = av
        self._clock = clock
        ctx = av.CodecContext.create("h264", "r")
        ctx.thread_count = 1                # frame threads would hold frames back
        ctx.flags |= av.codec.context.Flags.low_delay
        self._ctx = ctx

    def decode(self, data: bytes) -> DecodedFrame:
        """Decode one access unit (what :meth:`Encoder.encode` produced) to RGB."""
        av = self._av
        start = self._clock()
        try:
            frames = self._ctx.decode(av.Packet(bytes(data)))
            image = frames[-1].to_ndarray(format="rgb24") if frames else None
        except (av.error.FFmpegError, ValueError) as err:
            raise CodecError("codec", f"undecodable frame: {err}") from None
        end = self._clock()
        if image is None:
            raise CodecError("codec", "the packet gave no frame")
        return DecodedFrame(image, start, end)


def psnr_db(a: np.ndarray, b: np.ndarray) -> float:
    """PSNR in dB of the RGB channels of two uint8 images of one size (capped at 100 dB for
    identical images)."""
    if a.shape[:2] != b.shape[:2]:
        raise CodecError("psnr", f"sizes differ: {a.shape[:2]} and {b.shape[:2]}")
    d = a[..., :3].astype(np.float64) - b[..., :3].astype(np.float64)
    return psnr_of_mse(float(np.mean(d * d)))


def psnr_of_mse(mse: float) -> float:
    """PSNR in dB of a mean squared error of 8-bit values: 10 log10(255² / mse), capped at 100 dB
    (identical images): the one PSNR of m2p (the codec's and the closed loop's image error)."""
    return 100.0 if mse <= 1e-10 else min(100.0, 10.0 * math.log10(255.0 ** 2 / mse))


def slice_count(data: bytes) -> int:
    """How many coded slices (NAL unit types 1 and 5) an Annex B access unit holds."""
    n, i = 0, 0
    while True:
        i = data.find(b"\x00\x00\x01", i)
        if i < 0 or i + 3 >= len(data):
            return n
        if data[i + 3] & 0x1F in (1, 5):
            n += 1
        i += 3
