"""The generic tabular path against environments with known optimal policies."""

import gymnasium as gym
import numpy as np
import pytest

from agents.tabular import TabularQ


def value_iteration(env, gamma=0.99, tol=1e-10):
    """Optimal greedy policy from the model ``env.unwrapped.P``."""
    P = env.unwrapped.P
    n_s, n_a = len(P), len(P[0])
    trans = [[P[s][a] for a in range(n_a)] for s in range(n_s)]
    v = np.zeros(n_s)
    while True:
        q = np.array([[sum(p * (r + gamma * v[s2] * (not d)) for p, s2, r, d in trans[s][a])
                       for a in range(n_a)] for s in range(n_s)])
        if np.abs(q.max(1) - v).max() < tol:
            return q.argmax(1)
        v = q.max(1)


def mean_return(env_id, policy, n, **kwargs):
    env = gym.make(env_id, **kwargs)
    total = 0.0
    for i in range(n):
        obs, _ = env.reset(seed=10_000 + i)
        done = False
        while not done:
            obs, r, terminated, truncated, _ = env.step(int(policy(obs)))
            total += r
            done = terminated or truncated
    return total / n


def test_cliff_walking_learns_the_optimal_path():
    learner = TabularQ(gym.make("CliffWalking-v1", max_episode_steps=500), seed=0)
    learner.learn(300)
    assert mean_return("CliffWalking-v1", learner.predict, 1, max_episode_steps=500) == -13


# Gymnasium 1.2.2 (what RLlib's extra pins) has Taxi-v3 only; both have one optimal value.
TAXI = "Taxi-v4" if "Taxi-v4" in gym.registry else "Taxi-v3"


def test_taxi_close_to_value_iteration():
    env = gym.make(TAXI)
    optimal = value_iteration(env, tol=1e-6)
    best = mean_return(TAXI, lambda o: optimal[o], 200)
    assert best == pytest.approx(7.95, abs=0.5)
    learner = TabularQ(gym.make(TAXI), seed=0, alpha=0.5)
    learner.learn(2000)
    assert mean_return(TAXI, learner.predict, 200) >= best - 0.3


def test_non_discrete_spaces_are_refused():
    with pytest.raises(ValueError, match="Discrete observation"):
        TabularQ(gym.make("CartPole-v1"))


def test_same_seed_same_table():
    a, b = (TabularQ(gym.make("FrozenLake-v1"), seed=3) for _ in range(2))
    assert a.learn(200).equals(b.learn(200))
    assert a.greedy_policy().tolist() == b.greedy_policy().tolist()
