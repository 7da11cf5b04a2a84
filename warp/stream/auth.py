"""Key authentication of a stream: both ends prove they hold a shared key, never sending it.

The key is a file of the user's own that nobody else may read or write (mode 0600 or 0400;
anything else is refused, not chmod-ed), of 16..4096 bytes (trailing whitespace ignored, so
``openssl rand -hex 32 > KEY`` works). Create one with ``warpd stream-key FILE``.

The handshake (warp.stream.wire's CHALLENGE, SERVER_PROOF, CLIENT_PROOF, AUTH_OK), over fresh
32-byte nonces from :func:`os.urandom`:

1. client → server: ``Nc``;
2. server → client: ``Ns``, ``HMAC-SHA256(key, "m2p-stream server" ‖ Nc ‖ Ns)``: the client checks
   it before it sends anything of its own (a server without the key gets no pose);
3. client → server: ``HMAC-SHA256(key, "m2p-stream client" ‖ Ns ‖ Nc)``: the server checks it
   before it renders anything (a client without the key gets no frame);
4. server → client: ``AUTH_OK``.

The labels differ per direction, so a proof cannot be reflected back at its sender; the nonces
are fresh per connection, so a recorded proof does not open another connection (a replay). Proofs
are compared in constant time (:func:`hmac.compare_digest`). The handshake is the pure state
machines :class:`ClientHandshake` and :class:`ServerHandshake`: bytes in, bytes out; deadlines
are the caller's (time passed in there).
"""

from __future__ import annotations

import hashlib
import hmac
import os
import stat
from collections.abc import Callable
from pathlib import Path

from warp.stream.wire import MessageType, StreamError

__all__ = ["load_key", "create_key", "ClientHandshake", "ServerHandshake", "NONCE_BYTES", "proof"]

NONCE_BYTES = 32
MIN_KEY_BYTES = 16
MAX_KEY_BYTES = 4096
_SERVER, _CLIENT = b"m2p-stream server", b"m2p-stream client"


def load_key(path: str | Path, where: str = "--key") -> bytes:
    """The key in ``path``: a regular file owned by this user, mode 0600 or 0400, 16..4096 bytes."""
    p = str(path)
    try:
        fd = os.open(p, os.O_RDONLY | os.O_NOFOLLOW | os.O_NONBLOCK)
    except OSError as err:
        raise StreamError(f"{where} {p}", f"cannot open the key file: {err.strerror}") from None
    try:
        st = os.fstat(fd)                # the file opened, not a name that may change meanwhile
        if not stat.S_ISREG(st.st_mode):
            raise StreamError(f"{where} {p}", "is not a regular file")
        if st.st_uid != os.getuid():
            raise StreamError(f"{where} {p}", f"belongs to uid {st.st_uid}, not to this user ({os.getuid()})")
        mode = stat.S_IMODE(st.st_mode)
        if mode & 0o177:
            raise StreamError(f"{where} {p}", f"mode {mode:04o} lets others read or write it (or it is executable); chmod 600 it")
        if st.st_size > MAX_KEY_BYTES + 64:
            raise StreamError(f"{where} {p}", f"{st.st_size} bytes: a key is {MIN_KEY_BYTES}..{MAX_KEY_BYTES} bytes")
        data = os.read(fd, MAX_KEY_BYTES + 65).rstrip(b" \t\r\n")
    finally:
        os.close(fd)
    if not MIN_KEY_BYTES <= len(data) <= MAX_KEY_BYTES:
        raise StreamError(f"{where} {p}", f"{len(data)} bytes: a key is {MIN_KEY_BYTES}..{MAX_KEY_BYTES} bytes")
    return data


def create_key(path: str | Path) -> None:
    """Write a new key (32 random bytes, hex) to ``path``, mode 0600, refusing to overwrite."""
    try:
        fd = os.open(str(path), os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW, 0o600)
    except OSError as err:
        raise StreamError(f"{path}", f"cannot create the key file: {err.strerror}") from None
    try:
        os.fchmod(fd, 0o600)             # whatever the umask
        os.write(fd, os.urandom(32).hex().encode() + b"\n")
    finally:
        os.close(fd)


def proof(key: bytes, label: bytes, first: bytes, second: bytes) -> bytes:
    """HMAC-SHA256(key, label ‖ first ‖ second)."""
    return hmac.new(key, label + first + second, hashlib.sha256).digest()


class ClientHandshake:
    """The client's side: :meth:`start` gives the CHALLENGE payload; :meth:`on_server_proof`
    checks the server and gives the CLIENT_PROOF payload; :meth:`on_ok` completes it."""

    def __init__(self, key: bytes, peer: str, nonce: Callable[[int], bytes] = os.urandom) -> None:
        self._key, self.peer, self._nonce = key, peer, nonce
        self.nc: bytes | None = None
        self.expect = MessageType.SERVER_PROOF
        self.done = False

    def start(self) -> bytes:
        self.nc = self._nonce(NONCE_BYTES)
        return self.nc

    def on_server_proof(self, payload: bytes) -> bytes:
        if self.nc is None or self.expect != MessageType.SERVER_PROOF:
            raise StreamError(f"{self.peer}: SERVER_PROOF", "out of order")
        ns, mac = payload[:NONCE_BYTES], payload[NONCE_BYTES:]
        if not hmac.compare_digest(mac, proof(self._key, _SERVER, self.nc, ns)):
            raise StreamError(f"{self.peer}: SERVER_PROOF", "the server does not hold the key (wrong proof); nothing sent to it")
        self.expect = MessageType.AUTH_OK
        return proof(self._key, _CLIENT, ns, self.nc)

    def on_ok(self) -> None:
        if self.expect != MessageType.AUTH_OK:
            raise StreamError(f"{self.peer}: AUTH_OK", "out of order")
        self.done = True


class ServerHandshake:
    """The server's side: :meth:`on_challenge` gives the SERVER_PROOF payload;
    :meth:`on_client_proof` checks the client (then the caller sends AUTH_OK)."""

    def __init__(self, key: bytes, peer: str, nonce: Callable[[int], bytes] = os.urandom) -> None:
        self._key, self.peer, self._nonce = key, peer, nonce
        self.nc = self.ns = None
        self.expect = MessageType.CHALLENGE
        self.done = False

    def on_challenge(self, nc: bytes) -> bytes:
        if self.expect != MessageType.CHALLENGE:
            raise StreamError(f"{self.peer}: CHALLENGE", "out of order")
        self.nc, self.ns = nc, self._nonce(NONCE_BYTES)
        self.expect = MessageType.CLIENT_PROOF
        return self.ns + proof(self._key, _SERVER, nc, self.ns)

    def on_client_proof(self, mac: bytes) -> None:
        if self.expect != MessageType.CLIENT_PROOF:
            raise StreamError(f"{self.peer}: CLIENT_PROOF", "out of order")
        if not hmac.compare_digest(mac, proof(self._key, _CLIENT, self.ns, self.nc)):
            raise StreamError(f"{self.peer}: CLIENT_PROOF", "the client does not hold the key (wrong proof); no frame sent")
        self.expect = None
        self.done = True
