"""The compiled Q-learner: agreement with the plain-Python reference, determinism, accessors."""

import json

import numpy as np
import pandas as pd
import pytest

from agents import load_agent, make_agent
from agents.base import AgentFileError
from agents.oracle import OracleAgent
from agents.qtable import QTableAgent
from agents.qtable_reference import train_reference
from dzenv.batch import StateBatch
from dzenv.config import EnvConfig
from dzenv.env import DisasterZoneEnv
from dzenv.evaluate import evaluate_agent
from dzenv.features import feature_codes
from dzenv.wrappers import SymbolicObservation
from extractors.experience import collect_experience

SMALL_MAP = "A . S\n. X .\nS C ."


def assert_same_table(agent, q):
    d = agent.q_table_dict()
    assert set(d) == set(q)
    for k, v in q.items():
        np.testing.assert_allclose(d[k], v, rtol=0, atol=1e-9)


@pytest.mark.parametrize("rules", ["v1", "thesis"])
@pytest.mark.parametrize("faithful", [False, True])
def test_fast_and_reference_agree(rules, faithful):
    cfg = EnvConfig(rules=rules)
    agent = QTableAgent(cfg, seed=7, view="state", faithful=faithful, epsilon=0.3)
    curve = agent.learn(300)
    q, ref_curve = train_reference(cfg, 300, seed=7, faithful=faithful, epsilon=0.3)
    assert len(q) > 1000
    assert_same_table(agent, q)
    pd.testing.assert_frame_equal(curve, ref_curve, check_dtype=False)


SUBSET = ("up", "down", "left", "right", "here", "battery", "survivor_path", "charger_path")


@pytest.mark.parametrize("rules, key_features", [("v1", None), ("thesis", None),
                                                 ("v1", SUBSET)])
def test_fast_and_reference_agree_on_the_feature_view(rules, key_features):
    cfg = EnvConfig(rules=rules)
    rates = dict(alpha=0.3, gamma=0.95, epsilon=0.3, epsilon_decay=0.995, epsilon_min=0.05,
                 alpha_decay=0.99, alpha_min=0.02)
    agent = QTableAgent(cfg, seed=7, view="features", key_features=key_features, **rates)
    assert agent.key_view == "features" and not agent.is_faithful
    curve = agent.learn(300)
    q, ref_curve = train_reference(cfg, 300, seed=7, view="features", key_features=key_features,
                                   **rates)
    assert len(q) > (200 if key_features else 500)
    assert_same_table(agent, q)
    pd.testing.assert_frame_equal(curve, ref_curve, check_dtype=False)


@pytest.mark.parametrize("view, key_features", [("state", "auto"), ("features", SUBSET)])
@pytest.mark.parametrize("lam", [0.6, 1.0])
def test_fast_and_reference_agree_on_lambda_returns(view, key_features, lam):
    # A step limit of 30 truncates many episodes, so the bootstrap at truncation is checked.
    cfg = EnvConfig(max_steps=30)
    rates = dict(alpha=0.3, gamma=0.95, epsilon=0.3, epsilon_decay=0.995, epsilon_min=0.05,
                 alpha_decay=0.99, alpha_min=0.02)
    agent = QTableAgent(cfg, seed=3, view=view, key_features=key_features, lam=lam, **rates)
    curve = agent.learn(300)
    q, ref_curve = train_reference(cfg, 300, seed=3, view=view, key_features=key_features,
                                   lam=lam, **rates)
    assert curve["steps"].eq(30).any() and curve["steps"].lt(30).any()
    assert_same_table(agent, q)
    pd.testing.assert_frame_equal(curve, ref_curve, check_dtype=False)
    # A different learner: the one-step table from the same seed differs.
    one_step, _ = train_reference(cfg, 300, seed=3, view=view, key_features=key_features,
                                  **rates)
    assert any(not np.allclose(one_step.get(k, 0.0), v) for k, v in q.items())


def test_lambda_returns_need_a_step_limit():
    with pytest.raises(ValueError, match="lam 0.5 needs the unfaithful learner and a step limit"):
        QTableAgent(EnvConfig(max_steps=None), lam=0.5)


