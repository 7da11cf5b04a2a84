"""The daemon's end of the socket: a Unix stream socket, mode 0600, in a 0700 directory of the
user's own, the peer's uid checked with SO_PEERCRED, and a reader that never reads past the
message it is in (header first, then exactly the payload size the header promised, after
:func:`warp.protocol.check_header` accepted it).

A socket file left by a crashed daemon is detected (nobody accepts on it) and replaced; a live
one (a daemon accepts) is refused.
"""

from __future__ import annotations

import errno
import os
import socket
import stat
import struct
from pathlib import Path

from warp import protocol as P
from warp.errors import WarpError

__all__ = ["default_socket_path", "listen", "peer_credentials", "Connection", "DaemonRunning"]


class DaemonRunning(WarpError):
    """Another daemon already serves this socket."""


def default_socket_path() -> Path:
    """``$XDG_RUNTIME_DIR/m2p/warpd.sock`` (``/tmp/m2p-<uid>/warpd.sock`` without XDG_RUNTIME_DIR)."""
    base = os.environ.get("XDG_RUNTIME_DIR")
    if base:
        return Path(base) / "m2p" / "warpd.sock"
    return Path(f"/tmp/m2p-{os.getuid()}") / "warpd.sock"


def _private_dir(d: Path) -> None:
    """Make ``d`` the socket's private directory: created 0700 when it is missing; an existing
    one must belong to this user and be closed to others already. An existing directory is never
    chmod-ed: ``--socket /tmp/warpd.sock`` run as root once made /tmp itself 0700."""
    existed = os.path.lexists(d)
    try:
        d.mkdir(mode=0o700, parents=True, exist_ok=True)
    except OSError as err:
        raise WarpError(str(d), f"cannot create the socket directory: {err.strerror}") from None
    st = os.lstat(d)
    if not stat.S_ISDIR(st.st_mode):
        raise WarpError(str(d), "is not a directory")
    if st.st_uid != os.getuid():
        raise WarpError(str(d), f"belongs to uid {st.st_uid}, not to this user ({os.getuid()})")
    if st.st_mode & 0o077:
        if existed:
            raise WarpError(str(d), f"is open to other users (mode {stat.S_IMODE(st.st_mode):04o}); the socket needs a private "
                                    "directory: name one that does not exist yet (--socket NEWDIR/warpd.sock) or chmod 700 this one")
        os.chmod(d, 0o700)  # created just now, under a permissive umask


def listen(path: Path | str, backlog: int = 64) -> socket.socket:
    """A listening, non-blocking Unix stream socket at ``path`` (0600, its directory 0700)."""
    path = Path(path)
    if len(os.fsencode(path)) > 107:
        raise WarpError(str(path), "socket path longer than 107 bytes (the sun_path limit)")
    _private_dir(path.parent)
    if os.path.lexists(path):
        st = os.lstat(path)
        if not stat.S_ISSOCK(st.st_mode):
            raise WarpError(str(path), "exists and is not a socket; remove it or choose another --socket")
        probe = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        probe.settimeout(1.0)
        try:
            probe.connect(str(path))
        except (ConnectionRefusedError, FileNotFoundError):
            os.unlink(path)  # stale: nobody accepts on it
        except OSError as err:
            raise WarpError(str(path), f"cannot tell whether a daemon serves it: {err.strerror or err}") from None
        else:
            raise DaemonRunning(str(path), "another warpd is serving this socket (stop it, or choose another --socket)")
        finally:
            probe.close()
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    old = os.umask(0o177)
    try:
        sock.bind(str(path))
    except OSError as err:
        sock.close()
        raise WarpError(str(path), f"cannot bind: {err.strerror}") from None
    finally:
        os.umask(old)
    os.chmod(path, 0o600)
    sock.listen(backlog)
    sock.setblocking(False)
    return sock


def peer_credentials(sock: socket.socket) -> tuple[int, int, int]:
    """(pid, uid, gid) of the peer (SO_PEERCRED)."""
    raw = sock.getsockopt(socket.SOL_SOCKET, socket.SO_PEERCRED, struct.calcsize("3i"))
    return struct.unpack("3i", raw)


class Connection:
    """One client socket, non-blocking: :meth:`read_messages` returns the complete messages
    received so far (decoded and validated) and raises ProtocolError on the first bad one;
    :meth:`send` writes one message or raises ConnectionError when the peer cannot take it."""

    def __init__(self, sock: socket.socket, peer: str) -> None:
        self.sock, self.peer = sock, peer
        self._buf = bytearray()
        self._header: P.Header | None = None
        self.closed = False

    def fileno(self) -> int:
        return self.sock.fileno()

    def read_messages(self, max_messages: int = 64) -> list[object]:
        """Messages now complete; an empty list and ``closed`` set when the peer hung up."""
        out: list[object] = []
        while len(out) < max_messages:
            need = (P.HEADER_SIZE if self._header is None else self._header.length) - len(self._buf)
            if need > 0:
                try:
                    chunk = self.sock.recv(need)
                except (BlockingIOError, InterruptedError):
                    break
                except OSError:
                    self.closed = True
                    break
                if not chunk:
                    self.closed = True
                    if self._buf or self._header is not None:
                        raise P.ProtocolError(f"{self.peer}: message", "connection closed in the middle of a message")
                    break
                self._buf += chunk
                if len(chunk) < need:
                    continue
            if self._header is None:
                self._header = P.check_header(bytes(self._buf), self.peer)
                self._buf.clear()
                if self._header.length:
                    continue
            header, payload = self._header, bytes(self._buf)
            self._header = None
            self._buf.clear()
            out.append(P.decode(header, payload, self.peer))
        return out

    def send(self, msg: object) -> None:
        data = P.encode(msg)
        try:
            sent = self.sock.send(data)
        except (BlockingIOError, InterruptedError):
            raise ConnectionError(f"{self.peer}: does not read its socket") from None
        except OSError as err:
            raise ConnectionError(f"{self.peer}: {err.strerror or err}") from None
        if sent != len(data):
            raise ConnectionError(f"{self.peer}: does not read its socket")

    def close(self) -> None:
        """Close, first discarding (at most 64 KiB of) unread input: closing a Unix socket with
        unread data resets the peer, which would lose the ERROR message just sent to it."""
        if not self.closed or self.sock.fileno() >= 0:
            self.closed = True
            try:
                self.sock.shutdown(socket.SHUT_WR)
                self.sock.setblocking(False)
                for _ in range(16):
                    if not self.sock.recv(4096):
                        break
            except OSError:
                pass
            try:
                self.sock.close()
            except OSError as err:  # pragma: no cover
                if err.errno != errno.EBADF:
                    raise
