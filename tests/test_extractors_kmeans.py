"""The Sun-style k-means extractor on small hand-checked Q-tables."""

import numpy as np
import pytest

from dzenv.batch import StateBatch
from dzenv.config import EnvConfig
from dzenv.features import N_FEATURES
from extractors import make_extractor
from extractors.base import Experience
from extractors.formats import to_json
from extractors.kmeans import KMeansExtractor, normalise_q, shared_predicates
from extractors.ruleset import NO_RULE, state_keys

CFG = EnvConfig(size=3, n_obstacles=1, n_survivors=1, n_chargers=1)
# Three states that want Up, three that want Right; all Q-values negative, as ours are.
LAYOUTS = [". . .\n. A .\n. . .", ". . .\n. . .\nA . .", ". . .\nX A .\n. . S",
           "A . .\n. . .\n. . .", ". A .\n. . .\n. . .", ". . S\n. . A\n. . ."]
Q = np.array([[-1, -5, -5, -5], [-1.2, -5, -5.1, -5], [-0.9, -5, -4.9, -5.2],
              [-5, -5, -5, -1], [-5.1, -4.8, -5, -1.1], [-5, -5.2, -5, -0.8]])


def experience(layouts=LAYOUTS, q=Q, batteries=None) -> Experience:
    states = StateBatch.from_maps(layouts, batteries if batteries is not None else -1)
    q = np.asarray(q, dtype=float)
    return Experience(CFG, states, q, np.argmax(q, axis=1),
                      teacher=lambda s: np.zeros((len(s), 4)), make_env=lambda: None)


def test_two_clusters_two_rules_hand_checked():
    exp = experience()
    rs = KMeansExtractor(n_clusters=2).fit(exp).rules_
    assert len(rs) == 3 and sorted(r.action for r in rs.body) == [0, 3]
    # The clusters cover every state: the default rule is fitted on all of them (a 3-3 tie
    # goes to the lowest action) and never decides here.
    assert rs.default.action == 0 and rs.default.support == 0
    by_action = {r.action: r for r in rs.body}
    assert by_action[0].states.tolist() == sorted(exp.keys[:3].tolist())
    assert by_action[3].states.tolist() == sorted(exp.keys[3:].tolist())
    assert all(r.support == 3 and r.confidence == 1.0 for r in rs.body)
    assert rs.meta["extractor"] == "kmeans" and rs.meta["algorithm"] == "KMeans"
    assert (rs.predict(exp.states) == exp.actions).all()
    assert by_action[0].stats["mean_q"] == pytest.approx(Q[:3].mean(axis=0).tolist())


def test_the_listings_max_normalisation_flips_negative_q_values():
    # Dividing by a negative maximum reverses the order: the centroid's argmax is then the
    # worst action. "minmax" keeps the order.
    rs = KMeansExtractor(n_clusters=2, normalise="max").fit(experience()).rules_
    by_size = {tuple(r.stats["mean_q"]): r.action for r in rs.body}
    by_size.pop(tuple(rs.default.stats.get("mean_q", ())), None)
    for mean_q, action in by_size.items():
        assert action == int(np.argmin(mean_q))
    with pytest.raises(ValueError, match="largest Q-value, which is 0"):
        KMeansExtractor(normalise="max").fit(experience(q=np.zeros((6, 4))))


def test_normalisations():
    q = np.array([[-4.0, -2.0], [0.0, -1.0]])
    assert normalise_q(q, "minmax").tolist() == [[0.0, 0.5], [1.0, 0.75]]
    assert normalise_q(q, "state").tolist() == [[0.0, 1.0], [1.0, 0.0]]
    assert normalise_q(np.ones((2, 2)), "minmax").tolist() == [[0, 0], [0, 0]]
    with pytest.raises(ValueError, match="minmax, max, state, none"):
        normalise_q(q, "zscore")


def test_states_differing_only_in_battery_become_one_point():
    # The same grid + position at two batteries: "mean" averages their Q-vectors.
    lay = LAYOUTS + [LAYOUTS[0]]
    q = np.vstack([Q, [[-9, -9, -9, -8]]])
    exp = experience(lay, q, batteries=[20] * 6 + [3])
    est = KMeansExtractor(n_clusters=2).fit(exp)
    assert est.rules_.meta["n_points"] == 6
    assert sum(len(r.states) for r in est.rules_.body) == 6
    raw = KMeansExtractor(n_clusters=2, duplicates="none").fit(exp).rules_
    assert raw.meta["n_points"] == 7
    with pytest.raises(ValueError, match="duplicates"):
        KMeansExtractor(duplicates="first").fit(exp)