def test_lambda_returns_survive_the_table_growing_mid_episode():
    # The table starts at 16 rows, so it grows (and the loop returns to make room) mid-episode
    # many times; learning in one call or in two must give the same table.
    cfg = EnvConfig(max_steps=40)
    whole = QTableAgent(cfg, seed=5, view="state", lam=0.8)
    whole.learn(200)
    parts = QTableAgent(cfg, seed=5, view="state", lam=0.8)
    parts.learn(70)
    parts.learn(130)
    assert whole.n_states > 1000
    assert_same_table(parts, whole.q_table_dict())


@pytest.mark.parametrize("view", ["state", "features"])
def test_agree_on_fixed_layout_with_epsilon_decay(view):
    cfg = EnvConfig(layout=SMALL_MAP, max_battery=8, max_steps=20)
    rates = dict(alpha=0.1, gamma=0.99, epsilon=0.9, epsilon_decay=0.99, epsilon_min=0.05,
                 alpha_decay=0.995, alpha_min=0.05)
    agent = QTableAgent(cfg, seed=1, view=view, **rates)
    curve = agent.learn(400)
    q, ref = train_reference(cfg, 400, seed=1, view=view, **rates)
    assert_same_table(agent, q)
    pd.testing.assert_frame_equal(curve, ref, check_dtype=False)


def test_a_key_on_fewer_features_merges_the_states_that_differ_elsewhere():
    agent = QTableAgent(EnvConfig(), view="features", key_features=list(SUBSET))
    assert agent.key_features == SUBSET and agent.key_space == 360_000
    # Two feature rows that differ only in the Manhattan directions, which the key leaves out.
    rows = np.array([[0, 0, 4, 0, 0, 2, 3, 3, 3, 3], [0, 0, 4, 0, 0, 5, 4, 3, 3, 3]])
    assert len(set(feature_codes(rows, agent.radix).tolist())) == 1
    assert len(set(feature_codes(rows).tolist())) == 2
    # A state's row is the code of its kept features.
    states = StateBatch.from_maps(["A . S .\n. X . .\n. . . C\n. . . ."], [20])
    assert agent.state_keys(states)[0] == feature_codes(states.symbolic(20), agent.radix)[0]
    with pytest.raises(ValueError, match="key_features must be 'auto', 'perception', "
                                         "'concepts' or a list of distinct"):
        QTableAgent(EnvConfig(), key_features=["up", "up"])
    with pytest.raises(ValueError, match="key_features must be 'auto', 'perception', "
                                         "'concepts' or a list of distinct"):
        QTableAgent(EnvConfig(), key_features=["north"])
    # By default the key leaves out the Manhattan directions.
    assert QTableAgent(EnvConfig()).key_space == 360_000
    assert QTableAgent(EnvConfig(), key_features=None).key_space == 12_960_000
    with pytest.raises(ValueError, match="key_features chooses the feature view's key"):
        QTableAgent(EnvConfig(), view="state", key_features=["up"])


def test_same_seed_same_table_and_curve():
    cfg = EnvConfig()
    a, b, c = (QTableAgent(cfg, seed=s) for s in (3, 3, 4))
    ca, cb, cc = a.learn(500), b.learn(500), c.learn(500)
    pd.testing.assert_frame_equal(ca, cb)
    np.testing.assert_array_equal(a.table_keys(), b.table_keys())
    np.testing.assert_array_equal(a.table_q_values(), b.table_q_values())
    assert not ca.equals(cc)


def test_learning_in_parts_continues_the_same_run():
    cfg = EnvConfig()
    whole = QTableAgent(cfg, seed=2, epsilon_decay=0.99)
    parts = QTableAgent(cfg, seed=2, epsilon_decay=0.99)
    c = whole.learn(300)
    c2 = pd.concat([parts.learn(100), parts.learn(200)], ignore_index=True)
    pd.testing.assert_frame_equal(c, c2)
    assert whole.q_table_dict().keys() == parts.q_table_dict().keys()
    np.testing.assert_array_equal(whole.table_q_values(), parts.table_q_values())


