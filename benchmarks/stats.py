"""Interval estimates over runs (Agarwal et al., 2021): stratified bootstrap CIs and the IQM.

A study has few seeds per (agent, extractor), so a point estimate alone would overstate what
it shows; every table reports the mean with a seeded percentile-bootstrap 95% interval.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np
from scipy.stats import trim_mean


def iqm(values, axis=None) -> np.ndarray | float:
    """Interquartile mean: the mean of the middle 50% (a 25% trimmed mean), robust to outliers
    yet less noisy than the median."""
    values = np.asarray(values, dtype=float)
    if axis is None:
        values, axis = values.ravel(), 0
    return trim_mean(values, 0.25, axis=axis)


def _mean(values, axis=None):
    return np.mean(values, axis=axis)


def bootstrap_ci(values: Sequence[float], strata: Sequence | None = None,
                 statistic: Callable = _mean, n_boot: int = 2000, confidence: float = 0.95,
                 seed: int = 0) -> tuple[float, float, float]:
    """``(point, low, high)``: ``statistic`` of ``values`` and its percentile-bootstrap interval.

    With ``strata`` (one label per value, e.g. the environment or task), each resample draws with
    replacement within every stratum separately, so each stratum keeps its size (rliable's
    stratified bootstrap). ``statistic(array, axis=1)`` must reduce rows; ``np.mean`` and
    ``iqm`` do. The same ``seed`` gives the same interval. NaNs are dropped first; no values
    give NaNs.
    """
    if not 0 < confidence < 1:
        raise ValueError(f"confidence must lie in (0, 1), got {confidence!r}")
    if n_boot < 1:
        raise ValueError(f"n_boot must be positive, got {n_boot!r}")
    values = np.asarray(values, dtype=float)
    labels = np.zeros(len(values), dtype=np.int64) if strata is None else np.asarray(strata)
    if len(labels) != len(values):
        raise ValueError(f"{len(values)} values but {len(labels)} strata labels")
    keep = ~np.isnan(values)
    values, labels = values[keep], labels[keep]
    if len(values) == 0:
        return float("nan"), float("nan"), float("nan")
    point = float(statistic(values[None, :], axis=1)[0])
    rng = np.random.default_rng(seed)
    groups = [values[labels == s] for s in _ordered_unique(labels)]
    samples = np.concatenate([g[_resample(rng, len(g), n_boot)] for g in groups], axis=1)
    low, high = _percentiles(statistic(samples, axis=1), confidence)
    return point, float(low), float(high)


def bootstrap_band(rows: np.ndarray, n_boot: int = 500, confidence: float = 0.95,
                   seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """``(low, high)`` per column: the percentile-bootstrap interval of the mean over rows
    (rows resampled whole: one row a seed's learning curve)."""
    rows = np.asarray(rows, dtype=float)
    idx = _resample(np.random.default_rng(seed), len(rows), n_boot)
    return _percentiles(rows[idx].mean(axis=1), confidence)


def _resample(rng: np.random.Generator, n: int, n_boot: int) -> np.ndarray:
    """``n_boot`` draws of ``n`` indices with replacement."""
    return rng.integers(0, n, size=(n_boot, n))


def _percentiles(stats: np.ndarray, confidence: float):
    alpha = (1 - confidence) / 2
    return np.quantile(stats, [alpha, 1 - alpha], axis=0)


def _ordered_unique(labels: np.ndarray) -> list:
    seen: dict = {}
    for label in labels.tolist():
        seen.setdefault(label, None)
    return list(seen)
