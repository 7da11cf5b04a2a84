"""warp.context: the one GL context factory, and its one-line errors (in subprocesses, so the
session's context is not disturbed)."""

import os
import subprocess
import sys

import pytest


def test_session_context_is_gl33_on_egl(ctx):
    assert ctx.version_code >= 330
    assert ctx.info["GL_RENDERER"]


@pytest.mark.parametrize("index, rc, message", [
    ("0", 0, "wrote"),
    ("99", 2, "error: EGL device 99: no OpenGL 3.3 context"),
    ("abc", 2, "error: GLCONTEXT_DEVICE_INDEX: must be a non-negative integer"),
])
def test_device_index_variable(tmp_path, index, rc, message):
    env = dict(os.environ, GLCONTEXT_DEVICE_INDEX=index)
    run = subprocess.run([sys.executable, "-m", "warp", "scene", "--out", str(tmp_path / "s.png"), "--size", "8x8"],
                         env=env, capture_output=True, text=True, timeout=60)
    assert run.returncode == rc, run.stderr
    assert message in run.stderr and run.stderr.count("\n") == 1 and "Traceback" not in run.stderr
    assert (tmp_path / "s.png").exists() == (rc == 0)
