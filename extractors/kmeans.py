"""Sun-style rule extraction as the thesis (chapter 5): cluster the Q-vectors, one rule each.

Normalise the Q-vectors, k-means (k = 20, n_init = 10, fixed random_state), and for every
cluster a rule ``IF the state is one of the cluster's states THEN argmax(centroid)``.

Two ways to cluster a large table. By default, past ``minibatch_threshold`` points, the centres
are fitted by ``MiniBatchKMeans`` (float32) on a seeded sample of ``fit_sample`` points and every
point then goes to its nearest centre, which keeps the thesis-preset Q-table within seconds
(``benchmarks/scripts/kmeans_speed.py``): this is *not* the thesis's k-means. ``full=True`` is the
listing: scikit-learn's ``KMeans`` (float64, Lloyd) on every point, however many, minutes on the
thesis-preset table. The two differ most where a few outlying Q-vectors dominate the scale.

``generalise=True`` describes each cluster by feature predicates instead (see docs/rules.md), so
that its rules fire on states never seen in training.
"""

from __future__ import annotations

import warnings

import numpy as np
from sklearn.cluster import KMeans, MiniBatchKMeans
from sklearn.exceptions import ConvergenceWarning

from dzenv.features import FEATURES
from dzenv.plumbing.params import Int, OneOf, Real, check_int, declared
from extractors.base import Experience, Extractor
from extractors.ruleset import Predicate, Rule, RuleSet, with_default

NORMALISATIONS = ("minmax", "max", "state", "none")
DUPLICATES = ("mean", "none")


def normalise_q(q: np.ndarray, how: str) -> np.ndarray:
    """``minmax``: global min-max to [0, 1] (the thesis's text); ``max``: divide by the global
    maximum (the thesis's listing); ``state``: min-max within each state; ``none``."""
    q = np.asarray(q, dtype=np.float64)
    if how == "none":
        return q.copy()
    if how == "minmax":
        lo, hi = q.min(), q.max()
        return (q - lo) / (hi - lo) if hi > lo else np.zeros_like(q)
    if how == "max":
        hi = q.max()
        if hi == 0:
            raise ValueError("normalise='max' divides by the largest Q-value, which is 0 here; "
                             "use normalise='minmax'")
        return q / hi
    if how == "state":
        lo = q.min(axis=1, keepdims=True)
        span = q.max(axis=1, keepdims=True) - lo
        return np.divide(q - lo, span, out=np.zeros_like(q), where=span > 0)
    raise ValueError(f"normalise must be one of {', '.join(NORMALISATIONS)}; got {how!r}")


def shared_predicates(features: np.ndarray, min_share: float) -> tuple[Predicate, ...]:
    """For each feature, the fewest values (most frequent first) that cover at least
    ``min_share`` of the rows; features whose set would be every value are left out."""
    preds = []
    for j, feat in enumerate(FEATURES):
        counts = np.bincount(features[:, j], minlength=len(feat.values))
        order = np.argsort(-counts, kind="stable")
        cum = np.cumsum(counts[order]) / max(len(features), 1)
        n_keep = int(np.searchsorted(cum, min_share - 1e-12) + 1)
        keep = order[:n_keep]
        if n_keep < len(feat.values):
            preds.append(Predicate(feat.name, tuple(feat.values[v] for v in keep)))
    return tuple(preds)


