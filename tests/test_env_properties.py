"""Property-based tests: invariants of the step rules on random layouts and action sequences."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from dzenv.env import DisasterZoneEnv
from dzenv.world import CHARGER, OBSTACLE, SURVIVOR


@st.composite
def env_and_actions(draw):
    size = draw(st.integers(2, 6))
    cells = size * size
    n_survivors = draw(st.integers(1, max(1, cells // 4)))
    n_obstacles = draw(st.integers(0, cells - 1 - n_survivors))
    n_chargers = draw(st.integers(0, cells - 1 - n_survivors - n_obstacles))
    kwargs = dict(size=size, n_obstacles=n_obstacles, n_survivors=n_survivors,
                  n_chargers=n_chargers, max_battery=draw(st.integers(1, 15)),
                  max_steps=draw(st.integers(1, 40)), rules=draw(st.sampled_from(["v1", "thesis"])))
    seed = draw(st.integers(0, 2**32 - 1))
    actions = draw(st.lists(st.integers(0, 3), min_size=1, max_size=120))
    return kwargs, seed, actions


def masks(grid):
    return grid == OBSTACLE, grid == SURVIVOR, grid == CHARGER


@settings(max_examples=300, deadline=None)
@given(env_and_actions())
def test_step_invariants(case):
    kwargs, seed, actions = case
    env = DisasterZoneEnv(**kwargs)
    cfg = env.config
    obs, info = env.reset(seed=seed)
    obstacles, survivors, chargers = masks(obs["grid"])
    pos, steps = tuple(obs["agent"]), 0
    for a in actions:
        obs, reward, terminated, truncated, info = env.step(a)
        steps += 1
        grid, new_pos, battery = obs["grid"], tuple(int(v) for v in obs["agent"]), info["battery"]
        o, s, c = masks(grid)
        # obstacles and chargers never move
        assert np.array_equal(o, obstacles) and np.array_equal(c, chargers)
        # survivors only disappear, and only the one the agent just entered
        assert not (s & ~survivors).any()
        assert (survivors & ~s).sum() == int(info["rescued"])
        if info["rescued"]:
            assert survivors[new_pos] and not s[new_pos]
        survivors = s
        # info agrees with the observation and the grid
        assert info["survivors_left"] == int(s.sum())
        assert info["agent_pos"] == new_pos
        assert int(obs["battery"][0]) == battery
        assert env.observation_space.contains(obs)
        # one cell at most, in the chosen direction
        assert abs(new_pos[0] - pos[0]) + abs(new_pos[1] - pos[1]) <= 1
        if cfg.thesis:
            assert battery <= cfg.battery_cap
        else:
            assert battery <= cfg.max_battery
            assert grid[new_pos] != OBSTACLE
        # the reward is one of the three bases, less the low-battery penalty
        base = -3.0 if info["hit_obstacle"] else 4.0 if info["rescued"] else -2.0
        assert reward == base - (cfg.max_battery - battery)
        # the episode ends exactly when one of its conditions holds
        assert terminated == (info["survivors_left"] == 0 or battery <= 0)
        assert truncated == (steps >= cfg.max_steps)
        assert info["steps"] == steps
        pos = new_pos
        if terminated or truncated:
            obs, info = env.reset()
            obstacles, survivors, chargers = masks(obs["grid"])
            pos, steps = tuple(obs["agent"]), 0


@settings(max_examples=150, deadline=None)
@given(env_and_actions())
def test_battery_moves_by_the_rule(case):
    # Battery after a step: +3 (capped under v1) when the final cell is a charger, else -1.
    kwargs, seed, actions = case
    env = DisasterZoneEnv(**kwargs)
    cfg = env.config
    obs, _ = env.reset(seed=seed)
    battery = cfg.max_battery
    for a in actions:
        obs, _, terminated, truncated, info = env.step(a)
        on_charger = obs["grid"][tuple(obs["agent"])] == CHARGER
        if on_charger:
            expected = battery + 3 if cfg.thesis else min(battery + 3, cfg.max_battery)
        else:
            expected = battery - 1
        assert info["battery"] == expected
        battery = expected
        if terminated or truncated:
            break


@st.composite
def deadline_env_and_actions(draw):
    kwargs, seed, actions = draw(env_and_actions())
    low = draw(st.integers(1, 30))
    kwargs.update(deadline_min=low, deadline_max=draw(st.integers(low, 40)))
    return kwargs, seed, actions


@settings(max_examples=200, deadline=None)
@given(deadline_env_and_actions())
def test_deadline_invariants(case):
    """Every survivor waits exactly its countdown: it ticks down by one a step, the survivor is
    gone the step it reaches 0 (rescued on that step, or lost), and rescued + lost + left is
    always the survivors at the start."""
    kwargs, seed, actions = case
    env = DisasterZoneEnv(**kwargs)
    cfg = env.config
    obs, info = env.reset(seed=seed)
    start = info["survivors_left"]
    count = obs["countdown"]
    assert np.array_equal(count > 0, obs["grid"] == SURVIVOR)
    assert count[count > 0].min() >= cfg.deadline_min and count.max() <= cfg.deadline_max
    rescued, lost = 0, 0
    for a in actions:
        before = obs["grid"] == SURVIVOR
        obs, reward, terminated, truncated, info = env.step(a)
        now = obs["grid"] == SURVIVOR
        rescued += int(info["rescued"])
        gone = before & ~now
        # the survivors that went: the one rescued, and every one whose countdown ran out
        ran_out = before & (count == 1)
        if info["rescued"]:
            assert gone[info["agent_pos"]]
            ran_out[info["agent_pos"]] = True
        assert np.array_equal(gone, ran_out)
        lost += int(gone.sum()) - int(info["rescued"])
        # the ones still waiting ticked down by one
        assert np.array_equal(obs["countdown"][now], count[now] - 1)
        assert np.array_equal(obs["countdown"] > 0, now)
        assert info["survivors_lost"] == lost
        assert rescued + lost + info["survivors_left"] == start
        assert env.observation_space.contains(obs)
        count = obs["countdown"]
        if terminated or truncated:
            assert terminated == (info["survivors_left"] == 0 or info["battery"] <= 0)
            break
