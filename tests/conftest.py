"""Fixtures every test folder may use. GL fixtures live with the tests that render
(tests/gl_context.py), so this file imports nothing heavy."""

import pytest


@pytest.fixture
def cli(capsys):
    """Run ``vr-latency`` in process: returns (exit status, stdout, stderr)."""
    from latency.cli import main

    def run(*argv: str) -> tuple[int, str, str]:
        rc = main(list(argv))
        out = capsys.readouterr()
        return rc, out.out, out.err

    return run
