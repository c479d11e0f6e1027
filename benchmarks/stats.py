"""Interval estimates over runs (Agarwal et al., 2021): bootstrap CIs and the IQM, from SciPy.

A study has few seeds per (agent, extractor), so a point estimate alone would overstate what
it shows; every table reports the mean with a seeded percentile-bootstrap 95% interval.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np
from scipy.stats import bootstrap, trim_mean

# Below this many seeds a percentile bootstrap over seeds is just their [min, max]: tables and
# plots show that range instead, and say so.
MIN_SEEDS_FOR_CI = 5


def t_interval(values: Sequence[float], confidence: float = 0.95) -> tuple[float, float, float]:
    """``(mean, low, high)``: Student's t interval of the mean, for the few-seed case the
    bootstrap cannot serve (with 3 seeds a percentile bootstrap is their range). It assumes the
    values roughly normal, and with few of them it is wide: that width is the honest answer.
    NaNs are dropped; fewer than two values give NaN bounds."""
    from scipy.stats import t

    values = np.asarray(values, dtype=float)
    values = values[~np.isnan(values)]
    mean = float(values.mean()) if len(values) else float("nan")
    if len(values) < 2:
        return mean, float("nan"), float("nan")
    half = float(t.ppf(0.5 + confidence / 2, len(values) - 1) * values.std(ddof=1)
                 / np.sqrt(len(values)))
    return mean, mean - half, mean + half


def iqm(values, axis=None) -> np.ndarray | float:
    """Interquartile mean: the mean of the middle 50% (a 25% trimmed mean), robust to outliers
    yet less noisy than the median."""
    values = np.asarray(values, dtype=float)
    if axis is None:
        values, axis = values.ravel(), 0
    return trim_mean(values, 0.25, axis=axis)


def bootstrap_ci(values: Sequence[float], statistic: Callable = np.mean, n_boot: int = 2000,
                 confidence: float = 0.95, seed: int = 0) -> tuple[float, float, float]:
    """``(point, low, high)``: ``statistic`` of ``values`` and its percentile-bootstrap interval
    (``scipy.stats.bootstrap``, resampling with a generator seeded by ``seed``, so the same seed
    gives the same interval). ``statistic(array, axis=...)`` must reduce along ``axis``;
    ``np.mean`` and ``iqm`` do. NaNs are dropped first; no values give NaNs, one value a
    zero-width interval at it.
    """
    if not 0 < confidence < 1:
        raise ValueError(f"confidence must lie in (0, 1), got {confidence!r}")
    if n_boot < 1:
        raise ValueError(f"n_boot must be positive, got {n_boot!r}")
    values = np.asarray(values, dtype=float)
    values = values[~np.isnan(values)]
    if len(values) == 0:
        return float("nan"), float("nan"), float("nan")
    point = float(statistic(values, axis=0))
    if len(values) == 1:
        return point, point, point
    low, high = _interval(values, statistic, n_boot, confidence, seed)
    return point, float(low), float(high)


def bootstrap_band(rows: np.ndarray, n_boot: int = 500, confidence: float = 0.95,
                   seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """``(low, high)`` per column: the percentile-bootstrap interval of the mean over rows
    (rows resampled whole: one row a seed's learning curve)."""
    return _interval(np.asarray(rows, dtype=float), np.mean, n_boot, confidence, seed)


def _interval(data: np.ndarray, statistic: Callable, n_boot: int, confidence: float, seed: int):
    res = bootstrap((data,), statistic, n_resamples=n_boot, confidence_level=confidence,
                    method="percentile", axis=0, vectorized=True,
                    rng=np.random.default_rng(seed))
    return res.confidence_interval.low, res.confidence_interval.high
