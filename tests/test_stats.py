"""Bootstrap intervals and the IQM on data whose answer is known."""

import numpy as np
import pytest

from benchmarks.config import parse_value
from benchmarks.stats import bootstrap_ci, iqm


def test_constant_data_gives_zero_width_interval_at_the_constant():
    point, low, high = bootstrap_ci([0.7] * 5, seed=3)
    assert point == pytest.approx(0.7) and low == pytest.approx(0.7)
    assert high == pytest.approx(0.7)


def test_interval_covers_the_mean_and_shrinks_with_n():
    rng = np.random.default_rng(0)
    widths = []
    for n in (10, 100, 1000):
        data = rng.normal(5.0, 2.0, size=n)
        point, low, high = bootstrap_ci(data, seed=0)
        assert low < 5.0 < high
        assert point == pytest.approx(data.mean())
        widths.append(high - low)
        # The normal-theory width 2 * 1.96 * sigma / sqrt(n), within bootstrap noise.
        assert high - low == pytest.approx(2 * 1.96 * 2.0 / np.sqrt(n), rel=0.3)
    assert widths[0] > widths[1] > widths[2]


def test_same_seed_same_interval_other_seed_other_interval():
    data = np.arange(20.0) ** 1.5
    assert bootstrap_ci(data, seed=1) == bootstrap_ci(data, seed=1)
    assert bootstrap_ci(data, seed=1) != bootstrap_ci(data, seed=2)


def test_iqm_and_nan_and_errors():
    assert iqm(np.arange(1.0, 9.0)) == pytest.approx(4.5)  # mean of 3, 4, 5, 6
    point, low, high = bootstrap_ci(np.arange(1.0, 9.0), statistic=iqm, seed=0)
    assert point == pytest.approx(4.5) and low <= 4.5 <= high
    assert bootstrap_ci([1.0, np.nan, 1.0])[0] == pytest.approx(1.0)
    assert all(np.isnan(bootstrap_ci([])))
    with pytest.raises(ValueError, match="confidence"):
        bootstrap_ci([1.0], confidence=1.5)
    assert bootstrap_ci([0.3]) == (0.3, 0.3, 0.3)


@pytest.mark.parametrize("text, value", [
    ("5000", 5000), ("1_000_500", 1_000_500), ("0.2", 0.2), ("1e-3", 1e-3), ("true", True),
    ("False", False), ("null", None), ("thesis", "thesis"), ('"42"', "42"),
    ("[64, 64]", [64, 64]), ("__import__('os')", "__import__('os')"),
])
def test_set_values_are_literals_never_code(text, value):
    assert parse_value(text) == value and type(parse_value(text)) is type(value)
