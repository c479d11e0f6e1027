"""Why and why not: the deciding rule, and the smallest feature change to another action."""

import numpy as np
import pytest

from agents.base import Agent
from benchmarks.why import main as why_main
from dzenv.batch import StateBatch
from dzenv.config import EnvConfig
from extractors.experience import collect_experience
from extractors.formats import write_rules_json
from extractors.ruleset import Predicate, Rule, RuleSet
from extractors.tree import TreeExtractor
from extractors.why import WhyError, decide, why_not


class BeaconAgent(Agent):
    """Towards the nearest survivor's beacon (Manhattan direction); down when none is left."""

    name = "beacon-why-test"

    def learn(self, budget, progress=False):
        raise NotImplementedError

    def action_values(self, states):
        s = states.symbolic(self.env_config.max_battery)[:, 5]
        q = np.zeros((len(states), 4))
        q[np.arange(len(states)), np.where(s >= 2, s - 2, 1)] = 1.0
        return q


# The nearest survivor is down (Manhattan), the battery full.
MAP = "A . X .\n. . . .\nX S C .\n. . . ."


def _rules():
    return RuleSet([
        Rule(0, predicates=(Predicate("survivor", ("up",)),)),
        Rule(1, predicates=(Predicate("battery", ("critical",)),)),
        Rule(3, predicates=(Predicate("survivor", ("left",)), Predicate("battery", ("low",)))),
        Rule(2, predicates=(), stats={"default": True}),
    ], 4, 4, 20)


def test_the_deciding_rule_and_one_change_per_action():
    states = StateBatch.from_maps([MAP], 20)
    rules = _rules()
    d = decide(rules, states)
    assert (d.rule, d.action) == (3, 2) and d.features["survivor"] == "down"
    got = {w.action: w for w in why_not(rules, states)}
    assert set(got) == {0, 1, 3}
    assert got[0].changes == (("survivor", "down", "up"),) and got[0].rule == 0
    assert got[1].changes == (("battery", "high", "critical"),) and got[1].rule == 1
    # Right needs two features changed; with one allowed there is no answer.
    assert got[3].changes == (("survivor", "down", "left"), ("battery", "high", "low"))
    assert why_not(rules, states, action=3, max_changes=1)[0].changes is None


def test_every_answer_is_checked_against_the_rules():
    cfg = EnvConfig()
    exp = collect_experience(BeaconAgent(cfg), cfg, n_episodes=10, seed=0)
    rules = TreeExtractor(vocabulary="perception", max_rules=12).fit(exp).rules_
    vocab = rules.vocab
    states = exp.states[np.arange(0, len(exp.states), 37)]
    rows = rules.features(states)
    answered = 0
    for i in range(len(states)):
        now = decide(rules, states, i).action
        for w in why_not(rules, states, i):
            assert w.action != now
            if w.changes is None:
                continue
            answered += 1
            new = rows[i].copy()
            for name, old, value in w.changes:
                f = vocab.features[vocab.index(name)]
                assert f.values[rows[i][vocab.index(name)]] == old
                new[vocab.index(name)] = f.values.index(value)
            decided = rules.which_rule_of_rows(new)[0]
            assert decided == w.rule and rules.rules[decided].action == w.action
            # Smallest: with one change fewer, no answer exists.
            if len(w.changes) > 1:
                fewer = why_not(rules, states, i, action=w.action,
                                max_changes=len(w.changes) - 1)
                assert fewer[0].changes is None
    assert answered > 0


def test_exact_rules_and_bad_actions_are_refused():
    states = StateBatch.from_maps([MAP], 20)
    exact = RuleSet([Rule(0, states=states.keys(1))], 4, 4, 20)
    with pytest.raises(WhyError, match="exact-state rules"):
        why_not(exact, states)
    with pytest.raises(WhyError, match="action must be 0..3"):
        why_not(_rules(), states, action=7)


def test_cli_answers_and_refuses_bad_input_with_one_line(tmp_path, capsys):
    path = write_rules_json(_rules(), tmp_path / "rules.json")
    assert why_main([str(path), "--map", MAP.replace("\n", "|"), "--battery", "20"]) == 0
    out = capsys.readouterr().out
    assert "rule 4 of 4 decides: IF TRUE THEN Left" in out
    assert "why not Up? if survivor were up (not down), rule 1 would choose it" in out
    assert why_main([str(path), "--map", "A .|. S", "--battery", "20"]) == 2
    assert capsys.readouterr().err.strip() == "error: --map is 2x2, the rules are for 4x4 grids"
    assert why_main([str(path), "--map", MAP.replace("\n", "|"), "--battery", "30"]) == 2
    assert "--battery must be 0..20" in capsys.readouterr().err