def test_minibatch_path_finds_the_same_clusters():
    exp = experience()
    full = KMeansExtractor(n_clusters=2).fit(exp).rules_
    mb = KMeansExtractor(n_clusters=2, minibatch_threshold=3, fit_sample=6,
                         batch_size=6).fit(exp).rules_
    assert mb.meta["algorithm"] == "MiniBatchKMeans"
    assert sorted((r.action, tuple(r.states)) for r in mb.body) == \
        sorted((r.action, tuple(r.states)) for r in full.body)


def test_full_option_clusters_every_point_with_kmeans():
    exp = experience()
    default = KMeansExtractor(n_clusters=2).fit(exp).rules_
    # Above the threshold the default samples and uses MiniBatchKMeans; full=True does not.
    full = KMeansExtractor(n_clusters=2, minibatch_threshold=3, fit_sample=4, full=True)
    rules = full.fit(exp).rules_
    assert rules.meta["algorithm"] == "KMeans" and rules.meta["params"]["full"] is True
    assert [(r.action, r.states.tolist(), r.stats) for r in rules.body] == \
        [(r.action, r.states.tolist(), r.stats) for r in default.body]
    assert rules.default is None and default.default is not None  # the listing's bare rules
    with pytest.raises(ValueError, match="full must be one of true, false"):
        KMeansExtractor(full="yes").fit(exp)


def test_more_clusters_than_points_and_determinism():
    exp = experience()
    a = KMeansExtractor().fit(exp).rules_  # k = 20 > 6 points
    assert 1 <= len(a.body) <= 6 and sum(len(r.states) for r in a.body) == 6
    assert to_json(KMeansExtractor().fit(exp).rules_) == to_json(a)
    assert to_json(make_extractor("kmeans").fit(exp).rules_) == to_json(a)


def test_generalised_rules_fire_on_unseen_states():
    exp = experience()
    rs = KMeansExtractor(n_clusters=2, generalise=True, min_share=1.0).fit(exp).rules_
    assert all(not r.is_exact for r in rs.rules)
    unseen = experience([". . .\n. . .\n. A ."], [[0, 0, 0, 0]]).states
    assert state_keys(unseen)[0] not in exp.keys
    assert rs.predict(unseen)[0] != NO_RULE
    # On the training states the rules say what the clusters said.
    assert (rs.predict(exp.states) == exp.actions).mean() >= 0.5


def test_shared_predicates_pick_the_fewest_values():
    feats = np.zeros((10, N_FEATURES), dtype=np.int64)
    feats[:, 0] = [0] * 7 + [1] * 2 + [4]    # up: empty x7, obstacle x2, wall x1
    feats[:, 7] = 3
    preds = {p.feature: p.values for p in shared_predicates(feats, 0.9)}
    assert preds["up"] == ("empty", "obstacle") and preds["battery"] == ("high",)
    assert {p.feature: p.values for p in shared_predicates(feats, 0.7)}["up"] == ("empty",)


def test_rejects_bad_parameters():
    with pytest.raises(ValueError, match="extractor 'kmeans' has no parameter 'k'; allowed: "):
        make_extractor("kmeans", k=3)
    with pytest.raises(TypeError, match="'k'"):  # the constructor's own signature
        KMeansExtractor(k=3)
    with pytest.raises(ValueError, match="min_share"):
        KMeansExtractor(generalise=True, min_share=0).fit(experience())


def test_max_rules_bounds_the_rules_and_the_default_can_be_left_out():
    exp = experience()
    rs = KMeansExtractor(max_rules=3).fit(exp).rules_  # two clusters and the default
    assert len(rs) == 3 and rs.default is not None and len(rs.body) == 2
    bare = KMeansExtractor(n_clusters=2, default_rule=False).fit(exp).rules_
    assert bare.default is None and [r.states.tolist() for r in bare.rules] == \
        [r.states.tolist() for r in rs.body]
    # The default decides states no cluster holds, so the rules never fall silent.
    unseen = experience([". . .\n. . .\n. A ."], [[0, 0, 0, 0]]).states
    assert rs.predict(unseen)[0] == rs.default.action and bare.predict(unseen)[0] == NO_RULE
    with pytest.raises(ValueError, match="max_rules must be an integer >= 2"):
        KMeansExtractor(max_rules=1)
    with pytest.raises(ValueError, match="default_rule"):
        KMeansExtractor(default_rule="no")
    # The listing's full KMeans keeps its bare cluster rules unless asked for a default.
    assert KMeansExtractor(n_clusters=2, full=True).fit(exp).rules_.default is None
    assert KMeansExtractor(n_clusters=2, full=True,
                           default_rule=True).fit(exp).rules_.default is not None
