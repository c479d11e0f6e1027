"""Stable-Baselines3 agents: a smoke run trains and acts; seeding is deterministic."""

import numpy as np
import pandas as pd
import pytest

from agents import load_agent, make_agent
from agents.base import CURVE_COLUMNS
from agents.sb3_vec import DisasterZoneVecEnv
from dzenv.batch import StateBatch
from dzenv.config import EnvConfig
from dzenv.env import DisasterZoneEnv
from dzenv.evaluate import evaluate_policy
from dzenv.wrappers import egocentric_states

CFG = EnvConfig(size=3, n_obstacles=1, n_survivors=2, n_chargers=1, max_battery=10,
                max_steps=30)


def states(n=10):
    env = DisasterZoneEnv(**CFG.kwargs())
    return StateBatch.from_observations([env.reset(seed=i)[0] for i in range(n)])


def test_dqn_smoke_trains_and_acts():
    agent = make_agent("dqn", CFG, seed=0, learning_starts=500)
    assert agent.budget_unit == "steps"
    curve = agent.learn(3000)
    assert list(curve.columns) == list(CURVE_COLUMNS) and len(curve) > 10
    assert curve["steps"].sum() <= 3000
    q = agent.action_values(states())
    assert q.shape == (10, 4) and q.dtype == np.float64 and np.isfinite(q).all()
    actions = agent.predict(states())
    assert ((actions >= 0) & (actions < 4)).all()
    np.testing.assert_array_equal(actions, q.argmax(1))


def test_dqn_same_seed_same_network():
    a, b = (make_agent("dqn", CFG, seed=4, learning_starts=100) for _ in range(2))
    ca, cb = a.learn(600), b.learn(600)
    assert ca.equals(cb)
    np.testing.assert_array_equal(a.action_values(states()), b.action_values(states()))


def test_ppo_action_values_are_logits():
    agent = make_agent("ppo", CFG, seed=0, n_steps=128, batch_size=64, n_epochs=1)
    agent.learn(256)
    logits = agent.action_values(states())
    probs = np.exp(logits) / np.exp(logits).sum(1, keepdims=True)
    assert np.allclose(probs.sum(1), 1) and logits.shape == (10, 4)


def test_bad_parameters():
    with pytest.raises(ValueError, match="net_arch"):
        make_agent("dqn", CFG, net_arch=[])
    with pytest.raises(ValueError, match="budget"):
        make_agent("dqn", CFG).learn(0)


def test_dqn_reward_scale_trains_on_scaled_rewards_but_records_the_env_rewards():
    # Before learning_starts the actions are seeded random draws: both runs act alike, and
    # the learning curve must show the environment's own returns whatever the scale.
    a, b = (make_agent("dqn", CFG, seed=2, learning_starts=10_000, reward_scale=s)
            for s in (0.1, 1.0))
    ca, cb = a.learn(400), b.learn(400)
    assert ca.equals(cb)
    rows = a.model.replay_buffer.pos  # one row per vector step of all the worlds
    assert rows == b.model.replay_buffer.pos > 0
    assert a.model.replay_buffer.rewards[:rows].sum() == pytest.approx(
        0.1 * b.model.replay_buffer.rewards[:rows].sum(), rel=1e-5)
    assert a.model.replay_buffer.rewards[:rows].sum() != 0
    with pytest.raises(ValueError, match="reward_scale"):
        make_agent("dqn", CFG, reward_scale=0)


def test_ppo_smoke_trains_on_the_vector_env_and_its_curve_has_the_env_returns():
    agent = make_agent("ppo", CFG, seed=0, n_steps=64, batch_size=128, n_epochs=1)
    assert isinstance(agent.model.get_env().venv, DisasterZoneVecEnv)
    curve = agent.learn(2048)
    assert list(curve.columns) == list(CURVE_COLUMNS) and len(curve) > 30
    assert (curve["episode"] == np.arange(len(curve))).all()
    # Unscaled returns: an episode of at most 30 steps on battery 10 loses at most 2+3+10 a step.
    assert curve["return"].min() >= -30 * 15 and curve["return"].max() > 0
    assert (curve["rescued"] <= 2).all() and (curve["steps"] <= 30).all()
    more = agent.learn(512)
    assert more["episode"].iloc[0] == len(curve)


def test_flat_view_still_trains():
    agent = make_agent("ppo", CFG, seed=0, view="flat", n_envs=2, n_steps=64, batch_size=64,
                       n_epochs=1)
    curve = agent.learn(256)
    assert len(curve) > 3
    assert agent.action_values(states()).shape == (10, 4)
    assert agent.model.observation_space.shape == (9 * 5 + 10 + 2,)


def test_action_values_read_the_training_view():
    agent = make_agent("dqn", CFG, seed=0, time_levels=2, learning_starts=100)
    agent.learn(300)
    batch = states()
    batch.steps[:] = np.arange(10)
    obs = egocentric_states(batch, 3, CFG.max_battery, CFG.max_steps, True, 2)
    np.testing.assert_array_equal(agent.observations(batch), obs)
    import torch
    with torch.no_grad():
        want = agent.model.q_net(torch.as_tensor(obs)).double().numpy()
    np.testing.assert_array_equal(agent.action_values(batch), want)


