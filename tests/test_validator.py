"""The RuleValidator: the thesis's validity triple, fidelity and coverage, the flat record, the
stacked bar chart, and the ``benchmarks.validate`` command line."""

import math
import subprocess
import sys

import numpy as np
import pytest

from agents.base import Agent
from benchmarks.plots import plot_validity
from benchmarks.validate import main as validate_main
from dzenv.batch import StateBatch
from dzenv.config import EnvConfig
from dzenv.keys import pack_key, unpack_keys
from dzenv.layout import parse_map
from extractors.experience import collect_experience
from extractors.formats import parse_thesis_text
from extractors.ruleset import Predicate, Rule, RuleSet
from extractors.ruleset import with_default as with_default_rule
from extractors.tree import TreeExtractor
from extractors.validator import (
    OBSTACLE,
    RECORD_KEYS,
    STATIC,
    VALID,
    RuleValidator,
    agent_validity,
    classify_pairs,
    fidelity_coverage,
    importance,
    simulatability,
    validity,
    validity_of,
    validity_pairs,
)

# Five (rule, state) pairs with hand-checked outcomes on 3x3 grids:
#   rule 1 Right: S1 walks into X (obstacle), S2 rescues S (valid)
#   rule 2 Up:    S1 bumps the border (static), S3 moves up (valid)
#   rule 3 Down:  S3 walks into X (obstacle)
S1 = "A X .\n. S .\n. . C"
S2 = ". A S\n. . .\nX . C"
S3 = ". . .\nA . .\nX . ."
HAND_FILE = f"""IF

{S1}

{S2}

THEN Right

----

IF

{S1}

{S3}

THEN Up

----

IF

{S3}

THEN Down

----

"""


def test_hand_made_file_known_percentages_both_rule_sets():
    rs = parse_thesis_text(HAND_FILE)
    # v1: an obstacle hit leaves the agent in place; obstacle-first still counts it as a hit.
    # S1 and S2 have a survivor a walk reaches, S3 none: 3 of the 5 pairs, one of them valid.
    reach = {"valid_pct_reachable": pytest.approx(100 / 3), "reachable_pairs_pct": 60.0}
    assert validity_of(rs, rules="v1") == {"valid_pct": 40.0, "obstacle_pct": 40.0,
                                           "static_pct": 20.0, "n_pairs": 5, **reach}
    # The thesis's listing checks "state changed" first: under v1 a bump is then static.
    assert validity_of(rs, rules="v1", order="thesis") == {
        "valid_pct": 40.0, "obstacle_pct": 0.0, "static_pct": 60.0, "n_pairs": 5, **reach}
    # Thesis rules: the agent walks onto the obstacle, so both orders agree.
    for order in ("obstacle-first", "thesis"):
        assert validity_of(rs, rules="thesis", order=order) == {
            "valid_pct": 40.0, "obstacle_pct": 40.0, "static_pct": 20.0, "n_pairs": 5, **reach}


def keys_of(*layouts):
    out = []
    for lay in layouts:
        grid, (r, c) = parse_map(lay)
        out.append(pack_key(grid, r, c, 0, 1))
    return np.array(out, dtype=np.int64)


@pytest.mark.parametrize("layout, action, v1, thesis_rules", [
    ("A S\n. .", 3, VALID, VALID),          # rescue
    ("A .\n. .", 1, VALID, VALID),          # plain move
    ("A X\n. .", 3, OBSTACLE, OBSTACLE),    # into an obstacle
    ("A .\n. .", 0, STATIC, STATIC),        # into the border
    (". .\n. A", 3, STATIC, STATIC),
])
def test_single_pairs(layout, action, v1, thesis_rules):
    keys = keys_of(layout)
    assert classify_pairs(keys, [action], 2, 2, 20, False)[0] == v1
    assert classify_pairs(keys, [action], 2, 2, 20, True)[0] == thesis_rules


