"""Stable-Baselines3 agents: a smoke run trains and acts; seeding is deterministic."""

import numpy as np
import pytest

from agents import make_agent
from agents.base import CURVE_COLUMNS
from dzenv.batch import StateBatch
from dzenv.config import EnvConfig
from dzenv.env import DisasterZoneEnv

CFG = EnvConfig(size=3, n_obstacles=1, n_survivors=2, n_chargers=1, max_battery=10,
                max_steps=30)


def states(n=10):
    env = DisasterZoneEnv(**CFG.kwargs())
    return StateBatch.from_observations([env.reset(seed=i)[0] for i in range(n)])


def test_dqn_smoke_trains_and_acts():
    agent = make_agent("dqn", CFG, seed=0)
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
    assert a.model.replay_buffer.rewards[:400].sum() == pytest.approx(
        0.1 * b.model.replay_buffer.rewards[:400].sum(), rel=1e-5)
    with pytest.raises(ValueError, match="reward_scale"):
        make_agent("dqn", CFG, reward_scale=0)
