"""Duration distributions: parsing, truncation at zero, determinism, empirical CSVs."""

from __future__ import annotations

import numpy as np
import pytest

from latency.distributions import parse_dist


def _draws(spec, n=4000, seed=5):
    s = spec.bind(np.random.default_rng(seed))
    return np.array([s.draw() for _ in range(n)])


@pytest.mark.parametrize("value, mean_ms, tol", [
    (2.5, 2.5, 0.0),
    ({"dist": "fixed", "ms": 1.25}, 1.25, 0.0),
    ({"dist": "uniform", "low_ms": 0.0, "high_ms": 2.0}, 1.0, 0.05),
    ({"dist": "normal", "mean_ms": 9.0, "sd_ms": 0.5}, 9.0, 0.05),
    ({"dist": "lognormal", "median_ms": 4.0, "sigma": 0.1}, 4.0 * np.exp(0.005), 0.05),
])
def test_draw_means(value, mean_ms, tol):
    spec = parse_dist(value, "t: k", positive=True)
    x = _draws(spec)
    assert x.dtype.kind == "i"
    assert x.mean() / 1e6 == pytest.approx(mean_ms, abs=tol)
    assert spec.mean_ns / 1e6 == pytest.approx(mean_ms, abs=1e-9)


def test_normal_is_truncated_at_zero():
    x = _draws(parse_dist({"dist": "normal", "mean_ms": 0.5, "sd_ms": 1.0}, "t: k", positive=True))
    assert x.min() >= 0
    assert (x < 100_000).mean() < 0.2       # redrawn, not piled up at zero


def test_same_seed_same_draws():
    spec = parse_dist({"dist": "uniform", "low_ms": 1.0, "high_ms": 3.0}, "t: k", positive=True)
    np.testing.assert_array_equal(_draws(spec, seed=9), _draws(spec, seed=9))
    assert not np.array_equal(_draws(spec, seed=9), _draws(spec, seed=10))


def test_empirical_draws_only_measured_values(tmp_path):
    (tmp_path / "f.csv").write_text("frame_ms,other\n8.0,x\n9.5,y\n11.0,z\n")
    spec = parse_dist({"dist": "empirical", "csv": "f.csv"}, "t: k", positive=True, base=tmp_path)
    assert set(np.unique(_draws(spec))) == {8_000_000, 9_500_000, 11_000_000}


def test_replay_gives_the_measured_values_in_their_order_and_wraps(tmp_path):
    """A replay keeps the rows' order (the file is its own truth) and starts again after the last;
    negative control: an empirical draw of the same file does not keep the order."""
    values = [8.0, 30.0, 31.0, 29.0, 9.0, 8.5, 7.0]
    (tmp_path / "r.csv").write_text("game_ms\n" + "".join(f"{v}\n" for v in values))
    spec = parse_dist({"dist": "replay", "csv": "r.csv", "column": "game_ms"}, "t: k", positive=True, base=tmp_path)
    s = spec.bind(np.random.default_rng(1))
    got = [s.draw() for _ in range(2 * len(values) + 3)]
    assert got == [round(v * 1e6) for v in (values * 3)[:len(got)]]
    assert spec.mean_ns == pytest.approx(np.mean(values) * 1e6)
    e = parse_dist({"dist": "empirical", "csv": "r.csv", "column": "game_ms"}, "t: k", positive=True, base=tmp_path)
    d = e.bind(np.random.default_rng(1))
    assert [d.draw() for _ in range(len(values))] != got[:len(values)]


def test_zero_delay_allowed_zero_duration_not():
    assert parse_dist(0.0, "t: k", positive=False).a == 0
    with pytest.raises(Exception, match="t: k: duration must be > 0 ms"):
        parse_dist(0.0, "t: k", positive=True)
