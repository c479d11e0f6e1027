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
    samples = np.concatenate(
        [g[rng.integers(0, len(g), size=(n_boot, len(g)))] for g in groups], axis=1)
    stats = statistic(samples, axis=1)
    alpha = (1 - confidence) / 2
    low, high = np.quantile(stats, [alpha, 1 - alpha])
    return point, float(low), float(high)


def _ordered_unique(labels: np.ndarray) -> list:
    seen: dict = {}
    for label in labels.tolist():
        seen.setdefault(label, None)
    return list(seen)