def test_selection_keeps_the_best_checked_table_and_trains_the_same_run():
    """``select_every``: the checks play the table without touching the training's generator
    (the run is the unselected one), and the table kept earns the best check's return on the
    selection layouts (ties to the later), which no held-out layout is."""
    cfg = EnvConfig(max_steps=60)
    plain = QTableAgent(cfg, seed=1, view="features", epsilon_decay=0.99)
    picky = QTableAgent(cfg, seed=1, view="features", epsilon_decay=0.99, select_every=40,
                        select_episodes=20)
    pd.testing.assert_frame_equal(plain.learn(200), picky.learn(200))
    checks = picky.selection_
    assert [c["episodes"] for c in checks] == [40, 80, 120, 160, 200]
    kept = [c for c in checks if c["kept"]]
    assert len(kept) == 1
    best = max(c["mean_return"] for c in checks)
    assert kept[0]["mean_return"] == best
    assert all(c["mean_return"] < best for c in checks if c["episodes"] > kept[0]["episodes"])
    assert picky._selection_play()["mean_return"] == pytest.approx(best)
    if kept[0]["episodes"] < 200:  # an earlier table was kept: not the last one
        assert not np.array_equal(plain.table_q_values(), picky.table_q_values())


def test_progress_bar_chunks_give_the_same_run(monkeypatch):
    import agents.qtable as qt

    monkeypatch.setattr(qt, "_CHUNK", 37)
    cfg = EnvConfig()
    a, b = QTableAgent(cfg, seed=5), QTableAgent(cfg, seed=5)
    pd.testing.assert_frame_equal(a.learn(200), b.learn(200, progress=True))
    np.testing.assert_array_equal(a.table_q_values(), b.table_q_values())


def test_keys_hold_the_battery_only_outside_faithful_mode():
    v1 = QTableAgent(EnvConfig(), seed=0, view="state")
    thesis = QTableAgent(EnvConfig(rules="thesis"), seed=0)
    assert not v1.is_faithful and v1.n_battery == 21
    assert thesis.is_faithful and thesis.n_battery == 1
    assert QTableAgent(EnvConfig(rules="thesis"), faithful=False,
                       view="state").n_battery == 321
    for agent in (v1, thesis):
        agent.learn(50)
        states = agent.visited_states()
        assert len(states) == agent.n_states
        assert (states.batteries == -1).all() == agent.is_faithful
        # The table's own states read back their own rows.
        np.testing.assert_array_equal(agent.action_values(states), agent.table_q_values())


def test_set_q_table_and_lookups():
    agent = QTableAgent(EnvConfig(layout=SMALL_MAP, max_battery=5), seed=0, view="state")
    grid = np.array([[0, 0, 2], [0, 1, 0], [2, 3, 0]], dtype=np.int8)
    k1, k2 = agent.key_of(grid, 0, 0, 5), agent.key_of(grid, 0, 1, 4)
    agent.set_q_table([k1, k2], [[1, 2, 3, 4], [0, 0, -1, 0]])
    assert agent.n_states == 2
    np.testing.assert_array_equal(agent.q_values_of_keys([k2, k1, k1 + 1]),
                                  [[0, 0, -1, 0], [1, 2, 3, 4], [0, 0, 0, 0]])
    assert agent.q_table_dict()[k1].tolist() == [1, 2, 3, 4]
    assert agent.predict(agent.visited_states()).tolist() == [3, 0]
    with pytest.raises(ValueError, match="distinct"):
        agent.set_q_table([k1, k1], np.zeros((2, 4)))
    with pytest.raises(ValueError, match="keys must lie"):
        agent.set_q_table([-1], np.zeros((1, 4)))
    with pytest.raises(ValueError, match="shape"):
        agent.set_q_table([k1], np.zeros((1, 3)))


