"""RuleSet.which_rule: the first rule that fires, exact-state and predicate rules mixed."""

import numpy as np

import dzenv
from dzenv.batch import StateBatch
from dzenv.features import FEATURES
from extractors.ruleset import NO_RULE, Predicate, Rule, RuleSet


def _states(n_episodes=30):
    env = dzenv.make()
    rng = np.random.default_rng(0)
    obs = []
    for ep in range(n_episodes):
        o, _ = env.reset(seed=ep)
        done = False
        while not done:
            obs.append(o)
            o, _, term, trunc, _ = env.step(int(rng.integers(4)))
            done = term or trunc
    return StateBatch.from_observations(obs)


def _naive_first(rules, states):
    """The definition, rule by rule and state by state."""
    keys = states.keys(1)
    feats = states.symbolic(20)
    out = np.full(len(states), NO_RULE)
    for s in range(len(states)):
        for i, rule in enumerate(rules):
            if rule.fires(keys[s:s + 1], feats[s:s + 1])[0]:
                out[s] = i
                break
    return out


def test_first_firing_rule_matches_the_definition():
    states = _states()
    rng = np.random.default_rng(1)
    keys = states.keys(1)
    rules = []
    for i in range(40):
        if i % 3 == 0:
            rules.append(Rule(i % 4, states=rng.choice(keys, size=25)))
        else:
            preds = []
            for j in rng.choice(len(FEATURES), size=rng.integers(0, 4), replace=False):
                f = FEATURES[j]
                k = int(rng.integers(1, len(f.values)))
                preds.append(Predicate(f.name, tuple(rng.choice(f.values, size=k,
                                                                replace=False))))
            rules.append(Rule(i % 4, predicates=preds))
    rs = RuleSet(rules, 4, 4, 20)
    expected = _naive_first(rules, states)
    assert (rs.which_rule(states) == expected).all()
    assert (expected == NO_RULE).any() or (expected >= 0).all()
    actions = np.array([r.action for r in rules])
    got = rs.predict(states)
    assert (got[expected >= 0] == actions[expected[expected >= 0]]).all()
    assert (got[expected < 0] == NO_RULE).all()
    # Without the catch-all predicate rules some states find no rule at all.
    narrow = RuleSet([r for r in rules if r.is_exact], 4, 4, 20)
    assert (narrow.which_rule(states) == _naive_first(narrow.rules, states)).all()
    assert (narrow.which_rule(states) == NO_RULE).any()


def test_with_default_fits_the_uncovered_majority_and_always_decides():
    from extractors.formats import from_json, to_json, to_thesis_text
    from extractors.ruleset import with_default

    states = _states(5)
    feats = states.symbolic(20)
    up_wall = feats[:, 0] == FEATURES[0].values.index("wall")
    actions = np.where(up_wall, 1, 2)  # the agent: Down under a wall, else Left
    actions[np.flatnonzero(~up_wall)[:3]] = 3  # a little noise among the uncovered states
    body = RuleSet([Rule(1, predicates=(Predicate("up", ("wall",)),))], 4, 4, 20)
    rs = with_default(body, states, actions)
    assert len(rs) == 2 and rs.default is rs.rules[-1] and rs.body == body.rules
    assert rs.default.action == 2 and rs.default.support == int((~up_wall).sum())
    assert rs.default.confidence == float(((actions == 2) & ~up_wall).sum() / (~up_wall).sum())
    pred = rs.predict(states)
    assert (pred != NO_RULE).all() and (pred == np.where(up_wall, 1, 2)).all()
    assert (rs.decided_by_default(states) == ~up_wall).all()
    # Refitting replaces the default instead of stacking a second one.
    again = with_default(rs, states, np.full(len(states), 0))
    assert len(again) == 2 and again.default.action == 0
    # JSON keeps the default; the thesis text (exact states only) leaves it out.
    assert from_json(to_json(rs)).default.action == 2
    exact = with_default(RuleSet([Rule(3, states=states.keys(1)[:2])], 4, 4, 20), states,
                         actions)
    assert exact.exact_body and to_thesis_text(exact).count("THEN") == 1


def test_with_default_on_full_coverage_fits_all_states():
    from extractors.ruleset import with_default

    states = _states(2)
    rs = with_default(RuleSet([Rule(0, predicates=())], 4, 4, 20), states,
                      np.full(len(states), 3))
    # An unmarked always-firing rule is not a default: the fitted default sits behind it.
    assert rs.default.support == 0 and rs.default.action == 3
    assert rs.default.stats["fitted_on"] == "all"
    assert not rs.decided_by_default(states).any()
