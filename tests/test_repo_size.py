"""No large file is tracked outside data/: users clone the whole history, and data files come
with their licence and source (data/*/README.md). The limit is 1 MB (10**6 bytes)."""

import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
LIMIT_BYTES = 10**6


def tracked_files(root: Path) -> list[str]:
    """Paths git tracks under ``root``, relative to it."""
    out = subprocess.run(["git", "-C", str(root), "ls-files", "-z"], capture_output=True, check=True,
                         timeout=60).stdout
    return [p for p in out.decode().split("\0") if p]


def large_outside_data(root: Path, paths: list[str], limit: int = LIMIT_BYTES) -> list[tuple[str, int]]:
    """(path, size in bytes) of each existing file in ``paths`` over ``limit`` bytes not under data/."""
    found = []
    for p in paths:
        f = root / p
        if p.startswith("data/") or not f.is_file():
            continue
        size = f.stat().st_size
        if size > limit:
            found.append((p, size))
    return found


def test_no_tracked_file_over_1_mb_outside_data():
    paths = tracked_files(ROOT)
    assert "pyproject.toml" in paths  # the listing itself worked
    assert large_outside_data(ROOT, paths) == []


def test_the_size_check_finds_a_large_file(tmp_path):
    """Negative control: a 1 MB + 1 byte file at the root is found, the same under data/ is not."""
    (tmp_path / "data").mkdir()
    (tmp_path / "big.whl").write_bytes(b"\0" * (LIMIT_BYTES + 1))
    (tmp_path / "data" / "big.csv").write_bytes(b"\0" * (LIMIT_BYTES + 1))
    (tmp_path / "small.txt").write_bytes(b"\0" * LIMIT_BYTES)
    found = large_outside_data(tmp_path, ["big.whl", "data/big.csv", "small.txt"])
    assert found == [("big.whl", LIMIT_BYTES + 1)]