@pytest.mark.parametrize("params, match", [
    ({"faithful": "yes"}, "faithful"), ({"top_level": "both"}, "top_level"),
    ({"alpha": 0}, "alpha"), ({"epsilon": 1.5}, "epsilon"), ({"beta": 1}, "beta"),
    ({"view": "pixels"}, "view must be one of auto, state, features; got 'pixels'"),
    ({"view": "features", "faithful": True}, "view 'features'"),
    ({"zero_rows": True}, "zero_rows applies"), ({"zero_rows": 1}, "zero_rows must be"),
    ({"alpha_decay": 2.0}, "alpha_decay"),
    ({"lam": 1.5}, "lam"), ({"lam": 0.5, "faithful": True}, "lam 0.5 needs the unfaithful"),
    ({"select_every": -1}, "select_every"), ({"select_episodes": 0}, "select_episodes"),
    ({"select_episodes": 5001}, "select_episodes"),
])
def test_bad_parameters_name_the_value(params, match):
    with pytest.raises(ValueError, match=match):
        make_agent("qtable", EnvConfig(), **params)


def test_bad_budget_and_seed():
    with pytest.raises(ValueError, match="budget"):
        QTableAgent(EnvConfig()).learn(-1)
    with pytest.raises(ValueError, match="seed"):
        QTableAgent(EnvConfig(), seed=2_000_000_000).learn(1)


def test_qtable_reaches_the_oracle_return_on_a_small_layout():
    cfg = EnvConfig(layout=SMALL_MAP, max_battery=10, max_steps=30)
    best = OracleAgent(cfg).learn(1).iloc[0]
    agent = QTableAgent(cfg, seed=0, view="state")
    agent.learn(3000)
    m = evaluate_agent(agent, n_episodes=1)
    assert m["mean_return"] == best["return"] and m["rescue_rate"] == 1.0


def test_views_by_default():
    assert QTableAgent(EnvConfig()).key_view == "features"
    thesis = QTableAgent(EnvConfig(rules="thesis"))
    assert thesis.key_view == "state" and thesis.is_faithful
    assert thesis.rates["alpha"] == 0.1 and thesis.rates["epsilon_decay"] == 1.0
    on_features = QTableAgent(EnvConfig(rules="thesis"), view="features")
    assert not on_features.is_faithful
    assert QTableAgent(EnvConfig(), view="state", alpha=0.3).rates["alpha"] == 0.3


def test_feature_key_is_the_code_of_the_symbolic_view():
    cfg = EnvConfig()
    agent = QTableAgent(cfg, seed=0)
    env = SymbolicObservation(DisasterZoneEnv(**cfg.kwargs()))
    rng = np.random.default_rng(3)
    raws, codes = [], []
    for episode in range(5):
        obs, _ = env.reset(seed=episode)
        for _ in range(30):
            s = env.unwrapped.get_state()
            raws.append({"grid": s.grid, "agent": np.array(s.agent_pos),
                         "battery": np.array([s.battery])})
            codes.append(int(feature_codes(obs[None], agent.radix)[0]))
            assert agent.key_of(s.grid, *s.agent_pos, s.battery) == codes[-1]
            obs, _, term, trunc, _ = env.step(int(rng.integers(0, 4)))
            if term or trunc:
                break
    states = StateBatch.from_observations(raws)
    np.testing.assert_array_equal(agent.state_keys(states), codes)


def test_feature_view_is_deterministic_and_generalises_its_rows():
    cfg = EnvConfig()
    a, b = QTableAgent(cfg, seed=3), QTableAgent(cfg, seed=3)
    pd.testing.assert_frame_equal(a.learn(400), b.learn(400))
    np.testing.assert_array_equal(a.table_keys(), b.table_keys())
    np.testing.assert_array_equal(a.table_q_values(), b.table_q_values())
    assert a.visited_states() is None
    # Extractors roll out instead: every rolled-out state reads its code's row.
    exp = collect_experience(a, cfg, n_episodes=5, seed=0)
    assert len(exp.states) > 0 and exp.extra["n_table_states"] == 0
    rows = a.q_table_dict()
    keys = a.state_keys(exp.states)
    expect = np.array([rows.get(int(k), np.zeros(4)) for k in keys])
    np.testing.assert_array_equal(exp.q_values, expect)