def test_agent_on_a_charger_bumping_the_border_is_static():
    grid = np.array([[3, 0], [0, 2]], dtype=np.int8)
    key = np.array([pack_key(grid, 0, 0, 0, 1)])
    assert classify_pairs(key, [0], 2, 2, 20, False)[0] == STATIC


def test_orders_agree_under_thesis_rules_unless_the_agent_stands_on_an_obstacle():
    rng = np.random.default_rng(1)
    keys = rng.integers(0, 4**9 * 9, 20_000)
    grids, rows, cols, _ = unpack_keys(keys, 3, 3, 1)
    actions = rng.integers(0, 4, len(keys))
    on_obstacle = grids[np.arange(len(keys)), rows, cols] == 1
    a = classify_pairs(keys, actions, 3, 3, 20, True, "obstacle-first")
    b = classify_pairs(keys, actions, 3, 3, 20, True, "thesis")
    assert (a[~on_obstacle] == b[~on_obstacle]).all()
    # The one exception: standing on an obstacle (only under thesis rules) and bumping the
    # border "hits" the obstacle underfoot without moving; the listing calls that static.
    differ = a != b
    assert differ.any() and on_obstacle[differ].all()
    assert (a[differ] == OBSTACLE).all() and (b[differ] == STATIC).all()
    # Under v1 the orders differ exactly on the bumps.
    a1 = classify_pairs(keys, actions, 3, 3, 20, False, "obstacle-first")
    b1 = classify_pairs(keys, actions, 3, 3, 20, False, "thesis")
    assert ((a1 != b1) == ((a1 == OBSTACLE) & (b1 == STATIC))).all()
    assert not (b1 == OBSTACLE).any()


def batch_of(*layouts, battery=20):
    return StateBatch.from_maps(layouts, battery)


def test_predicate_rules_use_the_first_firing_rule_and_distinct_states():
    rs = RuleSet([Rule(3, predicates=(Predicate("right", ("obstacle",)),)),
                  Rule(0, predicates=(Predicate("up", ("wall",)),))], 2, 2, 20)
    states = batch_of("A X\n. .", "A X\n. .", "A .\n. .", ". .\nA .", battery=20)
    keys, actions, owners = validity_pairs(rs, states)
    # State 1 twice counts once; state 2 fires rule 1 (Up into the wall); state 3 no rule.
    assert sorted(zip(owners.tolist(), actions.tolist(), strict=True)) == [(0, 3), (1, 0)]
    cfg = EnvConfig(size=2, n_obstacles=0, n_survivors=1, n_chargers=0)
    got = validity(rs, cfg, states=states)
    assert {k: got[k] for k in ("valid_pct", "obstacle_pct", "static_pct", "n_pairs")} == \
        {"valid_pct": 0.0, "obstacle_pct": 50.0, "static_pct": 50.0, "n_pairs": 2}
    # Neither state has a survivor: no pair to measure validity-where-reachable on.
    assert got["reachable_pairs_pct"] == 0.0 and math.isnan(got["valid_pct_reachable"])
    with pytest.raises(ValueError, match="evaluation states"):
        validity(rs, cfg)
    with pytest.raises(ValueError, match="4x4"):
        validity(rs, EnvConfig())


def test_empty_ruleset_gives_nan_percentages():
    res = validity_of(RuleSet([], 2, 2, 20))
    assert res["n_pairs"] == 0 and math.isnan(res["valid_pct"])


def test_fidelity_and_coverage():
    rs = RuleSet([Rule(3, predicates=(Predicate("right", ("obstacle",)),))], 2, 2, 20)
    states = batch_of("A X\n. .", "A X\n. .", "A .\n. .", ". .\nA .")
    res = fidelity_coverage(rs, states, np.array([3, 1, 0, 0]))
    assert math.isnan(res.pop("fidelity_weighted"))  # no weights given
    assert res == {"fidelity": 0.5, "fidelity_all": 0.25, "coverage": 0.5}
    # Weighted: the agreeing state weighs 3, the disagreeing one 1 (states without a rule do
    # not count); a default rule decides the rest, but coverage counts the other rules only.
    weighted = fidelity_coverage(rs, states, np.array([3, 1, 0, 0]), np.array([3, 1, 5, 5]))
    assert weighted["fidelity_weighted"] == 0.75
    with_default = with_default_rule(rs, states, np.array([3, 1, 0, 0]))
    res = fidelity_coverage(with_default, states, np.array([3, 1, 0, 0]),
                            np.array([3, 1, 5, 5]))
    assert res["coverage"] == 0.5 and res["fidelity"] == 0.75 and res["fidelity_all"] == 0.75
    assert res["fidelity_weighted"] == (3 + 5 + 5) / 14


