"""Record any source to a trace file, safely.

Samples that carry ``host_ns`` (drivers with a device clock) also give the transport latency:
on close its p50/p99/max is appended as the metadata line ``# host_minus_sample_ms: ...``.

Rows are streamed to a temporary file beside the destination (``FILE.partial``, or
``FILE.partial.csv`` when recording to ``.npz``), flushed and fsync'ed at least every
``flush_interval_s`` (1 s), and renamed to FILE only on close. A crash therefore loses at most
the last second, and leaves a readable m2p CSV trace under the partial name; FILE itself is
never half-written.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Iterable
from pathlib import Path

import numpy as np

from devices.errors import DeviceError
from devices.samples import IMUSample, PoseSample
from devices.source import DeviceEvent, Sample
from devices.trace_format import (
    IMU_COLUMNS, IMU_MAG_COLUMNS, POSE_COLUMNS, POSE_POS_COLUMNS, Trace, TraceKind, csv_preamble,
    read_m2p_csv, write_trace,
)

__all__ = ["TraceRecorder", "RecorderError", "record"]


class RecorderError(DeviceError):
    """A recording that cannot be written (mixed sample kinds, unwritable path)."""


class TraceRecorder:
    """Append samples to a trace file; ``close()`` (or leaving the ``with`` block) publishes it.

    The columns are fixed by the first sample: IMU or pose, with magnetometer / position
    columns when that first sample has them (later samples without them get NaN).
    clock: a seconds clock for the flush interval (default time.monotonic).
    """

    def __init__(self, path: str | os.PathLike[str], meta: dict[str, str] | None = None,
                 flush_interval_s: float = 1.0, clock: Callable[[], float] = time.monotonic) -> None:
        self.path = Path(path)
        self.npz = self.path.suffix == ".npz"
        self.partial = self.partial_path(self.path)
        self.meta = dict(meta or {})
        self.flush_interval_s = flush_interval_s
        self._clock = clock
        self._kind: TraceKind | None = None
        self._cols: tuple[str, ...] = ()
        self._f = None
        self._last_flush = clock()
        self.count = 0
        self.flushes = 0
        self._latency_ns: list[int] = []
        self._flushed_count = 0  # samples known to be on disk (fsync'ed)
        self._flushed_bytes = 0  # size of the partial file at that point
        if self.path.is_dir():
            raise RecorderError(str(self.path), "is a directory; name a file to record to")
        try:
            self._f = open(self.partial, "w", newline="")
        except OSError as err:
            raise RecorderError(str(self.path), f"cannot write here ({err.strerror or err})") from None

    @staticmethod
    def partial_path(path: str | os.PathLike[str]) -> Path:
        """Where a recording to path is kept until it is complete."""
        p = Path(path)
        return p.with_name(p.name + (".partial.csv" if p.suffix == ".npz" else ".partial"))

    def write(self, s: Sample) -> None:
        """Append one sample (the first one fixes the columns)."""
        if self._f is None:
            raise RecorderError(str(self.path), "recorder is closed")
        kind: TraceKind = "imu" if isinstance(s, IMUSample) else "pose"
        if self._kind is None:
            self._kind = kind
            if kind == "imu":
                self._cols = IMU_MAG_COLUMNS if s.mag is not None else IMU_COLUMNS  # type: ignore[union-attr]
            else:
                self._cols = POSE_POS_COLUMNS if s.position is not None else POSE_COLUMNS  # type: ignore[union-attr]
            self._write(csv_preamble(kind, self._cols, self.meta))
        elif kind != self._kind:
            raise RecorderError(str(self.path), f"sample {self.count + 1} is {kind}, the recording is {self._kind}")
        if isinstance(s, IMUSample):
            vals = list(s.gyro) + list(s.accel)
            if len(self._cols) == 10:
                vals += list(s.mag) if s.mag is not None else [float("nan")] * 3
        else:
            assert isinstance(s, PoseSample)
            vals = list(s.orientation)
            if len(self._cols) == 8:
                vals += list(s.position) if s.position is not None else [float("nan")] * 3
        self._write(",".join([str(int(s.t_ns))] + [repr(float(v)) for v in vals]) + "\n")
        self.count += 1
        host = getattr(s, "host_ns", None)
        if host is not None:
            self._latency_ns.append(int(host) - int(s.t_ns))
        now = self._clock()
        if now - self._last_flush >= self.flush_interval_s:
            self.flush()

    def flush(self) -> None:
        """Push everything written so far to disk (flush + fsync)."""
        if self._f is not None:
            try:
                self._f.flush()
                os.fsync(self._f.fileno())
                self._flushed_bytes = os.fstat(self._f.fileno()).st_size
            except OSError as err:
                self._fail(err)
            self._flushed_count = self.count
            self._last_flush = self._clock()
            self.flushes += 1

    def _write(self, text: str) -> None:
        try:
            self._f.write(text)  # type: ignore[union-attr]
        except OSError as err:
            self._fail(err)

    def _fail(self, err: OSError) -> None:
        """A write failed (disk full, I/O error): keep what is safely on disk, else nothing."""
        f, self._f = self._f, None
        try:
            f.close()  # type: ignore[union-attr]
        except OSError:
            pass  # the buffered rest cannot be written either
        why = err.strerror or str(err)
        if self._flushed_count > 0:
            try:
                os.truncate(self.partial, self._flushed_bytes)  # drop a half-written last row
            except OSError:
                pass
            raise RecorderError(str(self.path), f"cannot write ({why}); the first {self._flushed_count} of "
                                f"{self.count} samples are kept in {self.partial}") from None
        self.partial.unlink(missing_ok=True)
        raise RecorderError(str(self.path), f"cannot write ({why}); nothing written") from None

    def close(self) -> Path:
        """Finish the file and rename it to its final name; returns that path."""
        if self._f is None:
            return self.path
        if self._latency_ns:
            lat = np.asarray(self._latency_ns, dtype=np.float64) / 1e6
            p50, p99 = np.percentile(lat, [50, 99])
            self._write(f"# host_minus_sample_ms: p50 {p50:.3f}, p99 {p99:.3f}, max {lat.max():.3f} "
                          f"({len(lat)} samples; arrival on the host minus the device's sample time)\n")
        self.flush()
        f, self._f = self._f, None
        try:
            f.close()  # type: ignore[union-attr]
        except OSError as err:
            self._f = f
            self._fail(err)
        if self._kind is None:
            os.unlink(self.partial)
            raise RecorderError(str(self.path), "no samples were recorded; nothing written")
        try:
            if self.npz:
                trace = read_m2p_csv(str(self.partial), self.partial.read_text())
                trace = Trace(trace.kind, trace.data, trace.meta, str(self.path))
                write_trace(trace, self.path)
                os.unlink(self.partial)
            else:
                os.replace(self.partial, self.path)
        except (OSError, DeviceError) as err:
            # the recording is complete and on disk: never delete it because publishing failed
            why = err.strerror if isinstance(err, OSError) else err.what
            raise RecorderError(str(self.path), f"cannot write ({why or err}); the {self.count} recorded "
                                f"samples are kept in {self.partial}") from None
        return self.path

    def discard(self) -> None:
        """Close and delete the partial file without publishing anything."""
        if self._f is not None:
            self._f.close()
            self._f = None
            try:
                os.unlink(self.partial)
            except OSError:
                pass

    def __enter__(self) -> "TraceRecorder":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def record(source: Iterable[Sample], path: str | os.PathLike[str], *, duration_s: float | None = None,
           max_samples: int | None = None, meta: dict[str, str] | None = None,
           on_sample: Callable[[int], None] | None = None,
           on_event: Callable[[DeviceEvent], None] | None = None) -> int:
    """Record samples from source into path until it ends, duration_s of sample time has
    passed, max_samples were written, or Ctrl-C; returns the number written. Status events
    of sources that have them (``events()``) are passed to on_event as they come."""
    try:
        rec = TraceRecorder(path, meta)
    except BaseException:
        close = getattr(source, "close", None)
        if close is not None:
            close()  # an opened device is released even when the destination is refused
        raise
    first: int | None = None
    events = getattr(source, "events", None) if on_event is not None else None
    failed = True
    try:
        for s in source:
            if events is not None:
                for ev in events():
                    on_event(ev)  # type: ignore[misc]
            if first is None:
                first = s.t_ns
            if duration_s is not None and s.t_ns - first > duration_s * 1e9:
                break
            rec.write(s)
            if on_sample is not None:
                on_sample(rec.count)
            if max_samples is not None and rec.count >= max_samples:
                break
        failed = False
    except KeyboardInterrupt:
        failed = False
    finally:
        close = getattr(source, "close", None)
        if close is not None:
            close()
        if failed and rec.count == 0:
            rec.discard()  # the source's own error says what went wrong
        else:
            rec.close()
    return rec.count
