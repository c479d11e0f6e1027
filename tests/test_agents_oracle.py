"""The oracle against an independent brute-force search over concrete environment states."""

import itertools

import numpy as np
import pytest

from agents.oracle import OracleAgent
from dzenv.batch import StateBatch
from dzenv.config import EnvConfig
from dzenv.world import DEFAULT_REWARDS, SURVIVOR, step_world


def brute_force(grid, pos, cfg):
    """Best (rescued, return) over all action sequences from a fresh episode, memoised on the
    concrete state."""
    max_battery, max_steps, thesis = cfg.max_battery, cfg.max_steps, cfg.thesis
    memo = {}

    def best(grid, r, c, b, steps):
        if steps == max_steps or b <= 0 or not (grid == SURVIVOR).any():
            return (0, 0.0)
        key = (grid.tobytes(), r, c, b, steps)
        if key not in memo:
            outcomes = []
            for a in range(4):
                g = grid.copy()
                r2, c2, b2, rew, _, resc = step_world(g, r, c, b, a, max_battery, thesis,
                                                      DEFAULT_REWARDS)
                n, ret = best(g, r2, c2, b2, steps + 1)
                outcomes.append((n + int(resc), ret + rew))
            memo[key] = max(outcomes)
        return memo[key]

    return best(grid, pos[0], pos[1], max_battery, 0)


def tiny_layouts():
    """Every 2x3 layout with 1 obstacle, 2 survivors, 1 charger and the agent."""
    for cells in itertools.permutations(range(6), 5):
        if cells[1] > cells[2]:  # survivors are interchangeable
            continue
        grid = np.zeros((2, 3), np.int8)
        for cell, code in zip(cells[:4], (1, 2, 2, 3), strict=True):
            grid[cell // 3, cell % 3] = code
        yield grid, (cells[4] // 3, cells[4] % 3)


@pytest.mark.parametrize("rules", ["v1", "thesis"])
def test_oracle_matches_brute_force_on_every_tiny_layout(rules):
    # The oracle plans for the grid it is given; the map only fixes the shape and limits.
    cfg = EnvConfig(layout="A . S\nX S C", max_battery=4, max_steps=6, rules=rules)
    oracle = OracleAgent(cfg)
    n = 0
    for grid, pos in tiny_layouts():
        expect = brute_force(grid, pos, cfg)
        got = oracle.best_value(grid, pos)
        assert got[0] == expect[0] and got[1] == pytest.approx(expect[1], abs=1e-9), (grid, pos)
        n += 1
    assert n == 360


@pytest.mark.parametrize("rules", ["v1", "thesis"])
def test_oracle_matches_brute_force_on_random_4x4_layouts(rules):
    cfg = EnvConfig(max_battery=6, max_steps=9, rules=rules)
    oracle = OracleAgent(cfg)
    rescued_any = 0
    for seed in range(8):
        env_grid, pos = _layout(cfg, seed)
        expect = brute_force(env_grid, pos, cfg)
        got = oracle.best_value(env_grid, pos)
        assert got[0] == expect[0] and got[1] == pytest.approx(expect[1], abs=1e-9)
        rescued_any += got[0]
    assert rescued_any > 0


def _layout(cfg, seed):
    from dzenv.env import DisasterZoneEnv

    env = DisasterZoneEnv(**cfg.kwargs())
    env.reset(seed=seed)
    s = env.get_state()
    return s.grid, s.agent_pos


def test_oracle_episodes_achieve_its_plan():
    cfg = EnvConfig()
    oracle = OracleAgent(cfg, seed=11)
    curve = oracle.learn(4)
    for i, row in curve.iterrows():
        grid, pos = _layout(cfg, 11 + i)
        rescued, ret = oracle.best_value(grid, pos)
        assert row["rescued"] == rescued and row["return"] == pytest.approx(ret)


def test_subset_of_survivors_reuses_the_cached_plan():
    cfg = EnvConfig(max_battery=10, max_steps=20)
    oracle = OracleAgent(cfg)
    grid, pos = _layout(cfg, 3)
    oracle.best_value(grid, pos)
    fewer = grid.copy()
    fewer[tuple(np.argwhere(grid == SURVIVOR)[0])] = 0
    batch = StateBatch(fewer[None], [pos[0]], [pos[1]], [7])
    q = oracle.action_values(batch, steps_left=12)
    assert sum(len(p) for p in oracle._cache.values()) == 1
    np.testing.assert_allclose(q, OracleAgent(cfg).action_values(batch, steps_left=12))


def test_action_values_rank_rescues_first():
    cfg = EnvConfig(layout="A S\n. C", max_battery=5, max_steps=5)
    oracle = OracleAgent(cfg)
    grid = np.array([[0, 2], [0, 3]], np.int8)
    q = oracle.action_values(StateBatch(grid[None], [0], [0], [5]))[0]
    assert q.argmax() == 3  # Right rescues the survivor at once
    assert q[3] > oracle.big > q.max() - oracle.big
    with pytest.raises(ValueError, match="steps_left"):
        oracle.action_values(StateBatch(grid[None], [0], [0], [5]), steps_left=6)