def test_importance_is_the_gap_between_best_and_worst_action():
    q = np.array([[1.0, 4.0, -2.0, 0.0], [2.0, 2.0, 2.0, 2.0]])
    assert importance(q).tolist() == [6.0, 0.0]
    # Logits shifted by a constant (what softmax ignores) give the same weights.
    assert importance(q + 7.5).tolist() == [6.0, 0.0]


class FeatureAgent(Agent):
    """Goes towards the nearest survivor; down when there is none to see: a function of the
    symbolic features, so a tree can match it exactly."""

    name = "feature-test"

    def learn(self, budget, progress=False):
        raise NotImplementedError

    def action_values(self, states):
        f = states.symbolic(self.env_config.max_battery)
        act = np.where(f[:, 5] >= 2, f[:, 5] - 2, 1)
        q = -np.ones((len(states), 4))
        q[np.arange(len(states)), act] = 0.0
        return q


def test_score_gives_one_flat_record():
    cfg = EnvConfig()
    agent = FeatureAgent(cfg)
    exp = collect_experience(agent, cfg, n_episodes=10, seed=0)
    rules = TreeExtractor(max_leaf_nodes=None).fit(exp).rules_
    val = RuleValidator(cfg, n_heldout_episodes=5, n_policy_episodes=8, seed=0)
    rec = val.score(rules, agent, exp, extraction_seconds=0.25)
    assert tuple(rec) == RECORD_KEYS
    assert all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in rec.values())
    assert rec["fidelity"] == rec["fidelity_all"] == rec["fidelity_weighted"] == 1.0
    assert rec["fidelity_ceiling"] == 1.0  # the agent is a function of the features
    heldout = val._agent_data(agent, need_eval=False)[0]
    assert rec["coverage"] == 1.0 - rules.decided_by_default(heldout).mean()
    assert rec["train_fidelity"] == 1.0
    assert rec["rules_fallback_pct"] == 0.0
    if rules.default is not None:  # the default rule decides where no leaf rule fires
        assert 0.0 <= rec["rules_default_pct"] <= 100.0
    assert 0.0 <= rec["agent_explore_rescue_rate"] <= 1.0
    # A tree that copies the agent plays as the agent does.
    assert rec["rules_mean_return"] == rec["agent_mean_return"]
    assert rec["rules_rescue_rate"] == rec["agent_rescue_rate"]
    assert rec["valid_pct"] + rec["obstacle_pct"] + rec["static_pct"] == pytest.approx(100)
    assert rec["n_rules"] == len(rules) and rec["text_lines"] == len(rules)
    assert rec["extraction_seconds"] == 0.25 and rec["heldout_states"] > 0
    # Deterministic, and no rules at all: nothing fires, the random fallback plays.
    assert val.score(rules, agent, exp, extraction_seconds=0.25) == rec
    empty = val.score(RuleSet([], 4, 4, 20), agent, policy=True)
    assert empty["coverage"] == 0.0 and empty["rules_fallback_pct"] == 100.0
    assert math.isnan(empty["fidelity"]) and math.isnan(empty["extraction_seconds"])
    quick = RuleValidator(cfg, n_heldout_episodes=5, fallback="agent").score(
        RuleSet([], 4, 4, 20), agent, policy=False)
    assert math.isnan(quick["rules_mean_return"]) and quick["coverage"] == 0.0


