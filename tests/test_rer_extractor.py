"""The ``rer`` extractor end to end: experience in, an ordered RuleSet through the shared
validator and formats out; offline replay and the online rules of a two-level agent."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from agents import make_agent
from dzenv.config import EnvConfig
from extractors import Predicate, Rule, RuleSet, make_extractor
from extractors.experience import collect_experience
from extractors.formats import from_json, rule_text, to_json, to_readable
from extractors.rer import RERExtractor, order_rules
from extractors.rer_core import LearnedRule
from extractors.validator import RuleValidator, heldout_states

TINY = EnvConfig(size=3, n_obstacles=1, n_survivors=2, n_chargers=1, max_battery=8,
                 max_steps=30)
ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def trained():
    agent = make_agent("qtable", TINY, seed=0)
    agent.learn(2000)
    return agent, collect_experience(agent, TINY, n_episodes=30, seed=0)


def test_registered_with_the_spec_defaults():
    ex = make_extractor("rer")
    assert isinstance(ex, RERExtractor)
    p = ex.get_params()
    assert (p["t_pos"], p["gamma"], p["decay"], p["density"]) == (0.5, 0.99, 0.9, 0.01)
    # The spec's t_gen 4 / t_shrink 1 never generalise here; the defaults do (docs/rer.md).
    assert (p["t_gen"], p["t_shrink"], p["order"]) == (1.0, 0.0, "greedy")
    assert p["deletion"] == "paper" and p["mode"] == "auto" and p["max_rules"] is None
    with pytest.raises(ValueError, match="no parameter 'depth'"):
        make_extractor("rer", depth=3)


def test_bad_parameters_name_the_allowed_values(trained):
    _, exp = trained
    with pytest.raises(ValueError, match="mode must be one of auto, offline, online"):
        make_extractor("rer", mode="sideways").fit(exp)
    with pytest.raises(ValueError, match="deletion must be one of paper, library"):
        make_extractor("rer", deletion="never").fit(exp)
    with pytest.raises(ValueError, match="max_transitions"):
        make_extractor("rer", max_transitions=0).fit(exp)
    with pytest.raises(ValueError, match="online"):
        make_extractor("rer", mode="online").fit(exp)   # a plain qtable has no online rules


def test_offline_end_to_end_through_validator_and_formats(trained):
    agent, exp = trained
    ex = make_extractor("rer").fit(exp)
    rules = ex.rules_
    assert len(rules) > 0 and rules.meta["mode"] == "offline"
    assert rules.meta["n_transitions"] == len(exp.transitions.action)
    assert rules.rules[-1].is_default and rules.meta["n_learned_rules"] == len(rules) - 1
    for r in rules.body:
        assert not r.is_exact and set(r.stats) >= {"PM", "NM", "IG"}
        assert 0 <= r.confidence <= 1 and r.support >= 0
    by_ratio = make_extractor("rer", order="ratio").fit(exp).rules_
    ratios = [r.stats["ratio"] for r in by_ratio.body]
    assert ratios == sorted(ratios, reverse=True)            # Sun's decision-list order
    record = RuleValidator(TINY, n_heldout_episodes=10, n_policy_episodes=10).score(
        rules, agent, exp)
    assert record["n_rules"] == len(rules)
    assert not record["valid_pct"] < 0 and not record["valid_pct"] > 100   # NaN: no pairs
    back = from_json(to_json(rules))
    assert [(r.action, r.predicates, r.stats) for r in back.rules] == \
        [(r.action, r.predicates, r.stats) for r in rules.rules]
    line = to_readable(rules, header=False).splitlines()[0]
    assert ", PM " in line and ", IG " in line
    # Same experience, same rules; a cap replays fewer transitions.
    again = make_extractor("rer").fit(exp).rules_
    assert to_json(again) == to_json(rules)
    capped = make_extractor("rer", max_transitions=50).fit(exp).rules_
    assert capped.meta["n_transitions"] == 50


def test_random_agent_without_a_table(trained):
    agent = make_agent("random", TINY, seed=1)
    exp = collect_experience(agent, TINY, n_episodes=10, seed=1)
    rules = make_extractor("rer", min_ig=1.0).fit(exp).rules_
    assert all(r.stats["IG"] >= 1.0 for r in rules.body)


def test_readable_line_format():
    rule = Rule(2, predicates=(Predicate("up", ("charger", "empty")),
                               Predicate("survivor", ("left",))),
                stats={"PM": 12.34, "NM": 1.2, "IG": 2.714})
    assert rule_text(rule) == ("IF up in {empty, charger} AND survivor = left THEN Left "
                               "(support 0, confidence 0.00, PM 12.3, NM 1.2, IG 2.71)")
    everything = Rule(0, predicates=(), stats={"PM": 1.0, "NM": 0.0, "IG": 0.5})
    assert rule_text(everything).startswith("IF TRUE THEN Up")


def test_order_rules():
    full = (31, 31, 31, 31, 15, 63, 63, 15, 63, 63)
    a = LearnedRule(0, full, pm=1.0, nm=1.0, ig=0.5)          # ratio 0.5
    b = LearnedRule(1, full, pm=8.0, nm=0.0, ig=0.1)          # ratio 0.9
    c = LearnedRule(2, full, pm=0.0, nm=2.0, ig=2.0)          # ratio 0.25
    assert order_rules([a, b, c], "ratio") == [b, a, c]
    assert order_rules([a, b, c], "ig") == [c, a, b]
    with pytest.raises(ValueError, match="order"):
        order_rules([a], "alphabetical")


def test_online_rules_of_a_two_level_agent():
    agent = make_agent("two-level", TINY, seed=0, mode="weighted")
    agent.learn(300)
    assert len(agent.rer_rules_) > 0
    exp = collect_experience(agent, TINY, n_episodes=10, seed=0)
    # auto: the agent's rules; order "ratio" keeps the agent's own order
    online = make_extractor("rer", order="ratio").fit(exp).rules_
    assert online.meta["mode"] == "online"
    assert [r.predicates for r in online.body] == [r.predicates for r in agent.rer_rules_.rules]
    assert online.rules[-1].is_default
    offline = make_extractor("rer", mode="offline").fit(exp).rules_
    assert offline.meta["mode"] == "offline"
    # A rules document given in the experience wins (e.g. read back from a results folder).
    exp.extra["rer_rules"] = to_json(agent.rer_rules_)
    assert len(make_extractor("rer", mode="online").fit(exp).rules_) == len(agent.rer_rules_) + 1
    capped = make_extractor("rer", mode="online", max_rules=3, order="ratio").fit(exp).rules_
    assert [r.predicates for r in capped.body] == [r.predicates for r in online.body[:2]]
    assert len(capped) == min(3, len(online))
    ranked = make_extractor("rer", mode="online", order="confidence").fit(exp).rules_
    assert ranked.meta["order"] == "confidence"
    smoothed = [(r.confidence * r.support + 1) / (r.support + 2) for r in ranked.body]
    assert all(a >= b - 1e-9 for a, b in zip(smoothed, smoothed[1:], strict=False))
    assert len(ranked) == len(online)


def test_text_of_a_ruleset(trained):
    _, exp = trained
    rules = make_extractor("rer").fit(exp).rules_
    assert to_readable(rules).count("\n") == len(rules) + 1  # the header line
    assert "PM " in to_readable(rules).splitlines()[1]


@pytest.mark.skipif(not (ROOT / "benchmarks" / "run.py").is_file(),
                    reason="benchmarks/run.py not written yet")
def test_study_cli_with_rer(tmp_path):
    out = tmp_path / "study"
    done = subprocess.run([sys.executable, "-m", "benchmarks.run", "--agent", "qtable",
                           "--extractor", "rer", "--preset", "tiny", "--out", str(out),
                           "--quiet"], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    cell = out / "cells/tiny/qtable/rer/seed0"
    metrics = json.loads((cell / "metrics.json").read_text())
    assert metrics["status"] == "ok" and metrics["n_rules"] >= 0
    assert "valid_pct" in metrics and "fidelity" in metrics
    rules = from_json((cell / "rules.json").read_text())
    assert rules.meta["extractor"] == "rer"


def test_rules_always_decide_and_max_rules_counts_the_default(trained):
    agent, exp = trained
    full = make_extractor("rer", mode="offline").fit(exp).rules_
    assert len(full.body) >= 4
    held = heldout_states(agent, TINY, n_episodes=10, seed=5)
    assert (full.predict(held) >= 0).all()
    for m in (1, 2, 4):
        rs = make_extractor("rer", mode="offline", max_rules=m).fit(exp).rules_
        assert len(rs) == m and rs.rules[-1].is_default
        assert [r.predicates for r in rs.body] == [r.predicates for r in full.body[:m - 1]]
        assert (rs.predict(held) >= 0).all()
        # The default is the agent's most frequent greedy action where the kept rules are silent.
        body = RuleSet(rs.body, rs.n_rows, rs.n_cols, rs.max_battery)
        free = body.predict(exp.states) == -1 if m > 1 else np.ones(len(exp.states), bool)
        counts = np.bincount(exp.actions[free], minlength=4)
        assert rs.default.action == int(np.argmax(counts))
        assert rs.default.support == int(free.sum())
    huge = make_extractor("rer", mode="offline", max_rules=10**6).fit(exp).rules_
    assert to_json(huge) != "" and len(huge) == len(full)


@pytest.mark.parametrize("bad", [0, -1, 1.5, False, "all"])
def test_bad_max_rules(bad):
    with pytest.raises(ValueError, match="max_rules must be an integer >= 1 or null"):
        make_extractor("rer", max_rules=bad)


def test_confidence_order(trained):
    _, exp = trained
    rs = make_extractor("rer", mode="offline", order="confidence").fit(exp).rules_
    keys = [((r.confidence * r.support + 1) / (r.support + 2), r.support) for r in rs.body]
    assert all(a[0] >= b[0] - 1e-9 for a, b in zip(keys, keys[1:], strict=False))
    assert rs.meta["order"] == "confidence" and rs.rules[-1].is_default
    with pytest.raises(ValueError, match="needs the rules' support"):
        order_rules(list(make_extractor("rer").fit(exp).store_.rules()), "confidence")


def test_greedy_order_picks_the_best_margin_first(trained):
    _, exp = trained
    rs = make_extractor("rer", mode="offline").fit(exp).rules_      # greedy by default
    assert rs.meta["order"] == "greedy"
    f, acts = exp.symbolic, exp.actions

    def margin(rule, free):
        fires = np.ones(len(f), dtype=bool)
        for p in rule.predicates:
            fires &= p.mask(f)
        fires &= free
        right = int((fires & (acts == rule.action)).sum())
        return right - (int(fires.sum()) - right), fires

    free = np.ones(len(f), dtype=bool)
    for k in range(3):
        best = max(margin(r, free)[0] for r in rs.body[k:])
        got, fires = margin(rs.body[k], free)
        if best <= 0:
            break
        assert got == best
        free &= ~fires


@pytest.mark.parametrize("argv", [["--max-rules", "x"], ["--order", "alphabetical"],
                                  ["--t-gen", "0.5", "--t-shrink", "1", "--extract-if", "all"],
                                  ["--extract-if", "all"], ["--episodes", "0"]])
def test_generalisation_benchmark_rejects_bad_values(argv, capsys):
    from benchmarks.scripts.rer_generalisation import main

    assert main(argv) == 2                       # before anything trains
    assert capsys.readouterr().err.strip()
