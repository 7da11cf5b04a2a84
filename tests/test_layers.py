"""The layering of the design notes, enforced: pyproject.toml's import-linter contracts hold, a
contract that the code breaks is reported broken (negative controls), and the client library
loads no compositor at run time."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _env() -> dict[str, str]:
    return {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}


def _lint(config: Path) -> subprocess.CompletedProcess:
    code = ("import sys; from importlinter.cli import lint_imports; "
            f"sys.exit(lint_imports(config_filename={str(config)!r}, no_cache=True, no_logo=True))")
    return subprocess.run([sys.executable, "-c", code], cwd=ROOT, env=_env(), capture_output=True, text=True, timeout=120)


def test_the_layer_contracts_hold():
    run = _lint(ROOT / "pyproject.toml")
    assert run.returncode == 0, run.stdout + run.stderr
    assert "BROKEN" not in run.stdout
    assert run.stdout.count("KEPT") == 6, run.stdout


_BREACHES = '''
[tool.importlinter]
root_packages = ["devices", "configs", "warp", "latency"]
include_external_packages = true

[[tool.importlinter.contracts]]
name = "warp imports nothing of devices"
type = "forbidden"
source_modules = ["warp"]
forbidden_modules = ["devices"]

[[tool.importlinter.contracts]]
name = "latency reaches no GL, the closed loop's renderer included"
type = "forbidden"
source_modules = ["latency"]
forbidden_modules = ["moderngl", "warp.compositor"]
'''


@pytest.mark.parametrize("name", ["warp imports nothing of devices", "latency reaches no GL, the closed loop's renderer included"])
def test_a_contract_the_code_breaks_is_reported_broken(tmp_path, name):
    """Negative controls: contracts of the same kind as the project's, which the code breaks
    (warp does use devices.pose; the closed loop's renderer does load the compositor)."""
    cfg = tmp_path / "breaches.toml"
    cfg.write_text(_BREACHES)
    run = _lint(cfg)
    assert run.returncode == 1, run.stdout + run.stderr
    assert f"{name} BROKEN" in run.stdout


def _loaded_after(statement: str) -> set[str]:
    code = f"import sys; {statement}; print('\\n'.join(sys.modules))"
    run = subprocess.run([sys.executable, "-c", code], cwd=ROOT, env=_env(), capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stderr
    return set(run.stdout.split())


HEAVY = {"moderngl", "warp.compositor", "warp.context", "warp.gpu", "warp.daemon.server"}


def test_the_client_library_loads_no_compositor():
    loaded = _loaded_after("import warp.client; from warp.daemon.wire import default_socket_path")
    assert "warp.client" in loaded and "warp.daemon.wire" in loaded
    assert not loaded & HEAVY, sorted(loaded & HEAVY)


def test_the_daemon_package_still_gives_the_daemon():
    """Negative control of the check above: asking warp.daemon for the daemon loads the compositor."""
    loaded = _loaded_after("from warp.daemon import Daemon")
    assert {"warp.compositor", "warp.daemon.server"} <= loaded