def test_record_carries_both_orders_and_the_largest_rule():
    cfg = EnvConfig(size=3, n_obstacles=1, n_survivors=1, n_chargers=1, rules="thesis")
    # The agent stands on an obstacle and bumps the top border: obstacle-first calls it an
    # obstacle violation, the listing's order static. The second state moves: valid.
    on_obstacle = np.array([[1, 0, 0], [0, 2, 0], [0, 0, 3]], dtype=np.int8)
    keys = [pack_key(on_obstacle, 0, 0, 0, 1), pack_key(parse_map(S3)[0], 1, 0, 0, 1)]
    big = Rule(0, states=np.array(sorted(keys)), support=2, confidence=1.0)
    small = Rule(3, states=np.array([pack_key(parse_map(S2)[0], 0, 1, 0, 1)]), support=1,
                 confidence=1.0)
    rules = RuleSet([big, small], 3, 3, 20)
    val = RuleValidator(cfg, n_heldout_episodes=2, order="thesis")
    rec = val.score(rules, FeatureAgent(cfg), policy=False)
    assert tuple(rec) == RECORD_KEYS
    thirds = (100 * 2 / 3, 0.0, 100 / 3)
    assert (rec["valid_pct"], rec["obstacle_pct"], rec["static_pct"]) == pytest.approx(thirds)
    assert (rec["valid_pct_thesis_order"], rec["obstacle_pct_thesis_order"],
            rec["static_pct_thesis_order"]) == pytest.approx(thirds)
    assert (rec["valid_pct_obstacle_first"], rec["obstacle_pct_obstacle_first"],
            rec["static_pct_obstacle_first"]) == pytest.approx((100 * 2 / 3, 100 / 3, 0.0))
    assert rec["largest_rule_share"] == pytest.approx(2 / 3)
    assert rec["largest_rule_action"] == 0.0
    default = RuleValidator(cfg, n_heldout_episodes=2).score(rules, FeatureAgent(cfg),
                                                              policy=False)
    assert default["obstacle_pct"] == default["obstacle_pct_obstacle_first"]


def test_the_agent_s_own_validity_is_checked_as_rules_are():
    cfg = EnvConfig()
    agent = FeatureAgent(cfg)
    val = RuleValidator(cfg, n_heldout_episodes=5, seed=0)
    states, actions, _ = val.heldout(agent)
    own = agent_validity(states, actions, cfg)
    # The same pairs as exact rules, one per action, holding the keys where the agent took it.
    keys = states.keys(1)
    pairs = np.unique(np.stack([keys, actions], axis=1), axis=0)
    exact = RuleSet([Rule(a, states=pairs[pairs[:, 1] == a, 0]) for a in range(4)
                     if (pairs[:, 1] == a).any()], 4, 4, 20)
    as_rules = validity(exact, cfg)
    assert own["n_pairs"] == as_rules["n_pairs"] == len(pairs)
    for key in ("valid_pct", "obstacle_pct", "static_pct", "valid_pct_reachable"):
        assert own[key] == pytest.approx(as_rules[key])
    # The agent heads for the nearest survivor through obstacles: it bumps, and the record
    # says so beside the rules' figures.
    assert own["valid_pct"] < 100.0
    rec = val.score(exact, agent, policy=False)
    assert rec["agent_valid_pct"] == own["valid_pct"]
    assert rec["agent_valid_pct_reachable"] == own["valid_pct_reachable"]
    # Walking into the obstacle below, alone: every pair an obstacle hit.
    one = StateBatch.from_maps(["A . .\nX S .\n. . C"], 20)
    hit = agent_validity(one, np.array([1]), EnvConfig(size=3, n_obstacles=1, n_survivors=1,
                                                       n_chargers=1))
    assert (hit["valid_pct"], hit["obstacle_pct"], hit["n_pairs"]) == (0.0, 100.0, 1)


def test_validator_rejects_bad_options():
    with pytest.raises(ValueError, match="fallback must be one of random, agent"):
        RuleValidator(EnvConfig(), fallback="oracle")
    with pytest.raises(ValueError, match="order"):
        RuleValidator(EnvConfig(), order="sideways")


