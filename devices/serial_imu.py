"""Serial head trackers over pyserial: the MPU-6050 DMP "teapot" packet and opentrack's
"hatire" frame, as a source of :class:`~devices.samples.PoseSample` in OpenXR axes.

Framings (docs/drivers.md has the byte tables, the axis mappings and their sources):

- teapot, 14 bytes: ``$``, 0x02, qw qx qy qz as big-endian int16 / 16384, 0x00, a wrapping
  u8 packet counter, ``\\r\\n`` (i2cdevlib's MPU6050_DMP6 example, InvenSense Teapot demo).
- hatire, 30 bytes, little-endian: u16 0xAAAA, u16 code, float32 rotations (yaw, roll, pitch;
  degrees), float32 translations (cm), u16 0x5555 (opentrack's ``TArduinoData``). Codes 0-999
  are data frames numbered in sequence; 2000 and above are info, init, command and error frames.

The parsers are incremental: :meth:`FrameParser.feed` takes any bytes, returns the complete
frames, and resynchronises on the next header after garbage, also garbage inside a frame.
Serial frames carry no device timestamp, so ``t_ns`` is the host arrival time of the bytes,
read from the source's injected ``clock`` (``time.monotonic_ns`` unless a test passes a fake one).
"""

from __future__ import annotations

import math
import struct
import time
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any, Literal

from scipy.spatial.transform import Rotation

from devices.errors import DeviceError
from devices.samples import PoseSample, Quat, Vec3
from devices.source import Clock, DeviceEvent, EventCallback, SourceBase

__all__ = [
    "Framing", "FRAMINGS", "SerialError", "SerialTimeout", "FrameError",
    "TeapotFrame", "HatireFrame", "decode_teapot", "decode_hatire",
    "FrameParser", "TeapotParser", "HatireParser", "make_parser",
    "teapot_to_openxr", "hatire_to_openxr", "SerialPoseSource", "open_serial_source",
]

Framing = Literal["teapot", "hatire"]
FRAMINGS: tuple[str, ...] = ("teapot", "hatire")


class SerialError(DeviceError):
    """The serial port cannot be opened or read."""


class SerialTimeout(SerialError):
    """No complete frame arrived within the source's timeout."""


class FrameError(DeviceError):
    """Bytes that are not a frame of the expected framing."""


# ---------------------------------------------------------------------------- frames

TEAPOT_SIZE = 14
TEAPOT_HEADER = b"$\x02"
TEAPOT_SCALE = 16384.0
_TEAPOT = struct.Struct(">2s4hBB2s")

HATIRE_SIZE = 30
HATIRE_HEADER = b"\xaa\xaa"
HATIRE_TRAILER = b"\x55\x55"
HATIRE_DATA_CODES = 1000
"""Codes 0..999 number data frames and wrap at 1000."""
_HATIRE = struct.Struct("<HH3f3fH")


@dataclass(frozen=True, slots=True)
class TeapotFrame:
    """A teapot packet: quaternion (w, x, y, z) as sent (int16 / 16384), u8 counter."""

    wxyz: tuple[float, float, float, float]
    counter: int


@dataclass(frozen=True, slots=True)
class HatireFrame:
    """A hatire frame: code, rotations in degrees, translations as sent (cm)."""

    code: int
    yaw_deg: float
    roll_deg: float
    pitch_deg: float
    translation: Vec3

    @property
    def is_data(self) -> bool:
        return self.code < HATIRE_DATA_CODES


def decode_teapot(frame: bytes) -> TeapotFrame:
    """Decode one 14-byte teapot packet; raises :class:`FrameError`.

    Rejects a wrong header, padding or trailer, and a quaternion whose norm is not within
    0.5..1.5 (the DMP sends unit quaternions; anything else is corruption without a checksum).
    """
    if len(frame) != TEAPOT_SIZE:
        raise FrameError("teapot frame", f"length {len(frame)} bytes, expected {TEAPOT_SIZE}")
    head, w, x, y, z, pad, counter, tail = _TEAPOT.unpack(frame)
    if head != TEAPOT_HEADER or pad != 0 or tail != b"\r\n":
        raise FrameError("teapot frame", f"bad framing bytes in {bytes(frame).hex()}")
    q = (w / TEAPOT_SCALE, x / TEAPOT_SCALE, y / TEAPOT_SCALE, z / TEAPOT_SCALE)
    norm = math.sqrt(sum(c * c for c in q))
    if not 0.5 <= norm <= 1.5:
        raise FrameError("teapot frame", f"quaternion norm {norm:.3f} is not close to 1")
    return TeapotFrame(q, counter)


