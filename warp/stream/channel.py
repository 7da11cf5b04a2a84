"""One end of a stream connection: a non-blocking TCP socket read message by message, never past
the message it is in (the 12-byte header first, checked by :func:`warp.stream.wire.check_header`
against the types allowed now, then exactly the payload it promised), with deadlines: a
message begun must be finished within ``message_timeout_ns`` (a peer that sends half a header
and then nothing, a slow loris, is dropped, not waited for). *now* is passed in.
"""

from __future__ import annotations

import select
import socket

from warp.stream import wire as W

__all__ = ["Channel", "MESSAGE_TIMEOUT_NS", "SEND_TIMEOUT_S", "MAX_RECV"]

MESSAGE_TIMEOUT_NS = 2_000_000_000
"""A message begun must be complete within this long (ns)."""
SEND_TIMEOUT_S = 2.0
"""A peer that does not take what is sent within this long is dropped."""
MAX_RECV = 1 << 20


class Channel:
    """A connected TCP socket carrying warp.stream.wire messages; ``peer`` names it in errors."""

    def __init__(self, sock: socket.socket, peer: str, *, message_timeout_ns: int = MESSAGE_TIMEOUT_NS) -> None:
        sock.setblocking(False)
        try:
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)   # a pose or frame leaves at once
        except OSError:
            pass
        self.sock, self.peer, self.timeout_ns = sock, peer, int(message_timeout_ns)
        self._header = bytearray()
        self._type = -1
        self._length = 0
        self._payload = bytearray()
        self._begun_ns: int | None = None
        self.closed = False
        self.bytes_in = self.bytes_out = 0

    def fileno(self) -> int:
        return self.sock.fileno()

    @property
    def partial(self) -> bool:
        """A message has begun and is not complete."""
        return self._begun_ns is not None

    def read(self, allowed: set[int] | frozenset[int], now_ns: int) -> tuple[int, object] | None:
        """The next complete message (type, parsed) if its bytes are here, else None (read what
        is ready, up to the end of the message). Raises :class:`~warp.stream.wire.StreamError` on
        a bad header or field, ConnectionError when the peer closed."""
        while True:
            if self._type < 0:
                need = W.HEADER.size - len(self._header)
            else:
                need = self._length - len(self._payload)
            if need == 0 and self._type >= 0:
                mtype, payload = self._type, bytes(self._payload)
                self._header.clear()
                self._payload = bytearray()
                self._type, self._begun_ns = -1, None
                return mtype, W.parse(mtype, payload, self.peer)
            try:
                chunk = self.sock.recv(min(need, MAX_RECV))
            except (BlockingIOError, InterruptedError):
                return None
            except OSError as err:
                self.closed = True
                raise ConnectionError(f"{self.peer}: {err.strerror or err}") from None
            if not chunk:
                self.closed = True
                if self.partial:
                    raise W.StreamError(f"{self.peer}: {'header' if self._type < 0 else W.NAMES.get(self._type, '?')}",
                                        "the connection closed inside a message (truncated)")
                raise ConnectionError(f"{self.peer}: closed the connection")
            self.bytes_in += len(chunk)
            if self._begun_ns is None:
                self._begun_ns = now_ns
            if self._type < 0:
                self._header += chunk
                if len(self._header) == W.HEADER.size:
                    self._type, self._length = W.check_header(bytes(self._header), allowed, self.peer)
            else:
                self._payload += chunk

    def check_deadline(self, now_ns: int) -> None:
        """Raise when a message begun has not been completed in time."""
        if self._begun_ns is not None and now_ns - self._begun_ns > self.timeout_ns:
            raise W.StreamError(f"{self.peer}: {'header' if self._type < 0 else W.NAMES.get(self._type, '?')}",
                                f"incomplete after {self.timeout_ns / 1e9:g} s (a stalled peer)")

    def send(self, data: bytes, timeout_s: float = SEND_TIMEOUT_S) -> None:
        """Send all of ``data``; a peer that does not take it within ``timeout_s`` is an error."""
        view = memoryview(data)
        while view:
            try:
                n = self.sock.send(view)
            except (BlockingIOError, InterruptedError):
                _, w, _ = select.select([], [self.sock], [], timeout_s)
                if not w:
                    raise W.StreamError(f"{self.peer}: send", f"the peer took nothing for {timeout_s:g} s") from None
                continue
            except OSError as err:
                self.closed = True
                raise ConnectionError(f"{self.peer}: {err.strerror or err}") from None
            self.bytes_out += n
            view = view[n:]

    def close_after(self, last: bytes) -> None:
        """Send ``last`` (an ERROR) if the peer takes it at once, then close so that it arrives:
        what the peer sent and was not read is discarded first (closing over unread bytes would
        reset the connection and lose the ERROR), at most :data:`MAX_RECV` bytes of it."""
        try:
            self.sock.send(last)
            self.sock.shutdown(socket.SHUT_WR)
            self.sock.recv(MAX_RECV)
        except OSError:
            pass
        self.close()

    def close(self) -> None:
        self.closed = True
        try:
            self.sock.close()
        except OSError:
            pass