def test_validator_declares_its_parameters():
    cfg = EnvConfig(max_steps=40)
    val = RuleValidator(cfg, 3, n_heldout_episodes=2)
    assert val.seed == 3 and "seed" not in val.get_params()  # context, not a parameter
    assert val.get_params() == {**RuleValidator.param_defaults(), "n_heldout_episodes": 2}
    assert repr(val) == "RuleValidator(n_heldout_episodes=2)"
    for bad, words in (({"n_policy_episodes": 0}, "n_policy_episodes must be an integer >= 1"),
                       ({"heldout_epsilon": 2.0}, r"heldout_epsilon must be a number in \[0.0"),
                       ({"max_episode_steps": 0}, "max_episode_steps must be an integer >= 1 or")):
        with pytest.raises(ValueError, match=words):
            RuleValidator(cfg, **bad)
    assert val.step_cap == 40
    agent = FeatureAgent(cfg)
    few = len(val._agent_data(agent, need_eval=False)[0])
    # New parameters: the cached held-out states go, and the new cap applies.
    val.set_params(n_heldout_episodes=6, max_episode_steps=5)
    assert val.step_cap == 5
    more = val._agent_data(agent, need_eval=False)[0]
    assert len(more) > 0 and len(more) <= 6 * 5 and len(more) != few


def test_plot_validity_writes_pngs(tmp_path):
    out = plot_validity((31.92, 11.38, 56.69), tmp_path / "one.png")
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    recs = [{"valid_pct": 40.0, "obstacle_pct": 40.0, "static_pct": 20.0},
            {"valid_pct": 90.0, "obstacle_pct": 5.0, "static_pct": 5.0}]
    plot_validity(recs, tmp_path / "two.png", labels=["kmeans", "tree"])
    assert sorted(p.name for p in tmp_path.iterdir()) == ["one.png", "two.png"]
    with pytest.raises(ValueError, match="labels"):
        plot_validity(recs, tmp_path / "x.png", labels=["a"])


# --- the command line -------------------------------------------------------------------------
def test_cli_prints_the_percentages_and_plots(tmp_path, capsys):
    path = tmp_path / "rules.txt"
    path.write_text(HAND_FILE)
    assert validate_main([str(path), "--rules", "thesis", "--plot", str(tmp_path / "p.png")]) == 0
    out = capsys.readouterr().out
    assert "valid: 40.00%" in out and "obstacle violations: 40.00%" in out
    assert "static violations: 20.00%" in out and (tmp_path / "p.png").exists()
    assert validate_main([str(path), "--order", "thesis"]) == 0
    assert "static violations: 60.00%" in capsys.readouterr().out


@pytest.mark.parametrize("content, fragment", [
    (None, "no such file"),
    ("IF\n\n. Q\nA .\n\nTHEN Up\n", "line 3: unknown symbol 'Q'"),
    ("IF\n\n. .\nA .\n\n", "no THEN"),
])
def test_cli_bad_input_exits_2_with_one_line(tmp_path, capsys, content, fragment):
    path = tmp_path / "rules.txt"
    if content is not None:
        path.write_text(content)
    assert validate_main([str(path)]) == 2
    err = capsys.readouterr().err
    assert fragment in err and err.count("\n") == 1 and "Traceback" not in err


def test_cli_module_help_and_exit_status(tmp_path):
    run = [sys.executable, "-m", "benchmarks.validate"]
    helped = subprocess.run(run + ["--help"], capture_output=True, text=True, check=False)
    assert helped.returncode == 0 and "--plot" in helped.stdout and "thesis" in helped.stdout
    bad = subprocess.run(run + [str(tmp_path / "missing.txt")], capture_output=True, text=True,
                         check=False)
    assert bad.returncode == 2 and bad.stderr.count("\n") == 1