@pytest.mark.parametrize("name", ["dqn", "ppo"])
def test_save_load_round_trip_keeps_the_egocentric_view(tmp_path, name):
    small = {"dqn": {"learning_starts": 100}, "ppo": {"n_steps": 64, "batch_size": 64}}[name]
    agent = make_agent(name, CFG, seed=1, radius=2, time_levels=3, n_envs=4, **small)
    agent.learn(600)
    agent.save(tmp_path / name)
    back = load_agent(tmp_path / name)
    assert back.get_params() == agent.get_params() and back.view == "egocentric"
    batch = states()
    np.testing.assert_array_equal(back.action_values(batch), agent.action_values(batch))
    assert back.model.observation_space == agent.model.observation_space


@pytest.mark.parametrize("name", ["dqn", "ppo"])
def test_sampled_policy_is_seeded_and_differs_from_greedy(name):
    small = {"dqn": {"learning_starts": 100}, "ppo": {"n_steps": 64, "batch_size": 64}}[name]
    agent = make_agent(name, CFG, seed=0, **small)
    agent.learn(512)
    batch = states(200)
    a, b = (agent.sample_actions(batch, np.random.default_rng(3)) for _ in range(2))
    np.testing.assert_array_equal(a, b)
    assert a.dtype == np.int64 and ((a >= 0) & (a < 4)).all()
    greedy = agent.predict(batch)
    differ = (a != greedy).mean()
    assert 0 < differ < 1
    rng = np.random.default_rng(0)
    result = evaluate_policy(lambda s: agent.sample_actions(s, rng), CFG, 20, seed=0)
    assert 0 <= result["rescue_rate"] <= 1


def test_bad_view_parameters():
    with pytest.raises(ValueError, match="view"):
        make_agent("ppo", CFG, view="pixels")
    with pytest.raises(ValueError, match="n_envs"):
        make_agent("dqn", CFG, n_envs=0)
    with pytest.raises(ValueError, match="radius"):
        make_agent("dqn", CFG, radius=0)
    with pytest.raises(ValueError, match="reward_scale"):
        make_agent("ppo", CFG, reward_scale=-1)


def test_ppo_same_seed_same_network():
    a, b = (make_agent("ppo", CFG, seed=7, n_steps=32, batch_size=64) for _ in range(2))
    ca, cb = a.learn(512), b.learn(512)
    assert ca.equals(cb)
    np.testing.assert_array_equal(a.action_values(states()), b.action_values(states()))


@pytest.mark.parametrize("view", ["egocentric", "flat"])
def test_deep_agents_see_the_countdowns_where_survivors_have_deadlines(view):
    cfg = CFG.replace(deadline_min=3, deadline_max=12)
    agent = make_agent("ppo", cfg, seed=0, n_steps=32, batch_size=64, n_epochs=1, n_envs=2,
                       view=view)
    agent.learn(128)
    env = DisasterZoneEnv(**cfg.kwargs())
    batch = StateBatch.from_observations([env.reset(seed=i)[0] for i in range(6)])
    obs = agent.observations(batch)
    blind = agent.observations(StateBatch(batch.grids, batch.rows, batch.cols,
                                          batch.batteries, batch.steps))
    assert obs.shape == (6, agent.model.observation_space.shape[0])
    # the countdown block is where the two differ, and it holds countdown / deadline_max
    differ = np.flatnonzero((obs != blind).any(axis=0))
    assert differ.size and set(np.round(obs[:, differ].ravel() * 12).astype(int)) <= \
        set(range(0, 13))
    assert np.isfinite(agent.action_values(batch)).all()


def test_a_rescue_reward_of_its_own_trains_on_it_while_the_curve_reads_the_world_s():
    # Before learning_starts the actions are seeded random draws, so both runs play the same
    # episodes: the replay buffer holds each run's own training rewards, and the curves (in
    # the world's reward) are the same.
    a, b = (make_agent("dqn", CFG, seed=2, learning_starts=10_000, reward_scale=1.0,
                       rescue_reward=r) for r in (100.0, None))
    assert a.rescue_reward == 100.0 and a.get_params()["rescue_reward"] == 100.0
    assert a.model.get_env().venv.config.reward_rescue == 100.0
    assert b.model.get_env().venv.config.reward_rescue == CFG.reward_rescue
    ca, cb = a.learn(400), b.learn(400)
    assert ca.equals(cb) and cb["rescued"].sum() > 0
    rows = a.model.replay_buffer.pos
    gained = a.model.replay_buffer.rewards[:rows] - b.model.replay_buffer.rewards[:rows]
    assert set(np.round(np.unique(gained), 4)) == {0.0, 100.0 - CFG.reward_rescue}
    with pytest.raises(ValueError, match="rescue_reward must be a number in"):
        make_agent("ppo", CFG, rescue_reward="lots")


def test_world_returns_restate_an_episode_exactly():
    from agents.base import training_config, world_returns

    trained = training_config(CFG, 75.0)
    assert trained.reward_rescue == 75.0 and training_config(CFG, None) is CFG
    rng = np.random.default_rng(0)
    rescues = 0
    for seed in range(20):
        actions = rng.integers(0, 4, 30)
        out = []
        for cfg in (CFG, trained):
            env = DisasterZoneEnv(**cfg.kwargs())
            env.reset(seed=seed)
            total, rescued = 0.0, 0
            for a in actions:
                _, r, term, trunc, info = env.step(int(a))
                total += r
                rescued += int(info["rescued"])
                if term or trunc:
                    break
            out.append((total, rescued))
        (world_r, n), (train_r, n2) = out
        assert n == n2
        rescues += n
        curve = pd.DataFrame({"return": [train_r], "rescued": [n]})
        assert world_returns(curve, CFG, 75.0)["return"].iloc[0] == pytest.approx(world_r)
    assert rescues > 5  # random play rescues on this small world
