"""The decision-tree extractor: full fidelity on a feature-defined policy, VIPER, determinism."""

import numpy as np
import pytest

from agents.base import Agent
from dzenv.batch import StateBatch
from dzenv.config import EnvConfig
from dzenv.features import decode_codes, feature_codes
from extractors import make_extractor
from extractors.experience import collect_experience
from extractors.formats import to_json, to_readable
from extractors.tree import (
    TreeExtractor,
    leaf_predicates,
    one_hot,
    valid_actions,
)
from extractors.validator import fidelity_coverage, heldout_states

CFG = EnvConfig()


class FeatureAgent(Agent):
    """Towards the nearest survivor; with none in sight, down unless an obstacle is below."""

    name = "feature-test"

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
    fc = fidelity_coverage(rs, held, agent.predict(held))
    assert (fc["fidelity"], fc["fidelity_all"]) == (1.0, 1.0)
    assert (rs.predict(held) >= 0).all()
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


class NoisyAgent(FeatureAgent):
    """Action values that are a fixed pseudo-random function of the features: a policy that
    needs many leaves, so size limits bind."""

    name = "noisy-test"

    def action_values(self, states):
        f = states.symbolic(self.env_config.max_battery).astype(np.float64)
        mix = f @ np.array([1.3, 2.9, 0.7, 4.1, 3.3, 1.9, 5.3, 2.3, 0.9, 3.7])
        return np.stack([np.sin(mix * (k + 1.7)) for k in range(4)], axis=1)


class LogitAgent(FeatureAgent):
    """A policy-gradient-like teacher: its action values are logits."""

    name = "logit-test"

    def action_values(self, states):
        return 4.0 * super().action_values(states) + NoisyAgent.action_values(self, states)


@pytest.fixture(scope="module")
def noisy_exp():
    return collect_experience(NoisyAgent(CFG), CFG, n_episodes=20, seed=0)


def _fresh_states():
    return heldout_states(NoisyAgent(CFG), CFG, n_episodes=8, seed=3)


VIPER_SMALL = {"viper_iterations": 3, "viper_episodes": 4, "viper_eval_episodes": 3}


@pytest.mark.parametrize("params", [{"max_rules": 6}, {"viper": True, "max_rules": 6,
                                                       **VIPER_SMALL}])
def test_rules_end_with_a_default_and_always_decide(noisy_exp, params):
    rs = TreeExtractor(**params).fit(noisy_exp).rules_
    assert rs.rules[-1].is_default and rs.default is rs.rules[-1]
    assert all(not r.is_default for r in rs.body)
    held = _fresh_states()
    assert (rs.predict(held) >= 0).all()
    assert rs.default.support > 0 and 0 < rs.default.confidence <= 1


@pytest.mark.parametrize("m", [1, 2, 5, 12])
def test_max_rules_is_the_rule_count(noisy_exp, m):
    rs = TreeExtractor(max_rules=m, max_leaf_nodes=3).fit(noisy_exp).rules_  # max_rules wins
    assert len(rs) == m and rs.meta["n_leaves"] == m
    assert sum(r.support for r in rs.rules) == len(noisy_exp.states)
    viper = TreeExtractor(viper=True, max_rules=m, **VIPER_SMALL).fit(noisy_exp).rules_
    assert len(viper) == m


@pytest.mark.parametrize("bad", [0, -3, 2.5, True, "8"])
def test_bad_max_rules(bad):
    with pytest.raises(ValueError, match="max_rules must be an integer >= 1 or null"):
        make_extractor("viper", max_rules=bad)
    with pytest.raises(ValueError, match="max_rules"):
        TreeExtractor(max_rules=bad)


def test_viper_layout_budget_is_checked():
    with pytest.raises(ValueError, match="viper_iterations \\* viper_episodes"):
        TreeExtractor(viper=True, viper_iterations=100, viper_episodes=1000)


def test_the_default_rule_keeps_the_trees_decisions(noisy_exp):
    est = TreeExtractor(max_rules=16).fit(noisy_exp)
    held = _fresh_states()
    tree_says = est.tree_.predict(one_hot(held.symbolic(CFG.max_battery)))
    assert (est.rules_.predict(held) == tree_says).all()
    assert est.rules_.decided_by_default(held).any()
    # The default rule stands for the largest leaf.
    assert est.rules_.default.support == max(r.support for r in est.rules_.rules)