@declared
class KMeansExtractor(Extractor):
    """Parameters (see docs/rules.md for the choices):

    ``n_clusters`` (20, the thesis's listing), ``n_init`` (10), ``random_state`` (0);
    ``normalise``: "minmax" (default), "max" (the listing), "state", "none";
    ``duplicates``: "mean" (default: states that differ only in battery, the same grid and
    position, are one point with their mean Q-vector) or "none" (one point per table state;
    rules may then list the same grid + position; the first listed rule wins);
    ``minibatch_threshold`` (points above which MiniBatchKMeans on float32 is used, fitted
    on a seeded sample of ``fit_sample`` points, then every point labelled), ``batch_size``;
    ``full`` (False; True: ``KMeans`` on every point whatever their number, as the listing);
    ``generalise`` (predicate rules) with ``min_share``; ``max_rules`` (None; the one size
    knob every built-in extractor shares: at most that many rules, the default rule included,
    i.e. ``n_clusters = max_rules - 1`` when set); ``default_rule`` ("auto": True unless
    ``full``; True ends the rules with a default rule fitted on the experience states no
    cluster rule covers, so the rules decide everywhere; False keeps the thesis's bare cluster
    rules, which ``full=True``, the listing's method, also implies by default).
    """

    name = "kmeans"
    constraints = {
        "n_clusters": Int(1), "n_init": Int(1), "random_state": Int(0, none_ok=True),
        "normalise": OneOf(*NORMALISATIONS), "duplicates": OneOf(*DUPLICATES),
        "minibatch_threshold": Int(1), "fit_sample": Int(1), "batch_size": Int(1),
        "full": OneOf(True, False), "generalise": OneOf(True, False),
        "min_share": Real(0.0, 1.0, open_low=True), "max_rules": Int(1, none_ok=True),
        "default_rule": OneOf("auto", True, False)}
    n_clusters: int = 20
    n_init: int = 10
    random_state: int | None = 0
    normalise: str = "minmax"
    duplicates: str = "mean"
    minibatch_threshold: int = 200_000
    fit_sample: int = 200_000
    batch_size: int = 8192
    full: bool = False
    generalise: bool = False
    min_share: float = 0.9
    max_rules: int | None = None
    default_rule: str | bool = "auto"

    def _validate(self) -> None:
        super()._validate()
        # With a default rule, one of the max_rules is the default: at least one cluster rule.
        check_int("max_rules", self.max_rules, 2 if self._with_default() else 1, none_ok=True)

    def _with_default(self) -> bool:
        return (not self.full) if self.default_rule == "auto" else bool(self.default_rule)

    def _k(self) -> int:
        """The clusters asked for: ``n_clusters``, or what ``max_rules`` leaves room for."""
        if self.max_rules is None:
            return int(self.n_clusters)
        return int(self.max_rules) - (1 if self._with_default() else 0)

    def fit(self, experience: Experience) -> KMeansExtractor:
        self._validate()  # parameters may have been set by attribute since construction
        q_rows = np.asarray(experience.q_values, dtype=np.float64)
        keys_rows = experience.keys
        if len(q_rows) == 0:
            raise ValueError("the experience holds no states to cluster")
        if self.duplicates == "mean":
            keys, inverse = np.unique(keys_rows, return_inverse=True)
            inverse = inverse.ravel()
            if len(keys) == len(keys_rows):
                q = q_rows[np.argsort(inverse)]
            else:
                counts = np.bincount(inverse)
                q = np.stack([np.bincount(inverse, weights=q_rows[:, a]) / counts
                              for a in range(4)], axis=1)
        else:
            keys, inverse, q = keys_rows, np.arange(len(keys_rows)), q_rows
        x = normalise_q(q, self.normalise)
        labels, algorithm, inertia = self._cluster(x)
        self.labels_ = labels
        k = int(labels.max()) + 1
        sizes = np.bincount(labels, minlength=k)
        # Centroids from the members, in float64: MiniBatchKMeans's centres are running means.
        centroids = np.stack([np.bincount(labels, weights=x[:, a], minlength=k)
                              for a in range(4)], axis=1) / np.maximum(sizes, 1)[:, None]
        raw_means = np.stack([np.bincount(labels, weights=q[:, a], minlength=k)
                              for a in range(4)], axis=1) / np.maximum(sizes, 1)[:, None]
        self.cluster_centers_ = centroids
        own = np.argmax(q, axis=1)
        actions = np.argmax(centroids, axis=1)
        agree = np.bincount(labels, weights=(own == actions[labels]), minlength=k)
        clusters = [c for c in np.argsort(-sizes, kind="stable") if sizes[c] > 0]
        if self.generalise:
            rules = self._generalised(experience, labels[inverse], actions, clusters,
                                      raw_means)
        else:
            rules = [Rule(action=int(actions[c]), states=keys[labels == c],
                          support=int(sizes[c]), confidence=float(agree[c] / sizes[c]),
                          stats={"cluster": int(c), "centroid": centroids[c].tolist(),
                                 "mean_q": raw_means[c].tolist()})
                     for c in clusters]
        cfg = experience.env_config
        self.rules_ = RuleSet(rules, cfg.n_rows, cfg.n_cols, cfg.max_battery, meta={
            "extractor": self.name, "params": self.get_params(), "algorithm": algorithm,
            "inertia": float(inertia), "n_points": int(len(x))})
        if self._with_default():
            self.rules_ = with_default(self.rules_, experience.states, experience.actions)
        return self

    def _cluster(self, x: np.ndarray):
        k = min(self._k(), len(x))
        with warnings.catch_warnings():
            # Fewer distinct Q-vectors than clusters is legitimate (a small table); the empty
            # clusters simply yield no rule.
            warnings.simplefilter("ignore", ConvergenceWarning)
            if not self.full and len(x) > int(self.minibatch_threshold):
                # scikit-learn 1.9's MiniBatchKMeans draws every batch with
                # ``RandomState.choice(n, p=weights)``, O(n) per step: on millions of points
                # that sampling alone takes longer than the budget. The centres are fitted on a
                # seeded sample instead, and every point then goes to its nearest centre.
                x32 = x.astype(np.float32)
                n_fit = min(len(x), int(self.fit_sample))
                rng = np.random.default_rng(self.random_state)
                sample = np.sort(rng.choice(len(x), n_fit, replace=False))
                est = MiniBatchKMeans(n_clusters=k, n_init=int(self.n_init),
                                      random_state=self.random_state,
                                      batch_size=int(self.batch_size), compute_labels=False)
                est.fit(x32[sample])
                step = 1_000_000
                labels = np.concatenate([est.predict(x32[i:i + step])
                                         for i in range(0, len(x32), step)])
                centres = est.cluster_centers_.astype(np.float64)
                inertia = float(((x - centres[labels]) ** 2).sum())
                return labels.astype(np.int64), "MiniBatchKMeans", inertia
            est = KMeans(n_clusters=k, n_init=int(self.n_init), random_state=self.random_state)
            est.fit(x)
            return est.labels_.astype(np.int64), "KMeans", est.inertia_

    def _generalised(self, experience, row_labels, actions, clusters, raw_means):
        feats = experience.symbolic
        greedy = np.asarray(experience.actions)
        rules, seen = [], set()
        for c in clusters:
            preds = shared_predicates(feats[row_labels == c], float(self.min_share))
            if preds in seen:
                continue
            seen.add(preds)
            fires = np.ones(len(feats), dtype=bool)
            for p in preds:
                fires &= p.mask(feats)
            support = int(fires.sum())
            conf = float((greedy[fires] == actions[c]).mean()) if support else 0.0
            rules.append(Rule(action=int(actions[c]), predicates=preds, support=support,
                              confidence=conf,
                              stats={"cluster": int(c), "cluster_size": int((row_labels == c)
                                                                            .sum()),
                                     "mean_q": raw_means[c].tolist()}))
        # Overlapping descriptions: the most trustworthy rule speaks first.
        rules.sort(key=lambda r: (-r.confidence, -r.support, r.stats["cluster"]))
        return rules


@declared
class GeneralisingKMeansExtractor(KMeansExtractor):
    """``kmeans`` with ``generalise=True``: each cluster described by the feature predicates its
    states share, so that its rules fire on unseen states. Registered under its own name so a
    study compares it with the thesis's exact-state rules side by side."""

    name = "kmeans-gen"
    generalise: bool = True
