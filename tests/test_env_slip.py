"""Slip (``EnvConfig.slip``): a move goes to one of the two perpendicular directions with
probability p, p/2 each; the oracle plans with the same outcome distribution and the validator
counts by it."""

import numpy as np
import pytest

from agents.base import make_agent
from dzenv.batch import StateBatch
from dzenv.config import EnvConfig
from dzenv.env import DisasterZoneEnv, DZState
from dzenv.episode import make_world
from dzenv.layout import parse_map
from dzenv.world import MAX_OUTCOMES, move_outcomes
from extractors.validator import OBSTACLE, STATIC, VALID, class_weights


def test_outcomes_are_the_action_and_its_two_perpendiculars():
    dirs, probs = np.zeros(MAX_OUTCOMES, np.int64), np.zeros(MAX_OUTCOMES)
    world = make_world(EnvConfig(slip=0.1))
    assert move_outcomes(world, 0, dirs, probs) == 3
    assert dirs.tolist() == [0, 2, 3] and probs == pytest.approx([0.9, 0.05, 0.05])
    assert move_outcomes(world, 2, dirs, probs) == 3 and dirs.tolist() == [2, 0, 1]
    assert move_outcomes(make_world(EnvConfig()), 1, dirs, probs) == 1 and probs[0] == 1.0


def test_the_env_slips_at_the_configured_rate():
    cfg = EnvConfig(layout=". . .\n. A .\n. . S", max_battery=10_000, max_steps=None,
                    slip=0.3)
    env = DisasterZoneEnv(**cfg.kwargs())
    env.reset(seed=0)
    grid, _ = parse_map(cfg.layout)
    moved = {(-1, 0): 0, (0, -1): 0, (0, 1): 0, (1, 0): 0}
    n = 20_000
    for _ in range(n):
        env.set_state(DZState(grid, (1, 1), 10_000, 0))
        _, _, _, _, info = env.step(0)  # Up
        r, c = info["agent_pos"]
        moved[(r - 1, c - 1)] += 1
    assert moved[(1, 0)] == 0  # never backwards
    # Binomial standard errors: about 0.003 for 0.7, 0.0025 for 0.15.
    assert moved[(-1, 0)] / n == pytest.approx(0.7, abs=0.015)
    assert moved[(0, -1)] / n == pytest.approx(0.15, abs=0.012)
    assert moved[(0, 1)] / n == pytest.approx(0.15, abs=0.012)


def test_oracle_values_match_a_monte_carlo_estimate_of_its_own_policy():
    cfg = EnvConfig(slip=0.2, max_steps=40)
    oracle = make_agent("oracle", cfg, objective="return")
    env = DisasterZoneEnv(**cfg.kwargs())
    z = []
    for layout in range(12):
        env.reset(seed=50_000 + layout)
        start = env.get_state()
        batch = StateBatch(start.grid[None], [start.agent_pos[0]], [start.agent_pos[1]],
                           [start.battery], [0])
        planned = float(oracle.value(batch)[0])
        returns = []
        for k in range(120):
            env.set_state(start)
            env.np_random = np.random.default_rng([layout, k])
            total, done = 0.0, False
            while not done:
                s = env.get_state()
                b = StateBatch(s.grid[None], [s.agent_pos[0]], [s.agent_pos[1]], [s.battery],
                               [s.steps])
                _, reward, te, tr, _ = env.step(int(oracle.predict(b)[0]))
                total += reward
                done = te or tr
            returns.append(total)
        se = np.std(returns, ddof=1) / np.sqrt(len(returns))
        z.append((np.mean(returns) - planned) / max(se, 1e-9))
    z = np.array(z)
    # Each z is about standard normal if the plan's values are the policy's expected returns.
    assert np.abs(z).max() < 4.0 and abs(z.mean()) < 1.5, z


def test_validity_counts_each_outcome_by_its_probability():
    # Up from the middle of the top-left 2x2 block below an obstacle: the intended move hits
    # it; slipping Left reaches the border (a bump: static), slipping Right is a valid move.
    cfg = EnvConfig(slip=0.2, max_battery=20)
    grid, _ = parse_map("X . . .\nA . . .\n. . S .\n. . . C")
    keys = StateBatch(grid[None], [1], [0], [20]).keys(1)
    w = class_weights(keys, np.array([0]), 4, 4, cfg)[0]
    assert w[OBSTACLE] == pytest.approx(0.8)
    assert w[STATIC] == pytest.approx(0.1) and w[VALID] == pytest.approx(0.1)
    w0 = class_weights(keys, np.array([0]), 4, 4, cfg.replace(slip=0.0))[0]
    assert w0[OBSTACLE] == 1.0 and w0.sum() == 1.0
