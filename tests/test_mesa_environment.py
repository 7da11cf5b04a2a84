"""tests/conftest.py's check: a test that leaves Mesa's environment changed (as an in-process
``warpd serve`` once left LP_NUM_THREADS=0 for every later GL test) errors, and the variable is
put back for the tests after it."""

import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

INNER = '''
import os

def test_a_sets_it():
    os.environ["LP_NUM_THREADS"] = "0"

def test_b_sees_it_put_back():
    assert "LP_NUM_THREADS" not in os.environ

def test_c_changes_nothing():
    pass
'''


def test_a_test_that_changes_mesa_environment_errors_and_it_is_restored(tmp_path):
    shutil.copy(ROOT / "tests" / "conftest.py", tmp_path / "conftest.py")
    (tmp_path / "test_inner.py").write_text(INNER)
    env = {"PATH": "/usr/bin:/bin", "HOME": str(tmp_path)}    # no LP_NUM_THREADS to start with
    r = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-rE", str(tmp_path)],
                       cwd=tmp_path, env=env, capture_output=True, text=True, timeout=120)
    out = r.stdout + r.stderr
    assert r.returncode == 1, out
    assert "3 passed, 1 error" in out, out    # test_a itself passes; its teardown errors
    assert "ERROR test_inner.py::test_a_sets_it" in out and "Mesa's environment" in out and "LP_NUM_THREADS" in out, out
