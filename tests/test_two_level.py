"""Sun's two-level agent: Q-learning below, RER rules on top (agents.two_level)."""

import numpy as np
import pandas as pd
import pytest

from agents import load_agent, make_agent
from agents.base import CURVE_COLUMNS
from agents.qtable import QTableAgent
from agents.two_level import TwoLevelAgent
from agents.two_level_reference import learn_reference
from dzenv.batch import StateBatch
from dzenv.config import EnvConfig
from dzenv.env import DisasterZoneEnv
from dzenv.episode import EP_BATTERY, EP_COL, EP_LEFT, EP_ROW, EP_STEPS, make_trace
from extractors.formats import to_json

# A fixed 3x3 map: survivors one and two steps away, an obstacle in the way of one of them.
LAYOUT = "A . S\n. X .\nS . C"
FIXED = EnvConfig(layout=LAYOUT, max_battery=8, max_steps=20)
TINY = EnvConfig(size=3, n_obstacles=1, n_survivors=2, n_chargers=1, max_battery=8,
                 max_steps=30)
SMALL = EnvConfig(size=4, n_obstacles=3, n_survivors=3, n_chargers=1, max_battery=15,
                  max_steps=60)
# Thresholds under which rules generalise (the spec's never do here): general rules, hidden
# predecessors, shrinks and merges in the store; p_rules high enough that the rules decide often.
GENERALISING = {"t_gen": 1.0, "t_shrink": 0.0, "p_rules": 0.5}
STORE_ARRAYS = ("masks", "action", "status", "parent", "last", "pm", "nm", "vpm", "vnm",
                "all_stats", "scale")


def two_level(cfg, seed=0, mode="stochastic", **tl):
    return make_agent("two-level", cfg, seed=seed, mode=mode, **tl)


def test_without_the_top_level_it_is_plain_qtable():
    plain = make_agent("qtable", TINY, seed=3)
    c1 = plain.learn(300)
    both = two_level(TINY, seed=3, p_rules=0.0)
    c2 = both.learn(300)
    assert np.array_equal(plain.table_keys(), both.table_keys())
    assert np.array_equal(plain.table_q_values(), both.table_q_values())
    pd.testing.assert_frame_equal(c1, c2, check_dtype=False)
    assert both.top_level_share_ == 0.0 and len(both.rer_rules_) > 0


@pytest.mark.parametrize("mode", ["stochastic", "weighted"])
def test_deterministic_and_learns_on_a_fixed_map(mode):
    runs = []
    for _ in range(2):
        agent = two_level(FIXED, seed=1, mode=mode)
        curve = agent.learn(400)
        runs.append((agent, curve))
    (a, ca), (b, cb) = runs
    pd.testing.assert_frame_equal(ca, cb)
    assert np.array_equal(a.table_q_values(), b.table_q_values())
    assert to_json(a.rer_rules_) == to_json(b.rer_rules_)
    assert list(ca.columns) == list(CURVE_COLUMNS) and len(ca) == 400
    assert ca["return"].iloc[-100:].mean() > ca["return"].iloc[:100].mean() + 5
    assert ca["rescued"].iloc[-100:].mean() > 1.5                 # of 2 survivors
    assert a.top_level_share_ > 0
    assert a.rer_rules_.meta["top_level"] == mode


def test_learning_continues_where_it_stopped():
    one = two_level(FIXED, seed=2)
    one.learn(100)
    curve = one.learn(50)
    assert curve["episode"].tolist() == list(range(100, 150))
    whole = two_level(FIXED, seed=2)
    whole.learn(100)
    whole.learn(50)
    assert np.array_equal(one.table_q_values(), whole.table_q_values())


def test_parameters_are_flat_and_checked_at_construction():
    with pytest.raises(ValueError, match="agent 'two-level' has no parameter 'speed'"):
        two_level(TINY, speed=1)
    with pytest.raises(ValueError, match=r"p_rules must be a number in \[0.0, 1.0\]"):
        two_level(TINY, p_rules=1.5)
    with pytest.raises(ValueError, match="temperature"):
        two_level(TINY, temperature=0)
    with pytest.raises(ValueError, match="t_shrink"):
        two_level(TINY, t_gen=1.0, t_shrink=2.0)
    with pytest.raises(ValueError, match="budget"):
        two_level(TINY).learn(-1)
    with pytest.raises(ValueError, match="lam 0.3: two-level learns by one-step"):
        two_level(TINY, lam=0.3)
    names = set(TwoLevelAgent.param_names())
    assert {"mode", "p_rules", "temperature", "w_bottom", "w_rules", "t_gen"} <= names
    # The bottom level's parameters are the plain table's, one discount for both levels.
    assert set(QTableAgent.param_names()) <= names and "two_level" not in names
    agent = two_level(TINY, gamma=0.9)
    agent.learn(1)
    assert agent.rer_.params.gamma == 0.9


def test_rules_survive_save_and_load(tmp_path):
    agent = two_level(FIXED, seed=0)
    agent.learn(50)
    agent.save(tmp_path / "a")
    loaded = load_agent(tmp_path / "a")
    assert type(loaded) is TwoLevelAgent and loaded.get_params() == agent.get_params()
    assert to_json(loaded.rer_rules_) == to_json(agent.rer_rules_)


def test_on_the_feature_key_without_rules_it_is_plain_feature_qtable():
    plain = make_agent("qtable", TINY, seed=5, view="features", epsilon_decay=0.99,
                       alpha_decay=0.995)
    c1 = plain.learn(200)
    both = make_agent("two-level", TINY, seed=5, view="features", epsilon_decay=0.99,
                      alpha_decay=0.995, p_rules=0.0)
    c2 = both.learn(200)
    assert both.key_view == "features" and both.visited_states() is None
    assert np.array_equal(plain.table_keys(), both.table_keys())
    assert np.array_equal(plain.table_q_values(), both.table_q_values())
    pd.testing.assert_frame_equal(c1, c2, check_dtype=False)


