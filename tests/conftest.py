"""Fixtures every test folder may use. GL fixtures live with the tests that render
(tests/gl_context.py), so this file imports nothing heavy."""

import os

import pytest

# Variables Mesa reads when a GL context is created (LP_NUM_THREADS: llvmpipe's rasteriser threads).
# A test that leaves one changed changes every later GL test in the process.
MESA_PREFIXES = ("LP_", "GALLIUM_", "MESA_", "LIBGL_", "EGL_", "GLCONTEXT_")


def mesa_environment() -> dict[str, str]:
    """The environment variables of this process that Mesa (or glcontext) reads."""
    return {k: v for k, v in os.environ.items() if k.startswith(MESA_PREFIXES)}


@pytest.fixture(autouse=True)
def _mesa_environment_unchanged():
    """Each test leaves Mesa's environment as it found it: put back, and the test errors."""
    before = mesa_environment()
    yield
    after = mesa_environment()
    if after != before:
        for k in after.keys() - before.keys():
            del os.environ[k]
        os.environ.update(before)
        changed = sorted(k for k in before.keys() | after.keys() if before.get(k) != after.get(k))
        pytest.fail(f"the test changed Mesa's environment for every later test: {', '.join(changed)}")


@pytest.fixture
def cli(capsys):
    """Run ``vr-latency`` in process: returns (exit status, stdout, stderr)."""
    from latency.cli import main

    def run(*argv: str) -> tuple[int, str, str]:
        rc = main(list(argv))
        out = capsys.readouterr()
        return rc, out.out, out.err

    return run


@pytest.fixture()
def pty_pair():
    """A pseudo-terminal pair in raw mode, the serial port's stand-in: (master fd the test writes
    the device's bytes to, the slave's device path the code under test opens)."""
    import tty

    master, slave = os.openpty()
    tty.setraw(slave)
    try:
        yield master, os.ttyname(slave)
    finally:
        os.close(master)
        os.close(slave)
