"""Decision lists grown from partial trees (``form="list"``): what a list can say that a tree
of as many leaves cannot, rules that decide as the grown list, and the tree kept where it
agrees at least as well."""

import numpy as np
import pytest
from sklearn.tree import DecisionTreeClassifier
from test_extractors_tree import NoisyAgent, _fresh_states

from dzenv.config import EnvConfig
from extractors.base import agreement
from extractors.experience import collect_experience
from extractors.formats import from_json, to_json, to_readable
from extractors.rulelist import best_list, grow
from extractors.tree import TreeExtractor, state_weights

CFG = EnvConfig()


def _two_conjunctions():
    """Four binary features A, B, C, D, one-hot; action 1 where A and B, else 2 where C, else
    0 ("IF A AND B THEN 1; IF C THEN 2; ELSE 0"). A tree needs five leaves for it: the states
    that fail A or B split on C again below each. The A-and-B states weigh four times as much,
    so a small tree isolates them first and the greedy first rule is theirs."""
    bits = np.array([[(i >> k) & 1 for k in range(4)] for i in range(16)])
    x = np.column_stack([bits, 1 - bits]).astype(float)
    both = (bits[:, 0] & bits[:, 1]) == 1
    y = np.where(both, 1, np.where(bits[:, 2] == 1, 2, 0)).astype(np.int64)
    return x, y, np.where(both, 4.0, 1.0)


def test_three_rules_say_what_three_leaves_cannot():
    x, y, w = _two_conjunctions()
    tree = DecisionTreeClassifier(max_leaf_nodes=3, random_state=0).fit(x, y, sample_weight=w)
    assert agreement(tree.predict(x), y, w) < 1.0
    g = grow(x, y, w, w, max_rules=3, leaves=4)
    assert len(g.steps) == 2 and g.score == 1.0
    assert (g.assigned == y).all() and set(g.rule_of) == {-1, 0, 1}


def test_states_that_weigh_nothing_are_left_to_the_default():
    """Where what is left weighs nothing (an agent indifferent there), growing stops instead of
    fitting a tree on zero weight, which scikit-learn refuses."""
    x, y, _ = _two_conjunctions()
    zero = np.zeros(len(y))
    g = grow(x, y, zero, zero, max_rules=8, leaves=4)
    assert g.steps == [] and (g.assigned == g.default).all()


def test_the_best_candidate_wins_and_every_one_is_reported():
    x, y, w = _two_conjunctions()
    best, candidates = best_list(x, y, w, w, max_rules=3, leaf_sizes=(2, 4))
    assert [c["leaves"] for c in candidates] == [2, 4]
    assert best.score == max(c["pick_agreement"] for c in candidates) == 1.0


@pytest.fixture(scope="module")
def noisy_exp():
    return collect_experience(NoisyAgent(CFG), CFG, n_episodes=20, seed=0)


@pytest.mark.parametrize("m", [1, 3, 8])
def test_a_list_s_rules_decide_as_the_grown_list(noisy_exp, m):
    ex = TreeExtractor(max_rules=m, form="list", weighting="gap", list_leaves=(4, 8)).fit(
        noisy_exp)
    rs, info = ex.rules_, ex.rules_.meta["list"]
    assert 1 <= len(rs) <= m and rs.rules[-1].is_default
    assert info["chosen"] in ("list", "tree") and len(info["candidates"]) == 2
    # Its agreement with the agent, weighed as the pick weighs, is the better candidate's.
    pick = state_weights(noisy_exp, "gap-visits")
    got = agreement(rs.predict(noisy_exp.states), np.asarray(noisy_exp.actions), pick)
    want = max([c["pick_agreement"] for c in info["candidates"]]
               + [info["tree_pick_agreement"]])
    assert got == pytest.approx(want)
    if info["chosen"] == "list":
        assert sum(r.support for r in rs.rules) == len(noisy_exp.states)
        assert [r.stats["list_step"] for r in rs.body] == list(range(len(rs.body)))
    held = _fresh_states()
    assert (rs.predict(held) >= 0).all()
    # Order is meaning in a list: JSON keeps it, and the readable text numbers the rules.
    back = from_json(to_json(rs))
    assert (back.predict(held) == rs.predict(held)).all()
    assert "IF TRUE THEN" in to_readable(rs)


def test_a_list_beats_the_tree_on_a_noisy_agent(noisy_exp):
    """On the noisy agent's states at 8 rules the grown list agrees more (by the pick
    weights) than CART's 8 leaves: the list is chosen, and is deterministic."""
    a = TreeExtractor(max_rules=8, form="list", weighting="gap").fit(noisy_exp).rules_
    b = TreeExtractor(max_rules=8, form="list", weighting="gap").fit(noisy_exp).rules_
    info = a.meta["list"]
    assert info["chosen"] == "list"
    assert max(c["pick_agreement"] for c in info["candidates"]) > info["tree_pick_agreement"]
    held = _fresh_states()
    assert (a.predict(held) == b.predict(held)).all() and to_json(a) == to_json(b)


def test_without_a_rule_budget_the_tree_stays(noisy_exp):
    ex = TreeExtractor(form="list", max_leaf_nodes=None).fit(noisy_exp)
    plain = TreeExtractor(max_leaf_nodes=None).fit(noisy_exp)
    assert ex.rules_.meta["list"]["chosen"] == "tree"
    held = _fresh_states()
    assert len(ex.rules_) == len(plain.rules_)
    assert (ex.rules_.predict(held) == plain.rules_.predict(held)).all()


def test_bad_list_settings_are_refused():
    with pytest.raises(ValueError, match="form must be one of tree, list"):
        TreeExtractor(form="lists")
    with pytest.raises(ValueError, match="list_leaves"):
        TreeExtractor(form="list", list_leaves=(1,))
    with pytest.raises(ValueError, match="VIPER"):
        TreeExtractor(form="list", viper=True)
