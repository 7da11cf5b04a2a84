"""The one streaming quantile estimator (latency.metrics.Series, and latency.quantiles.Quantiles
counting log bins with it) against numpy's percentile on distributions with known quantiles,
with negative controls that another quantile definition is told apart."""

import numpy as np
import pytest

from latency.metrics import Series
from latency.quantiles import Quantiles

QS = (0, 1, 25, 50, 95, 99, 100)
RNG = np.random.default_rng(16)


def _series(x: np.ndarray, chunks: int = 7) -> Series:
    s = Series()
    for part in np.array_split(x, chunks):
        s.add(part)
    return s


def test_series_is_numpys_default_exactly_on_a_narrow_range():
    """A shuffled 0 .. 9_999 ns (quantile q of a uniform grid is (n - 1) q / 100, a closed form)
    and a skewed integer sample, spans under 2**18 ns: every percentile exactly numpy's."""
    grid = RNG.permutation(10_000).astype(np.int64) + 5_000_000
    s = _series(grid)
    for q in QS:
        assert s.quantile(q) == pytest.approx(5_000_000 + 9_999 * q / 100, abs=1e-6)
    skew = (RNG.exponential(20_000.0, 50_001)).astype(np.int64)
    skew = skew[skew < 200_000]
    s = _series(skew)
    for q in QS:
        assert s.quantile(q) == pytest.approx(np.percentile(skew, q), abs=1e-6)


def test_series_is_within_one_bin_of_numpy_on_a_wide_range():
    x = (RNG.lognormal(16.0, 0.5, 200_000)).astype(np.int64)        # ~9 ms median, tails to 60 ms
    s = _series(x)
    assert s.shift > 0
    for q in QS:
        want = np.percentile(x, q)
        assert want - (1 << s.shift) <= s.quantile(q) <= want + 1e-6


@pytest.mark.parametrize("name, draw, closed_form", [
    ("exponential", lambda n: RNG.exponential(0.5, n), lambda p: -0.5 * np.log1p(-p)),
    ("uniform", lambda n: RNG.uniform(0.0, 3.0, n), lambda p: 3.0 * p),
    ("lognormal", lambda n: RNG.lognormal(-2.0, 1.5, n), None),
])
def test_quantiles_within_a_half_bin_of_numpy(name, draw, closed_form):
    """Log bins 0.23 % wide: within 0.12 % of numpy's percentile (the same definition), and
    numpy's within sampling error of the distribution's own quantile."""
    x = draw(200_000)
    q = Quantiles()
    for part in np.array_split(x, 5):
        q.add(part)
    for p in (0.01, 0.25, 0.5, 0.95, 0.99):
        want = np.quantile(x, p)
        assert q.quantile(p) == pytest.approx(want, rel=1.2e-3)
        if closed_form is not None:
            assert want == pytest.approx(closed_form(p), rel=0.03)
    assert q.max == x.max() and q.mean == pytest.approx(x.mean(), rel=1e-12) and q.n == x.size
    assert q.quantile(1.0) <= x.max()


def test_exact_zeros_are_zero_and_bad_values_refused():
    q = Quantiles()
    q.add(np.zeros(900))
    q.add(np.full(100, 2.0))
    assert q.quantile(0.5) == 0.0 and q.quantile(0.95) == pytest.approx(2.0, rel=1.2e-3)
    for bad in ([-1.0], [np.nan], [np.inf]):
        with pytest.raises(ValueError):
            q.add(np.array(bad))
    assert np.isnan(Quantiles().quantile(0.5))


def test_negative_control_another_definition_is_told_apart():
    """On a small sample numpy's 'inverted_cdf' (the step definition) and 'lower' differ from its
    default by far more than the tolerances above: the checks compare definitions, not only
    magnitudes."""
    x = np.array([1.0, 2.0, 4.0, 8.0, 16.0, 32.0, 64.0, 128.0, 256.0, 512.0])
    q = Quantiles()
    q.add(x)
    s = _series((x * 1000).astype(np.int64))
    for p, other in ((0.5, "inverted_cdf"), (0.95, "lower")):
        default, alt = np.quantile(x, p), np.quantile(x, p, method=other)
        assert q.quantile(p) == pytest.approx(default, rel=1.2e-3)
        assert s.quantile(100 * p) == pytest.approx(1000 * default)
        assert abs(alt - default) > 0.05 * default
        assert q.quantile(p) != pytest.approx(alt, rel=1.2e-3)


def test_bin_counts_are_the_histogram_of_the_values():
    """Quantiles.counts against numpy's histogram over the same edges (the plots draw it)."""
    x = RNG.lognormal(-1.0, 1.0, 5000)
    q = Quantiles()
    q.add(x[:1000])
    q.add(x[1000:])
    want, _ = np.histogram(x, bins=q.edges())
    # numpy's last bin is closed; no value reaches it here
    np.testing.assert_array_equal(q.counts, want)
    assert q.counts.sum() == x.size
