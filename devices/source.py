"""The one protocol every head-tracker source implements: drivers, trace replay, test fakes.

A *source* is an iterable of :class:`~devices.samples.IMUSample` or
:class:`~devices.samples.PoseSample` objects in measurement order (``t_ns`` non-decreasing).

- Iteration blocks until the next sample is available and ends (``StopIteration``) when the
  source is exhausted (end of a trace, without looping) or after :meth:`close` was called,
  from any thread. It never blocks forever on a dead device: a driver either keeps
  waiting for a re-plugged device (reporting it as a :class:`DeviceEvent`) or raises.
- ``close()`` is idempotent and releases the device / file / thread.
- Every source is a context manager: ``with open_source(spec) as src: for s in src: ...``.
- Errors a user can act on are :class:`~devices.errors.DeviceError` subclasses.
- Device status changes (unplugged, reconnected, samples dropped) are not errors: a source
  that can have them offers ``events()``, which returns and clears the events recorded since
  the previous call, and may pass an ``on_event`` callable at construction.

:class:`SourceBase` gives the context-manager plumbing and the event queue to concrete sources.
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Literal, Protocol, runtime_checkable

from devices.samples import IMUSample, PoseSample

__all__ = ["Sample", "SampleSource", "DeviceEvent", "EventKind", "SourceBase", "EventCallback", "Clock"]

Clock = Callable[[], int]
"""A host clock: returns now, integer ns (``time.monotonic_ns`` live, a fake one in tests).
Drivers, the tracker and replay take one as an argument instead of reading the time themselves."""

Sample = IMUSample | PoseSample
"""What a source yields."""

EventKind = Literal["unplugged", "reconnected", "dropped", "info"]


@dataclass(frozen=True, slots=True)
class DeviceEvent:
    """A change in a source's status that is not an error.

    kind: "unplugged" (device gone, source waits for it), "reconnected" (device back),
    "dropped" (samples or frames were lost; ``count`` says how many when known),
    "info" (anything else worth a line on stderr). host_ns: host monotonic time, ns.
    detail: one human-readable line.
    """

    kind: EventKind
    detail: str = ""
    count: int = 0
    host_ns: int = 0


EventCallback = Callable[[DeviceEvent], None]


@runtime_checkable
class SampleSource(Protocol):
    """An iterable of samples that can be closed and used as a context manager."""

    def __iter__(self) -> Iterator[Sample]: ...

    def close(self) -> None: ...

    def __enter__(self) -> "SampleSource": ...

    def __exit__(self, *exc: object) -> None: ...


class SourceBase:
    """Helper base for sources: closed flag, context manager, thread-safe event queue.

    Subclasses implement ``__iter__`` (checking :attr:`closed` between samples) and may
    override ``_close()`` to release resources; :meth:`close` calls it once.
    """

    def __init__(self, on_event: EventCallback | None = None) -> None:
        self._closed = threading.Event()
        self._events: list[DeviceEvent] = []
        self._events_lock = threading.Lock()
        self._on_event = on_event

    @property
    def closed(self) -> bool:
        return self._closed.is_set()

    def close(self) -> None:
        if not self._closed.is_set():
            self._closed.set()
            self._close()

    def _close(self) -> None:
        """Release resources; called once, by the first close()."""

    def emit(self, event: DeviceEvent) -> None:
        """Record a status event (and pass it to on_event when given)."""
        with self._events_lock:
            self._events.append(event)
        if self._on_event is not None:
            self._on_event(event)

    def events(self) -> list[DeviceEvent]:
        """The events recorded since the previous call, oldest first."""
        with self._events_lock:
            out, self._events = self._events, []
        return out

    def __enter__(self):  # noqa: ANN204 - returns the concrete subclass
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __iter__(self) -> Iterator[Sample]:  # pragma: no cover - abstract
        raise NotImplementedError
