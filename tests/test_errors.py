"""devices.errors: the project's one error base and the one way commands report it."""

import pytest

from devices.errors import M2PError, run_command
from latency.errors import LatencyError
from warp.errors import WarpError


@pytest.mark.parametrize("cls", [M2PError, LatencyError, WarpError])
def test_error_is_one_printable_line_and_survives_rebuilding(cls):
    err = cls("--headset \x1b[31m", "unknown\nheadset")
    assert err.line() == "--headset \\x1b[31m: unknown\\nheadset" == str(err)
    again = type(err)(*err.args)          # what simpy does when a process fails
    assert (again.where, again.what) == (err.where, err.what)


def _fails(args):
    raise WarpError("--fov", "expected 4 numbers")


@pytest.mark.parametrize("argv, rc, traceback", [([], 2, False), (["--debug"], 2, True)])
def test_run_command_prints_one_line_and_exits_2(capsys, argv, rc, traceback):
    assert run_command(_fails, argv) == rc
    err = capsys.readouterr().err
    assert err.endswith("error: --fov: expected 4 numbers\n")
    assert ("Traceback" in err) == traceback