@pytest.mark.parametrize("mode", ["stochastic", "weighted"])
def test_runs_on_the_feature_key(mode):
    agent = make_agent("two-level", TINY, seed=0, view="features", mode=mode)
    curve = agent.learn(300)
    assert len(curve) == 300 and agent.top_level_share_ > 0 and len(agent.rer_rules_) > 0
    # The bottom level's rows are feature codes, which any state of the same features reads.
    assert agent.table_keys().max() < agent.key_space
    states = StateBatch.from_maps(["A . S\n. X .\nS . C", ". A S\n. X .\nS C ."], [8, 3])
    keys = [agent.key_of(states.grids[i], states.rows[i], states.cols[i], states.batteries[i])
            for i in range(2)]
    rows = agent.q_table_dict()
    np.testing.assert_array_equal(agent.action_values(states),
                                  [rows.get(k, np.zeros(4)) for k in keys])


def assert_same_learning(a, curve_a, b, curve_b):
    pd.testing.assert_frame_equal(curve_a, curve_b)
    assert np.array_equal(a.table_keys(), b.table_keys())
    assert np.array_equal(a.table_q_values(), b.table_q_values())
    assert to_json(a.rer_rules_) == to_json(b.rer_rules_)
    n = a.rer_.meta[0]
    assert n == b.rer_.meta[0] and a.rer_.n_rules == b.rer_.n_rules
    assert all(np.array_equal(getattr(a.rer_, f)[:n], getattr(b.rer_, f)[:n])
               for f in STORE_ARRAYS)
    assert a.top_level_share_ == b.top_level_share_
    assert (a._epsilon, a._alpha) == (b._epsilon, b._alpha)
    assert a.rng.bit_generator.state == b.rng.bit_generator.state
    assert a._top_rng.bit_generator.state == b._top_rng.bit_generator.state


@pytest.mark.parametrize("rules", ["v1", "thesis"])
@pytest.mark.parametrize("view", ["features", "state"])
@pytest.mark.parametrize("mode", ["stochastic", "weighted"])
@pytest.mark.parametrize("cfg, params", [(TINY, GENERALISING), (SMALL, {"p_rules": 0.5})],
                         ids=["tiny-generalising", "small"])
def test_the_compiled_loop_learns_what_the_reference_loop_learns(cfg, params, mode, view,
                                                                 rules):
    cfg = cfg.replace(rules=rules)
    compiled = make_agent("two-level", cfg, seed=4, mode=mode, view=view, **params)
    reference = make_agent("two-level", cfg, seed=4, mode=mode, view=view, **params)
    for budget in (150, 100):  # and it continues where it stopped
        curve = compiled.learn(budget)
        assert_same_learning(compiled, curve, reference, learn_reference(reference, budget))
    assert compiled.top_level_share_ > 0 and compiled.rer_.n_rules > 0
    if params is GENERALISING:
        masks = compiled.rer_.masks[compiled.rer_.status != 0]
        assert (masks & (masks - 1)).any()  # a rule allows several values of a feature


def test_without_the_top_level_zero_rows_are_plain_qtable_s():
    cfg = TINY.replace(rules="thesis")
    plain = make_agent("qtable", cfg, seed=2, zero_rows=True)
    plain.learn(200)
    both = two_level(cfg, seed=2, p_rules=0.0, zero_rows=True)
    both.learn(200)
    without = two_level(cfg, seed=2, p_rules=0.0)
    without.learn(200)
    assert both.is_faithful and both.n_states > without.n_states  # the rows the listing kept
    assert np.array_equal(plain.table_keys(), both.table_keys())
    assert np.array_equal(plain.table_q_values(), both.table_q_values())


@pytest.mark.parametrize("rules", ["v1", "thesis"])
def test_the_recorded_steps_replay_through_the_environment(rules):
    """The first episode of the compiled loop (rules acting) is the environment's episode of
    the agent's seed under the same actions."""
    cfg = SMALL.replace(rules=rules)
    agent = two_level(cfg, seed=7, **GENERALISING)
    trace = make_trace(500)
    curve = agent.learn(20, trace=trace)
    assert trace.count[0] == min(500, curve["steps"].sum())
    env = DisasterZoneEnv(**cfg.kwargs())
    env.reset(seed=7)
    for t in range(int(curve["steps"].iloc[0])):
        _, reward, term, trunc, info = env.step(int(trace.actions[t]))
        assert (reward, term, trunc, info["hit_obstacle"], info["rescued"]) == \
            (trace.rewards[t], *trace.flags[t])
        c = trace.counters[t]
        assert (c[EP_ROW], c[EP_COL], c[EP_BATTERY], c[EP_STEPS], c[EP_LEFT]) == \
            (*info["agent_pos"], info["battery"], info["steps"], info["survivors_left"])
    assert term or trunc
    assert trace.rewards[: curve["steps"].iloc[0]].sum() == pytest.approx(curve["return"].iloc[0])


def test_slipping_moves_draw_from_the_same_stream_in_both_loops():
    cfg = SMALL.replace(slip=0.2)
    compiled = two_level(cfg, seed=5, **GENERALISING)
    reference = two_level(cfg, seed=5, **GENERALISING)
    assert_same_learning(compiled, compiled.learn(200), reference, learn_reference(reference, 200))
