"""warp.stream.relay: the emulated link as a process of its own, over real sockets: whole messages
delayed and kept in order, only poses and frames lost (each loss said on the status pipe), other
bytes passed on, and releases on time while this process holds the interpreter lock (what a warp
does to a link emulated on one of the daemon's threads: the negative control)."""

from __future__ import annotations

import os
import select
import socket
import threading
import time

import numpy as np

from warp.stream import wire as W
from warp.stream.link import Link, LinkSpec
from warp.stream.relay import Relay


def _pair(up: LinkSpec, down: LinkSpec, seed: int = 3):
    """(the daemon's end, the server's end, the relay) of one relayed connection."""
    listener = socket.create_server(("127.0.0.1", 0))
    client_side = socket.create_connection(listener.getsockname())
    server_end, _ = listener.accept()
    listener.close()
    relay = Relay(up, down, seed, realtime=False)
    daemon_end = relay.attach(client_side)
    for s in (daemon_end, server_end):
        s.settimeout(10)
    return daemon_end, server_end, relay


class _Reader:
    """Whole messages from a socket, in order (bytes past a message are kept for the next)."""

    def __init__(self, sock: socket.socket) -> None:
        self.sock, self.buf = sock, b""

    def next(self) -> tuple[int, bytes]:
        while True:
            if len(self.buf) >= W.HEADER.size:
                _, _, mtype, length = W.HEADER.unpack_from(self.buf)
                if len(self.buf) >= W.HEADER.size + length:
                    payload = self.buf[W.HEADER.size:W.HEADER.size + length]
                    self.buf = self.buf[W.HEADER.size + length:]
                    return mtype, payload
            self.buf += self.sock.recv(1 << 16)


def _close(*things) -> None:
    for t in things:
        t.close()


def test_messages_arrive_after_the_delay_whole_and_in_order():
    d, s, relay = _pair(LinkSpec.from_ms(20, 0, 0), LinkSpec.from_ms(20, 0, 0))
    try:
        sent = []
        for i in range(10):
            sent.append(time.monotonic_ns())
            d.sendall(W.pack(W.MessageType.POSE, i.to_bytes(8, "little") * 12))
            time.sleep(0.003)
        r = _Reader(s)
        got = [(r.next(), time.monotonic_ns()) for _ in range(10)]
        assert [int.from_bytes(p[:8], "little") for (_, p), _ in got] == list(range(10))     # whole, in order
        took = np.array([t for _, t in got]) - np.array(sent)
        assert took.min() >= 20_000_000, took              # never early
        s.sendall(W.pack(W.MessageType.AUTH_OK, b""))      # the other way too
        t0 = time.monotonic_ns()
        assert _Reader(d).next() == (W.MessageType.AUTH_OK, b"")
        assert time.monotonic_ns() - t0 >= 20_000_000
    finally:
        _close(d, s, relay)


def test_only_poses_up_and_frames_down_are_lost_and_each_loss_is_said():
    d, s, relay = _pair(LinkSpec.from_ms(0, 0, 0.5), LinkSpec.from_ms(0, 0, 0.5))
    try:
        n = 200
        for i in range(n):
            d.sendall(W.pack(W.MessageType.POSE, bytes(96)) + W.pack(W.MessageType.CHALLENGE, bytes([i % 256]) * 32))
        d.sendall(W.pack(W.MessageType.CLIENT_PROOF, bytes(32)))        # the end marker (never lost)
        r = _Reader(s)
        got = [r.next()]
        while got[-1][0] != W.MessageType.CLIENT_PROOF:
            got.append(r.next())
        challenges = [p for t, p in got if t == W.MessageType.CHALLENGE]
        poses = sum(t == W.MessageType.POSE for t, _ in got)
        assert [c[0] for c in challenges] == [i % 256 for i in range(n)]     # every one, in order
        assert 0.35 * n < poses < 0.65 * n                                   # a pose is lost half the time
        said = b""
        end = time.monotonic() + 5
        while said.count(b"p") < n - poses and time.monotonic() < end:
            if select.select([relay.status], [], [], 0.1)[0]:
                said += os.read(relay.status, 4096)
        assert said == b"p" * (n - poses)
    finally:
        _close(d, s, relay)