def decode_hatire(frame: bytes) -> HatireFrame:
    """Decode one 30-byte hatire frame; raises :class:`FrameError` (bad header, trailer,
    length, or a rotation/translation that is not a finite number)."""
    if len(frame) != HATIRE_SIZE:
        raise FrameError("hatire frame", f"length {len(frame)} bytes, expected {HATIRE_SIZE}")
    begin, code, yaw, roll, pitch, tx, ty, tz, end = _HATIRE.unpack(frame)
    if begin != 0xAAAA or end != 0x5555:
        raise FrameError("hatire frame", f"bad header or trailer in {bytes(frame).hex()}")
    values = (yaw, roll, pitch, tx, ty, tz)
    if not all(math.isfinite(v) for v in values):
        raise FrameError("hatire frame", f"non-finite value in {values}")
    return HatireFrame(code, yaw, roll, pitch, (tx, ty, tz))


class FrameParser:
    """Incremental framer: feed bytes, get decoded frames, resynchronise after garbage.

    A candidate starts at each header occurrence; when it does not decode (a garbage byte
    inside the frame shifted its trailer), one byte is skipped and the search goes on, so at
    most the damaged frame is lost. Counts ``frames``, ``bad_frames`` and ``garbage_bytes``.
    """

    size: int = 0
    header: bytes = b""

    def __init__(self) -> None:
        self._buf = bytearray()
        self.frames = 0
        self.bad_frames = 0
        self.garbage_bytes = 0

    def _decode(self, frame: bytes) -> Any:  # pragma: no cover - abstract
        raise NotImplementedError

    def feed(self, data: bytes) -> list[Any]:
        buf = self._buf
        buf += data
        out: list[Any] = []
        while True:
            start = buf.find(self.header)
            if start < 0:
                # Keep a tail that could be the start of a header split across reads.
                keep = 0
                for k in range(min(len(self.header) - 1, len(buf)), 0, -1):
                    if buf[-k:] == self.header[:k]:
                        keep = k
                        break
                drop = len(buf) - keep
                self.garbage_bytes += drop
                del buf[:drop]
                return out
            if start:
                self.garbage_bytes += start
                del buf[:start]
            if len(buf) < self.size:
                return out
            try:
                frame = self._decode(bytes(buf[:self.size]))
            except FrameError:
                self.bad_frames += 1
                self.garbage_bytes += 1
                del buf[:1]
                continue
            del buf[:self.size]
            self.frames += 1
            out.append(frame)


class TeapotParser(FrameParser):
    size = TEAPOT_SIZE
    header = TEAPOT_HEADER

    def _decode(self, frame: bytes) -> TeapotFrame:
        return decode_teapot(frame)


class HatireParser(FrameParser):
    size = HATIRE_SIZE
    header = HATIRE_HEADER

    def _decode(self, frame: bytes) -> HatireFrame:
        return decode_hatire(frame)


def make_parser(framing: str) -> FrameParser:
    if framing == "teapot":
        return TeapotParser()
    if framing == "hatire":
        return HatireParser()
    raise SerialError("serial", f"unknown framing {framing!r}, expected one of {', '.join(FRAMINGS)}")


# ---------------------------------------------------------------------------- axes

def teapot_to_openxr(wxyz: tuple[float, float, float, float]) -> Quat:
    """DMP quaternion (world-from-chip, Z-up world) → OpenXR (x, y, z, w), normalised.

    Mount assumed: chip +X to the wearer's right, +Y forward, +Z up. That maps chip axes to
    OpenXR as x' = x, y' = z, z' = -y (a proper rotation), applied to both the world and the
    body frame, so the quaternion's vector part transforms like a vector: (x, z, -y).
    """
    w, x, y, z = wxyz
    n = math.sqrt(w * w + x * x + y * y + z * z)
    return (x / n, z / n, -y / n, w / n)


def hatire_to_openxr(frame: HatireFrame) -> Quat:
    """Hatire angles → OpenXR (x, y, z, w).

    Intrinsic yaw about +Y (up), then pitch about +X (right), then roll about +Z (back);
    right-handed, so positive yaw turns left, positive pitch looks up, positive roll tilts the
    head toward the left shoulder. Firmware or opentrack's axis settings set the signs sent.
    """
    q = Rotation.from_euler("YXZ", [frame.yaw_deg, frame.pitch_deg, frame.roll_deg],
                            degrees=True).as_quat()
    return (float(q[0]), float(q[1]), float(q[2]), float(q[3]))


# ---------------------------------------------------------------------------- the source