def test_feature_table_save_load_and_views_kept_apart(tmp_path):
    cfg = EnvConfig()
    agent = QTableAgent(cfg, seed=1)
    agent.learn(200)
    agent.save(tmp_path / "f")
    with np.load(tmp_path / "f" / "q_table.npz", allow_pickle=False) as z:
        assert str(z["view"]) == "features"
    loaded = load_agent(tmp_path / "f")
    assert loaded.key_view == "features"
    np.testing.assert_array_equal(loaded.table_keys(), agent.table_keys())
    np.testing.assert_array_equal(loaded.table_q_values(), agent.table_q_values())
    states = StateBatch.from_observations(
        [DisasterZoneEnv(**cfg.kwargs()).reset(seed=i)[0] for i in range(20)])
    np.testing.assert_array_equal(loaded.action_values(states), agent.action_values(states))
    # A state table must not load as a feature table (nor the other way round).
    state = QTableAgent(cfg, seed=1, view="state")
    state.learn(20)
    state.save(tmp_path / "s")
    meta_path = tmp_path / "s" / "agent.json"
    meta = json.loads(meta_path.read_text())
    meta["params"]["view"] = "features"
    meta_path.write_text(json.dumps(meta))
    with pytest.raises(AgentFileError, match="view 'state'"):
        load_agent(tmp_path / "s")
    # Tables written before views existed hold state keys.
    with np.load(tmp_path / "f" / "q_table.npz") as z:
        old = {k: z[k] for k in ("keys", "values", "shape")}
    np.savez(tmp_path / "f" / "q_table.npz", **old)
    with pytest.raises(AgentFileError, match="view 'features'"):
        load_agent(tmp_path / "f")


def test_zero_rows_add_only_the_listings_zero_rows():
    cfg = EnvConfig(rules="thesis")
    plain = QTableAgent(cfg, seed=4)
    listing = QTableAgent(cfg, seed=4, zero_rows=True)
    pd.testing.assert_frame_equal(plain.learn(300), listing.learn(300))
    p, z = plain.q_table_dict(), listing.q_table_dict()
    assert set(p) < set(z)
    for k, v in z.items():
        np.testing.assert_array_equal(v, p.get(k, np.zeros(4)))
    assert not any(np.any(z[k]) for k in set(z) - set(p))


def test_feature_radix_spans_the_kept_features_only():
    from dzenv.features import FEATURE_SIZES, code_space, feature_radix

    assert code_space(feature_radix()) == int(np.prod(FEATURE_SIZES))
    radix = feature_radix(["battery", "up"])  # any order: codes follow FEATURES' order
    assert code_space(radix) == 4 * 5 and radix.tolist() == [1, 0, 0, 0, 0, 0, 0, 5, 0, 0]
    for bad, words in ((["x"], "got 'x'"), (["up", "up"], "got 'up'"), ([], "not be empty")):
        with pytest.raises(ValueError, match=words):
            feature_radix(bad)


def test_a_key_named_by_its_vocabulary_codes_that_vocabulary_s_features():
    from dzenv.vocabularies import vocabulary

    cfg = EnvConfig()
    agent = QTableAgent(cfg, key_features="perception")
    vocab = vocabulary("perception")
    assert agent.key_vocabulary == "perception" and agent.key_view == "features"
    assert agent.key_space == int(np.prod(vocab.sizes)) == 1_440_000
    exp = collect_experience(OracleAgent(cfg), cfg, n_episodes=3, seed=0)
    rows = vocab.compute(exp.states, cfg.max_battery, cfg.step_limit)
    keys = agent.state_keys(exp.states)
    # States alike in every perceived feature share a row, whatever their paths say.
    _, group = np.unique(rows, axis=0, return_inverse=True)
    assert len(np.unique(keys)) == group.max() + 1
    assert all(len(np.unique(keys[group.ravel() == g])) == 1 for g in range(group.max() + 1))
    with pytest.raises(ValueError, match="key_features must be 'auto', 'perception'"):
        QTableAgent(cfg, key_features="window")
