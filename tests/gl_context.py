"""GL fixtures for the tests that render (tests/warp/ and the end-to-end test), and only those:
the latency and devices tests collect and run without the GL package.

One EGL context per session (llvmpipe on machines without a GPU). If EGL is missing the tests
that use it fail loudly with the install command; they are never skipped. Each test is checked
for a clean ``ctx.error`` afterwards.

Use: ``from gl_context import ctx, gl_session  # noqa: F401`` in a conftest.py or test module
(with tests/ on ``sys.path``).
"""

import pytest


@pytest.fixture(scope="session")
def gl_session():
    from warp.context import create_context  # moderngl: imported only where GL is used

    ctx = create_context()  # raises GLContextError naming the apt-get command
    yield ctx
    ctx.release()


@pytest.fixture
def ctx(gl_session):
    # Make the session context current again: an earlier test may have run warpd in-process,
    # which creates (and so makes current) and releases a context of its own.
    gl_session.__enter__()
    gl_session.error  # clear any stale error flag
    yield gl_session
    assert gl_session.error == "GL_NO_ERROR"