def test_rules_alone_decide_and_the_default_share_is_counted():
    cfg = EnvConfig()
    agent = FeatureAgent(cfg)
    body = RuleSet([Rule(0, predicates=(Predicate("survivor", ("up",)),))], 4, 4, 20)
    states = collect_experience(agent, cfg, n_episodes=5, seed=0).states
    rs = with_default_rule(body, states, agent.predict(states))
    val = RuleValidator(cfg, n_heldout_episodes=5, n_policy_episodes=20, seed=0)
    alone = val.rule_policy(rs, agent)
    assert alone["fallback_pct"] == 0.0 and 0.0 < alone["default_pct"] < 100.0
    # Without its default the body leaves most decisions to uniform random play.
    assert val.rule_policy(body, agent)["fallback_pct"] > 0.0
    played, plain = val.body_policy(rs), val.rule_policy(body, agent)
    assert (played["rescue_rate"], played["mean_return"]) == (plain["rescue_rate"],
                                                              plain["mean_return"])


def test_simulatability_counts_what_a_reader_goes_through_to_the_deciding_rule():
    up_empty = Rule(0, predicates=(Predicate("up", ("empty",)),))
    wall_and_survivor = Rule(1, predicates=(Predicate("up", ("wall",)),
                                            Predicate("right", ("survivor",))))
    default = Rule(3, predicates=(), stats={"default": True})
    rules = RuleSet([up_empty, wall_and_survivor, default], 3, 3, 20)
    # S3: the first rule decides (1 rule, 1 condition read); S2: the second (2 rules, 3
    # conditions); S1 (an obstacle to the right): the default (3 rules, 3 conditions).
    states = batch_of(S3, S2, S1)
    assert list(rules.which_rule(states)) == [0, 1, 2]
    got = simulatability(rules, states)
    assert got["rules_read_mean"] == pytest.approx(2.0)
    assert got["conditions_read_mean"] == pytest.approx(7 / 3)
    assert got["conditions_per_rule"] == pytest.approx(1.0)
    # Without the default, S1 is decided by no rule: the reader has read both.
    body = RuleSet([up_empty, wall_and_survivor], 3, 3, 20)
    assert simulatability(body, states)["rules_read_mean"] == pytest.approx(5 / 3)
    assert all(math.isnan(v) for v in simulatability(RuleSet([], 3, 3, 20), states).values())


class ParityAgent(FeatureAgent):
    """Acts on the parity of its battery, which no symbolic feature says (they read the
    battery in four levels): rules over the symbolic vocabulary cannot copy it everywhere."""

    name = "parity-test"

    def action_values(self, states):
        q = super().action_values(states)
        odd = states.known_batteries(self.env_config.max_battery) % 2 == 1
        q[odd] = 0.0
        q[odd, 3] = 1.0
        return q


def test_the_fidelity_ceiling_is_each_feature_row_s_weighted_majority():
    from extractors.validator import in_sample_bound

    assert in_sample_bound(np.array([0, 0, 1]), np.array([1, 2, 3]),
                           np.array([1.0, 3.0, 2.0])) == pytest.approx(5 / 6)
    cfg = EnvConfig()
    agent = ParityAgent(cfg)
    exp = collect_experience(agent, cfg, n_episodes=10, seed=0)
    rules = TreeExtractor(max_leaf_nodes=8).fit(exp).rules_
    val = RuleValidator(cfg, n_heldout_episodes=5, seed=0)
    rec = val.score(rules, agent, exp, policy=False)
    states, actions, weights = val.heldout(agent)
    # Written out independently: the weight of each (feature row, action), the best per row.
    best = {}
    for row, a, w in zip(map(tuple, rules.features(states)), actions, weights, strict=True):
        best.setdefault(row, np.zeros(4))[a] += w
    expected = sum(v.max() for v in best.values()) / weights.sum()
    assert rec["fidelity_ceiling"] == pytest.approx(expected) and expected < 1.0
    # A rule set with a default decides every state: it cannot beat its language's ceiling.
    assert rules.default is not None
    assert rec["fidelity_weighted"] <= rec["fidelity_ceiling"] + 1e-12
