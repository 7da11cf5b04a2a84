"""GL fixtures for every test that renders (warp/ and end to end): one EGL context for the whole session (llvmpipe on machines without a GPU).

If EGL is missing the tests fail loudly with the install command; they are never skipped.
Each test is checked for a clean ``ctx.error`` afterwards.
"""

import pytest

from warp.context import create_context


@pytest.fixture(scope="session")
def gl_session():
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
