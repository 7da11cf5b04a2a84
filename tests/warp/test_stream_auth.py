"""warp.stream.auth: the key file's mode, and the mutual challenge and response (fake nonces)."""

import itertools
import os

import pytest

from warp.stream.auth import ClientHandshake, ServerHandshake, create_key, load_key
from warp.stream.wire import StreamError

KEY, OTHER = b"k" * 32, b"o" * 32


def _nonces(seed):
    c = itertools.count(seed)
    return lambda n: bytes([next(c) % 256]) * n


def _run(client_key, server_key, cn=1, sn=100):
    c, s = ClientHandshake(client_key, "server", _nonces(cn)), ServerHandshake(server_key, "client", _nonces(sn))
    sp = s.on_challenge(c.start())
    cp = c.on_server_proof(sp)
    s.on_client_proof(cp)
    c.on_ok()
    return c, s, sp, cp


def test_success_both_proved_and_key_never_sent():
    c, s, sp, cp = _run(KEY, KEY)
    assert c.done and s.done
    assert KEY not in sp + cp and len(sp) == 64 and len(cp) == 32


def test_wrong_key_client_refuses_server_before_sending_anything():
    c, s = ClientHandshake(KEY, "server", _nonces(1)), ServerHandshake(OTHER, "client", _nonces(100))
    sp = s.on_challenge(c.start())
    with pytest.raises(StreamError, match="server does not hold the key"):
        c.on_server_proof(sp)
    assert not c.done


def test_wrong_key_server_refuses_client():
    c, s = ClientHandshake(OTHER, "server", _nonces(1)), ServerHandshake(KEY, "client", _nonces(100))
    sp = s.on_challenge(c.start())
    # a client with another key cannot check the server, and its proof is refused
    with pytest.raises(StreamError):
        c.on_server_proof(sp)
    with pytest.raises(StreamError, match="client does not hold the key"):
        s.on_client_proof(b"\x00" * 32)
    assert not s.done


def test_replayed_response_is_refused():
    _, _, _, recorded = _run(KEY, KEY, cn=1, sn=100)
    s = ServerHandshake(KEY, "client", _nonces(200))    # a new connection: a fresh server nonce
    s.on_challenge(b"\x01" * 32)                        # the attacker repeats the old challenge too
    with pytest.raises(StreamError, match="does not hold the key"):
        s.on_client_proof(recorded)
    # control: the same proof is accepted when the nonces repeat (what fresh nonces prevent)
    s2 = ServerHandshake(KEY, "client", _nonces(100))
    s2.on_challenge(b"\x01" * 32)
    s2.on_client_proof(recorded)
    assert s2.done


def test_reflected_server_proof_is_not_a_client_proof():
    c, s = ClientHandshake(KEY, "server", _nonces(1)), ServerHandshake(KEY, "client", _nonces(100))
    sp = s.on_challenge(c.start())
    with pytest.raises(StreamError):
        s.on_client_proof(sp[32:])                      # the server's own proof sent back


def test_out_of_order():
    s = ServerHandshake(KEY, "client")
    with pytest.raises(StreamError, match="out of order"):
        s.on_client_proof(b"\x00" * 32)


def test_key_file_modes(tmp_path):
    p = tmp_path / "k"
    create_key(p)
    assert oct(os.stat(p).st_mode & 0o777) == "0o600"
    assert len(load_key(p)) == 64
    with pytest.raises(StreamError, match="cannot create"):
        create_key(p)                                   # never overwritten
    for mode in (0o644, 0o640, 0o604, 0o700):
        os.chmod(p, mode)
        with pytest.raises(StreamError, match=f"mode {mode:04o}"):
            load_key(p)
    os.chmod(p, 0o400)
    assert len(load_key(p)) == 64
    link = tmp_path / "link"
    link.symlink_to(p)
    with pytest.raises(StreamError, match="cannot open"):
        load_key(link)
    short = tmp_path / "short"
    short.write_bytes(b"abc\n")
    os.chmod(short, 0o600)
    with pytest.raises(StreamError, match="3 bytes"):
        load_key(short)
    with pytest.raises(StreamError, match="cannot open"):
        load_key(tmp_path / "missing")
    with pytest.raises(StreamError, match="not a regular file"):
        os.chmod(tmp_path, 0o700)
        d = tmp_path / "d"
        d.mkdir(mode=0o700)
        load_key(d)