class SerialPoseSource(SourceBase):
    """A serial tracker at a pyserial URL as an iterable of :class:`PoseSample`.

    ``t_ns``: host arrival of the bytes (monotonic, strictly increasing). Hatire positions
    are ``translation_scale`` × the sent translation (default cm → m). Counter gaps are
    "dropped" events with the number of frames lost; iteration raises :class:`SerialTimeout`
    when no complete frame arrived for ``timeout_s`` and :class:`SerialError` when the port
    fails, and ends after :meth:`close` (from any thread) within ``read_timeout_s``.
    ``clock``: the host clock (int ns) for arrival times and the timeout.
    """

    def __init__(self, url: str, framing: Framing, *, timeout_s: float = 2.0,
                 baudrate: int = 115_200, read_timeout_s: float = 0.05,
                 translation_scale: float = 0.01, on_event: EventCallback | None = None,
                 port: Any = None, clock: Clock = time.monotonic_ns) -> None:
        super().__init__(on_event)
        self._clock = clock
        self.url = url
        self.framing = framing
        self._parser = make_parser(framing)
        self._timeout_ns = int(timeout_s * 1e9)
        self._scale = translation_scale
        self._last_counter: int | None = None
        self._last_t = 0
        self.dropped_frames = 0
        self.other_frames = 0
        if port is None:
            import serial  # pyserial

            try:
                port = serial.serial_for_url(url, baudrate=baudrate, timeout=read_timeout_s)
            except (serial.SerialException, OSError, ValueError) as exc:
                raise SerialError(self.where, f"cannot open: {exc}") from exc
            except Exception as exc:  # noqa: BLE001 - pyserial's URL handlers fail in other ways too
                # (loop:// with a bad parameter raises KeyError while formatting its own message)
                raise SerialError(self.where, "cannot open: pyserial rejects the URL or one of its "
                                  f"parameters ({type(exc).__name__}: {exc})") from exc
        self._port = port

    @property
    def where(self) -> str:
        return f"serial {self.url} ({self.framing})"

    @property
    def stats(self) -> dict[str, int]:
        """frames, bad_frames, garbage_bytes, dropped_frames (counter gaps), other_frames
        (hatire frames with codes 1000 and above)."""
        p = self._parser
        return {"frames": p.frames, "bad_frames": p.bad_frames, "garbage_bytes": p.garbage_bytes,
                "dropped_frames": self.dropped_frames, "other_frames": self.other_frames}

    def _close(self) -> None:
        try:
            self._port.close()
        except Exception:  # noqa: BLE001 - a vanished port may fail to close any way
            pass

    def _gap(self, counter: int, modulus: int, host_ns: int) -> None:
        if self._last_counter is not None:
            lost = (counter - self._last_counter - 1) % modulus
            if lost:
                self.dropped_frames += lost
                self.emit(DeviceEvent("dropped", f"{self.where}: {lost} frames lost (counter "
                                      f"{self._last_counter} then {counter})", count=lost,
                                      host_ns=host_ns))
        self._last_counter = counter

    def _sample(self, frame: Any, host_ns: int) -> PoseSample | None:
        t = max(host_ns, self._last_t + 1)
        if isinstance(frame, TeapotFrame):
            self._gap(frame.counter, 256, host_ns)
            self._last_t = t
            return PoseSample(t_ns=t, orientation=teapot_to_openxr(frame.wxyz))
        if not frame.is_data:
            self.other_frames += 1
            if frame.code >= 9000:
                self.emit(DeviceEvent("info", f"{self.where}: tracker reports error code "
                                      f"{frame.code}", host_ns=host_ns))
            return None
        self._gap(frame.code, HATIRE_DATA_CODES, host_ns)
        self._last_t = t
        tx, ty, tz = frame.translation
        s = self._scale
        return PoseSample(t_ns=t, orientation=hatire_to_openxr(frame), position=(tx * s, ty * s, tz * s))

    def __iter__(self) -> Iterator[PoseSample]:
        import serial

        last_frame_ns = self._clock()
        while not self.closed:
            try:
                waiting = getattr(self._port, "in_waiting", 0) or 0
                chunk = self._port.read(max(1, waiting))
            except (serial.SerialException, OSError, TypeError, AttributeError) as exc:
                if self.closed:
                    return
                raise SerialError(self.where, f"read failed: {exc}") from exc
            now = self._clock()
            frames = self._parser.feed(chunk) if chunk else []
            if frames:
                last_frame_ns = now
            elif now - last_frame_ns > self._timeout_ns:
                raise SerialTimeout(self.where, f"no complete {self.framing} frame for "
                                    f"{self._timeout_ns / 1e9:g} s ({self._parser.garbage_bytes} "
                                    "bytes of garbage so far; check the framing and baud rate)")
            for frame in frames:
                sample = self._sample(frame, now)
                if sample is not None:
                    if self.closed:
                        return
                    yield sample


def open_serial_source(url: str, framing: Framing, *, timeout_s: float = 2.0,
                       **options: Any) -> SerialPoseSource:
    """Open a serial tracker at a pyserial URL (``/dev/ttyUSB0``, ``loop://``,
    ``socket://host:port``) with ``framing`` "teapot" or "hatire". ``options``: baudrate,
    read_timeout_s, translation_scale, on_event, port, clock. Raises :class:`SerialError`."""
    if framing not in FRAMINGS:
        raise SerialError(f"serial {url}", f"unknown framing {framing!r}, expected one of "
                          f"{', '.join(FRAMINGS)}")
    return SerialPoseSource(url, framing, timeout_s=timeout_s, **options)
