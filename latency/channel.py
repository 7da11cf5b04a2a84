"""A bounded FIFO hand-off between one producer and one consumer process.

It does what a ``simpy.Store`` does for the pipeline, for fewer events: a put that finds room and
a get that finds an item cost no event at all; only a process that must wait yields one plain
``simpy.Event``, fired by the other side. (The model runs ~9 Store events a frame otherwise.)
"""

from __future__ import annotations

from collections import deque
from collections.abc import Generator
from typing import Any

import simpy

__all__ = ["Channel"]


class Channel:
    """``capacity`` items at most; one producer and one consumer."""

    __slots__ = ("env", "capacity", "_items", "_getter", "_putter")

    def __init__(self, env: simpy.Environment, capacity: int) -> None:
        self.env = env
        self.capacity = capacity
        self._items: deque[Any] = deque()
        self._getter: simpy.Event | None = None
        self._putter: simpy.Event | None = None

    def __len__(self) -> int:
        return len(self._items)

    def try_put(self, item: Any) -> bool:
        """Append ``item`` if there is room (waking a waiting consumer); False when full."""
        if len(self._items) >= self.capacity:
            return False
        self._items.append(item)
        if self._getter is not None:
            ev, self._getter = self._getter, None
            ev.succeed()
        return True

    def try_get(self) -> Any | None:
        """The oldest item (waking a waiting producer), or None when empty."""
        if not self._items:
            return None
        item = self._items.popleft()
        if self._putter is not None:
            ev, self._putter = self._putter, None
            ev.succeed()
        return item

    def put(self, item: Any) -> Generator[simpy.Event, Any, None]:
        """Process step ``yield from channel.put(item)``: blocks (one event) only while full."""
        while not self.try_put(item):
            yield self.wait_space()

    def get(self) -> Generator[simpy.Event, Any, Any]:
        """Process step ``item = yield from channel.get()``: blocks (one event) only while empty."""
        item = self.try_get()
        while item is None:
            yield self.wait_item()
            item = self.try_get()
        return item

    def wait_space(self) -> simpy.Event:
        """An event fired when an item is taken out."""
        self._putter = self.env.event()
        return self._putter

    def wait_item(self) -> simpy.Event:
        """An event fired when an item is put in."""
        self._getter = self.env.event()
        return self._getter