def test_bytes_that_are_not_the_protocol_pass_on_delayed_never_lost():
    d, s, relay = _pair(LinkSpec.from_ms(10, 0, 0.9), LinkSpec.from_ms(10, 0, 0.9))
    try:
        junk = b"HTTP/1.1 200 OK\r\n\r\n" + bytes(range(256)) * 8
        t0 = time.monotonic_ns()
        s.sendall(junk)
        got = b""
        while len(got) < len(junk):
            got += d.recv(1 << 16)
        assert got == junk and time.monotonic_ns() - t0 >= 10_000_000
    finally:
        _close(d, s, relay)


def _lock_holder(at_least_ns: int):
    """A call that holds this process's interpreter lock in C (a builtin's loop, no switch) for
    at least ``at_least_ns``, sized beforehand."""
    n = 1 << 20
    while True:
        t0 = time.monotonic_ns()
        sum(range(n))
        if time.monotonic_ns() - t0 >= at_least_ns // 2:
            return lambda: sum(range(4 * n))
        n *= 2


def test_releases_on_time_while_this_process_holds_the_interpreter_lock():
    """A message sent just before this process holds the lock for 300 ms or more is in the
    receiver's socket when the hold ends: the relay released it during the hold. The negative
    control is the same link emulated on a thread of this process: it releases after the hold."""
    d, s, relay = _pair(LinkSpec.from_ms(20, 0, 0), LinkSpec.from_ms(20, 0, 0))
    try:
        hold = _lock_holder(300_000_000)
        r = _Reader(s)
        d.sendall(W.pack(W.MessageType.CHALLENGE, bytes(32)))       # the relay is up and relaying
        r.next()
        d.sendall(W.pack(W.MessageType.POSE, bytes(96)))
        hold()
        assert select.select([s], [], [], 0)[0], "the relay's release waited for this process"
        assert r.next()[0] == W.MessageType.POSE
    finally:
        _close(d, s, relay)
    # negative control: the link on a thread of this process releases only after the hold
    link = Link(LinkSpec.from_ms(20, 0, 0), np.random.default_rng(1))
    stop = threading.Event()
    released: list[int] = []

    def on_a_thread() -> None:
        while not stop.is_set():
            if link.due(time.monotonic_ns()):
                released.append(time.monotonic_ns())
            time.sleep(0.001)

    t = threading.Thread(target=on_a_thread, daemon=True)
    t.start()
    try:
        hold = _lock_holder(300_000_000)
        sent = time.monotonic_ns()
        link.send(sent, b"pose")
        hold()
        end = time.monotonic() + 5
        while not released and time.monotonic() < end:
            time.sleep(0.01)
        assert released and released[0] - sent >= 300_000_000, (released, sent)    # late by the hold, not 20 ms
    finally:
        stop.set()
        t.join(5)


def test_one_relay_carries_each_new_connection_and_exits_when_closed():
    """The relay says when it runs; a reconnect hands it a new pair (the one before is closed);
    closing the relay's control ends its process."""
    relay = Relay(LinkSpec.from_ms(5, 0, 0), LinkSpec.from_ms(5, 0, 0), 1, realtime=False)
    try:
        assert relay.wait_ready(30)          # it says so before any connection is made through it
        for i in range(2):
            listener = socket.create_server(("127.0.0.1", 0))
            client_side = socket.create_connection(listener.getsockname())
            server_end, _ = listener.accept()
            listener.close()
            d = relay.attach(client_side)
            d.settimeout(10)
            server_end.settimeout(10)
            d.sendall(W.pack(W.MessageType.CHALLENGE, bytes([i]) * 32))
            assert _Reader(server_end).next() == (W.MessageType.CHALLENGE, bytes([i]) * 32)
            d.close()
            server_end.close()
    finally:
        relay.close()
    assert relay.proc.returncode == 0
