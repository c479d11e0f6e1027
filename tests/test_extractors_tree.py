"""The decision-tree extractor: full fidelity on a feature-defined policy, VIPER, determinism."""

import numpy as np
import pytest

from agents.base import Agent
from dzenv.config import EnvConfig
from dzenv.features import decode_codes, feature_codes
from extractors import make_extractor
from extractors.experience import collect_experience
from extractors.formats import to_json, to_readable
from extractors.tree import (
    TreeExtractor,
    leaf_predicates,
    one_hot,
)
from extractors.validator import fidelity_coverage, heldout_states

CFG = EnvConfig()


class FeatureAgent(Agent):
    """Towards the nearest survivor; with none in sight, down unless an obstacle is below."""

    name = "feature-test"
    defaults: dict = {}

    def learn(self, budget, progress=False):
        raise NotImplementedError

    def action_values(self, states):
        f = states.symbolic(self.env_config.max_battery)
        act = np.where(f[:, 5] >= 2, f[:, 5] - 2, np.where(f[:, 1] == 1, 0, 1))
        q = np.tile([-3.0, -2.0, -4.0, -5.0], (len(states), 1))
        q[np.arange(len(states)), act] = 0.0
        return q


@pytest.fixture(scope="module")
def exp():
    return collect_experience(FeatureAgent(CFG), CFG, n_episodes=20, seed=0)


def test_full_fidelity_on_a_policy_of_the_features(exp):
    agent = FeatureAgent(CFG)
    rs = TreeExtractor(max_leaf_nodes=None).fit(exp).rules_
    assert all(not r.is_exact for r in rs.rules)
    held = heldout_states(agent, CFG, n_episodes=10, seed=0)
    assert fidelity_coverage(rs, held, agent.predict(held)) == {
        "fidelity": 1.0, "fidelity_all": 1.0, "coverage": 1.0}
    assert sum(r.support for r in rs.rules) == len(exp.states)
    assert all(r.confidence == 1.0 for r in rs.rules)
    text = to_readable(rs)
    assert "IF survivor = up THEN Up" in text and "confidence 1.00" in text


def test_size_limits(exp):
    small = TreeExtractor(max_leaf_nodes=3).fit(exp).rules_
    assert len(small) == 3 and small.meta["n_leaves"] == 3
    assert len(TreeExtractor(max_depth=1, max_leaf_nodes=None).fit(exp).rules_) == 2
    pruned = TreeExtractor(max_leaf_nodes=None, ccp_alpha=0.05).fit(exp).rules_
    assert len(pruned) < len(TreeExtractor(max_leaf_nodes=None).fit(exp).rules_)
    # Support counts states, confidence is the leaf's purity by those counts.
    for r in small.rules:
        assert 0 < r.confidence <= 1 and r.support > 0
    assert sum(r.support for r in small.rules) == len(exp.states)


def test_leaf_paths_are_exact_leaf_membership(exp):
    est = TreeExtractor(max_leaf_nodes=12).fit(exp)
    feats = exp.symbolic
    leaves = est.tree_.apply(one_hot(feats))
    for leaf, preds in leaf_predicates(est.tree_).items():
        mask = np.ones(len(feats), dtype=bool)
        for p in preds:
            mask &= p.mask(feats)
        assert (mask == (leaves == leaf)).all()


def test_codes_round_trip():
    feats = np.array([[4, 4, 4, 4, 3, 5, 5, 3, 5, 5], [0] * 10,
                      [1, 2, 3, 0, 1, 2, 3, 1, 4, 2]])
    assert (decode_codes(feature_codes(feats)) == feats).all()
    assert one_hot(feats).sum(axis=1).tolist() == [10, 10, 10]


def test_determinism(exp):
    a = to_json(TreeExtractor().fit(exp).rules_)
    assert to_json(TreeExtractor().fit(exp).rules_) == a
    assert to_json(make_extractor("tree").fit(exp).rules_) == a


def test_viper_keeps_the_best_iteration(exp):
    est = TreeExtractor(viper=True, max_leaf_nodes=None, viper_iterations=3, viper_episodes=5,
                        viper_eval_episodes=3).fit(exp)
    hist = est.rules_.meta["viper"]
    assert [h["iteration"] for h in hist] == [0, 1, 2]
    assert all(h["n_states"] > 0 for h in hist)
    assert hist[-1]["n_states"] >= hist[0]["n_states"]  # the dataset aggregates
    agent = FeatureAgent(CFG)
    held = heldout_states(agent, CFG, n_episodes=5, seed=0)
    assert fidelity_coverage(est.rules_, held, agent.predict(held))["fidelity"] == 1.0
    again = TreeExtractor(viper=True, max_leaf_nodes=None, viper_iterations=3,
                          viper_episodes=5, viper_eval_episodes=3).fit(exp)
    assert to_json(again.rules_) == to_json(est.rules_)