def test_viper_with_logits_as_teacher_values(noisy_exp):
    from dataclasses import replace

    teacher = LogitAgent(CFG)
    exp = replace(noisy_exp, teacher=teacher.action_values)
    est = TreeExtractor(viper=True, max_rules=8, **VIPER_SMALL).fit(exp)
    hist = est.rules_.meta["viper"]
    assert len(hist) == 3 and sum(h["chosen"] for h in hist) == 1
    for h in hist:
        assert 0 <= h["fidelity"] <= 1 and 0 <= h["weighted_fidelity"] <= 1
        assert 0 <= h["rescue_rate"] <= 1 and np.isfinite(h["mean_return"])
    # Log-probabilities are the logits shifted by one constant per state: same gaps, so the
    # same weights and the same rules.
    def log_probs(states):
        z = teacher.action_values(states)
        return z - np.log(np.exp(z).sum(axis=1, keepdims=True))

    again = TreeExtractor(viper=True, max_rules=8, **VIPER_SMALL).fit(
        replace(noisy_exp, teacher=log_probs))
    assert to_json(again.rules_) == to_json(est.rules_)


def test_gap_weighting(noisy_exp):
    plain = TreeExtractor(max_rules=8).fit(noisy_exp)
    gap = TreeExtractor(max_rules=8, weighting="gap").fit(noisy_exp)
    assert len(gap.rules_) == 8 and gap.rules_.rules[-1].is_default
    held = _fresh_states()
    # The default keeps the weighted tree's decisions too.
    assert (gap.rules_.predict(held) ==
            gap.tree_.predict(one_hot(held.symbolic(CFG.max_battery)))).all()
    assert to_json(gap.rules_) != to_json(plain.rules_)
    with pytest.raises(ValueError, match="weighting must be one of count, gap, visits, "
                                         "gap-visits"):
        TreeExtractor(weighting="visit")


def test_valid_labels_step_off_where_the_agent_bumps():
    # On a charger in the top-left corner: Up and Left bump the border, Right walks into X.
    states = StateBatch.from_maps(["A X .\n. . S\n. . .", ". . .\n. A S\n. . ."], [20, 20])
    states.grids[0, 0, 0] = 3  # the agent stands on a charger
    q = np.array([[5.0, 1.0, 4.0, 3.0],    # greedy Up: a bump; the best valid action is Down
                  [0.0, 1.0, 2.0, 3.0]])   # greedy Right rescues: valid already
    assert valid_actions(states, q, EnvConfig(size=3, n_obstacles=1, n_survivors=1,
                                              n_chargers=1)).tolist() == [1, 3]
    # A cell walled in on all sides has no valid action: the greedy one stays.
    boxed = StateBatch.from_maps(["A X\nX S"], [20])
    assert valid_actions(boxed, np.array([[0.0, 2.0, 1.0, 0.0]]),
                         EnvConfig(size=2, n_obstacles=2, n_survivors=1,
                                   n_chargers=0)).tolist() == [1]


def test_valid_labels_fit_rules_that_never_bump(noisy_exp):
    greedy = TreeExtractor(max_rules=8).fit(noisy_exp)
    valid = TreeExtractor(max_rules=8, labels="valid").fit(noisy_exp)
    assert valid.get_params()["labels"] == "valid" and len(valid.rules_) == 8
    assert to_json(valid.rules_) != to_json(greedy.rules_)
    with pytest.raises(ValueError, match="labels must be one of greedy, valid"):
        TreeExtractor(labels="best")


def test_visit_weights_count_the_rollouts_own_visits(exp):
    from dataclasses import replace

    from extractors.base import importance
    from extractors.tree import state_weights

    visits = np.bincount(exp.transitions.state, minlength=len(exp.states))
    assert visits.sum() == len(exp.transitions.state) and visits.max() > 1
    assert np.array_equal(state_weights(exp, "visits"), visits)
    gap = importance(exp.q_values)
    assert np.allclose(state_weights(exp, "gap-visits"), visits * gap)
    assert np.array_equal(state_weights(exp, "count"), np.ones(len(exp.states)))
    # Without recorded steps there is nothing to count: every state weighs 1.
    assert np.array_equal(state_weights(replace(exp, transitions=None), "visits"),
                          np.ones(len(exp.states)))
    # Weighing by visits fits as the visited states repeated would.
    est = TreeExtractor(weighting="visits", max_rules=6).fit(exp)
    again = TreeExtractor(max_rules=6)._tree().fit(
        one_hot(exp.symbolic), exp.actions, sample_weight=visits.astype(float))
    held = _fresh_states()
    assert (est.tree_.predict(one_hot(held.symbolic(CFG.max_battery)))
            == again.predict(one_hot(held.symbolic(CFG.max_battery)))).all()
