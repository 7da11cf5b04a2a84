"""The latency and devices tests collect without the GL package: GL fixtures live with the tests
that render (tests/gl_context.py), and latency/ imports only warp's pure modules."""

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
BLOCKER = '''
import sys
class _NoGL:
    def find_spec(self, name, path=None, target=None):
        if name == "moderngl" or name.startswith("moderngl."):
            raise ImportError("moderngl is blocked for this test")
        return None
sys.meta_path.insert(0, _NoGL())
'''


def _collect(tmp_path: Path, *paths: str) -> subprocess.CompletedProcess:
    (tmp_path / "sitecustomize.py").write_text(BLOCKER)
    env = {"PYTHONPATH": str(tmp_path), "PATH": "/usr/bin:/bin", "HOME": str(tmp_path)}
    return subprocess.run([sys.executable, "-m", "pytest", "--collect-only", "-q", "-p", "no:cacheprovider", *paths],
                          cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)


def test_latency_and_devices_tests_collect_without_moderngl(tmp_path):
    r = _collect(tmp_path, "tests/latency", "tests/devices", "tests/test_headsets.py")
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    assert "error" not in r.stdout.lower().split("\n")[-2]


def test_the_blocker_works(tmp_path):
    """Negative control: a test module that renders does need moderngl, and fails to collect."""
    r = _collect(tmp_path, "tests/warp/test_gpu.py")
    assert r.returncode != 0 and "moderngl is blocked" in r.stdout + r.stderr
