"""The planner and its bounds: exact against the oracle on small layouts, valid and
deterministic episodes, checked parameters."""

import numpy as np
import pytest

from agents.base import make_agent
from agents.planner import PlannerAgent, rescue_bounds
from dzenv.batch import StateBatch
from dzenv.config import EnvConfig
from dzenv.env import DisasterZoneEnv
from dzenv.evaluate import eval_seed, evaluate_agent
from dzenv.layout import parse_map
from dzenv.world import OBSTACLE, SURVIVOR
from dzenv.worlds import aligned

SMALL = EnvConfig(size=5, n_obstacles=5, n_survivors=4, n_chargers=2, max_battery=8,
                  max_steps=30, **aligned(8))


def random_states(cfg, n, seed):
    """Layouts of ``cfg`` with some survivors already rescued, the agent on a random free cell
    with a random battery and a random number of steps taken."""
    rng = np.random.default_rng(seed)
    env = DisasterZoneEnv(**cfg.kwargs())
    grids, rows, cols, batteries, steps = [], [], [], [], []
    for i in range(n):
        env.reset(seed=eval_seed(seed, i))
        grid = env.get_state().grid.copy()
        survivors = np.argwhere(grid == SURVIVOR)
        for r, c in survivors[1:][rng.random(len(survivors) - 1) < 0.3]:
            grid[r, c] = 0
        free = np.argwhere((grid != OBSTACLE) & (grid != SURVIVOR))
        r, c = free[rng.integers(len(free))]
        grids.append(grid)
        rows.append(r)
        cols.append(c)
        batteries.append(int(rng.integers(1, cfg.max_battery + 1)))
        steps.append(int(rng.integers(0, cfg.max_steps)))
    return StateBatch(np.array(grids), rows, cols, batteries, steps)


@pytest.mark.parametrize("cfg", [SMALL, SMALL.replace(rules="thesis", max_battery=6,
                                                      max_steps=20)],
                         ids=["v1", "thesis-rules"])
def test_the_bounds_cover_the_oracle_and_the_planner_value_is_its_count(cfg):
    states = random_states(cfg, 40, seed=1)
    oracle = make_agent("oracle", cfg)
    best = [oracle.decode(v)[0] for v in oracle.value(states)]
    planner = PlannerAgent(cfg)
    for i, most in enumerate(best):
        b = rescue_bounds(cfg, states.grids[i], states.rows[i], states.cols[i],
                          states.batteries[i], states.steps[i], planner=planner)
        assert b["survivors"] >= b["reachable"] >= b["individual"] >= b["exact"] >= most
        # Deterministic moves: the planner's value is the exact maximum.
        assert b["exact"] == most
    assert planner.value(states)[:, 0].tolist() == best


def test_the_bound_covers_the_oracle_under_slip():
    cfg = SMALL.replace(slip=0.2)
    states = random_states(cfg, 20, seed=2)
    expected = make_agent("oracle", cfg).outcome(states)[:, 0]
    assert (PlannerAgent(cfg).value(states)[:, 0] >= expected - 1e-9).all()


def test_the_planner_rescues_what_the_oracle_rescues():
    for cfg in (SMALL, EnvConfig()):
        planner = evaluate_agent(PlannerAgent(cfg, seed=0), cfg, n_episodes=40, seed=3)
        oracle = evaluate_agent(make_agent("oracle", cfg), cfg, n_episodes=40, seed=3)
        assert planner["rescue_rate"] == oracle["rescue_rate"]


def test_a_walled_off_survivor_is_out_of_every_bound():
    grid, (r, c) = parse_map("A . . X S\n. C . X X\n. . S . .\n. . . . .\n. . . . S")
    cfg = EnvConfig(layout="A . . X S\n. C . X X\n. . S . .\n. . . . .\n. . . . S",
                    max_battery=8, max_steps=30)
    b = rescue_bounds(cfg, grid, r, c)
    assert b == {"reachable": 2, "individual": 2, "exact": 2, "survivors": 3}
    assert rescue_bounds(cfg, grid, r, c, exact=False)["exact"] is None
    # Four steps left: (2, 2) is reachable in time, (4, 4) is not.
    b = rescue_bounds(cfg, grid, r, c, steps=26)
    assert (b["individual"], b["exact"]) == (1, 1)
    # Battery 2 reaches neither survivor directly, but the charger at (1, 1) two moves off
    # (2 - 1 + 3 = 4 on it) and stepping off and back on it (+2 every two moves) reach both.
    # Battery 1 runs flat on the first move, next to no survivor.
    assert rescue_bounds(cfg, grid, r, c, battery=2)["exact"] == 2
    assert rescue_bounds(cfg, grid, r, c, battery=1)["exact"] == 0


def play(agent, cfg, seed):
    """One episode of ``agent``, checked step by step; returns its actions and rescues."""
    env = DisasterZoneEnv(**cfg.kwargs())
    _, info = env.reset(seed=seed)
    start, actions, done = info["survivors_left"], [], False
    while not done:
        s = env.get_state()
        batch = StateBatch(s.grid[None], [s.agent_pos[0]], [s.agent_pos[1]], [s.battery],
                           [s.steps])
        q = agent.action_values(batch)
        assert q.shape == (1, 4) and q.dtype == np.float64 and np.isfinite(q).all()
        action = int(agent.predict(batch)[0])
        assert action == int(np.argmax(q[0])) and 0 <= action <= 3
        actions.append(action)
        _, _, terminated, truncated, info = env.step(action)
        done = terminated or truncated
    assert len(actions) <= cfg.max_steps
    return actions, start - info["survivors_left"]


def test_the_planner_plays_valid_deterministic_episodes():
    cfg = EnvConfig(size=7, n_obstacles=9, n_survivors=5, n_chargers=2, max_battery=9,
                    max_steps=40, **aligned(9))
    a, b = PlannerAgent(cfg, seed=0), PlannerAgent(cfg, seed=0)
    for seed in range(4):
        first = play(a, cfg, seed)
        assert play(a, cfg, seed) == first  # again, on a warm cache
        assert play(b, cfg, seed) == first
        env = DisasterZoneEnv(**cfg.kwargs())
        env.reset(seed=seed)
        s = env.get_state()
        bound = rescue_bounds(cfg, s.grid, *s.agent_pos)["exact"]
        assert first[1] == bound  # the planner reaches its own bound
    curve = PlannerAgent(cfg, seed=5).learn(3)
    assert curve.equals(PlannerAgent(cfg, seed=5).learn(3))
    assert list(curve.columns) == ["episode", "return", "rescued", "steps", "battery_out"]


def test_action_values_do_not_depend_on_what_was_asked_before():
    states = random_states(SMALL, 30, seed=4)
    warm = PlannerAgent(SMALL)
    warm.action_values(random_states(SMALL, 30, seed=5))  # other layouts and survivor sets
    together = warm.action_values(states)
    one_by_one = np.array([PlannerAgent(SMALL).action_values(states[i])[0]
                           for i in range(len(states))])
    assert np.array_equal(together, one_by_one)
    # Unknown steps read as the start of an episode, unknown battery as full.
    unknown = StateBatch(states.grids, states.rows, states.cols, [-1] * len(states))
    fresh = StateBatch(states.grids, states.rows, states.cols,
                       [SMALL.max_battery] * len(states), [0] * len(states))
    assert np.array_equal(warm.action_values(unknown), warm.action_values(fresh))


def test_over_budget_the_planner_still_plays():
    cfg = EnvConfig(size=6, n_obstacles=4, n_survivors=6, n_chargers=2, max_battery=10,
                    max_steps=40)
    agent = PlannerAgent(cfg, max_survivors=3)
    assert agent.k_max == 3
    actions, rescued = play(agent, cfg, 0)
    assert rescued >= 1
    # Its value covers only some survivors: the bound falls back to the individual one.
    env = DisasterZoneEnv(**cfg.kwargs())
    env.reset(seed=0)
    s = env.get_state()
    b = rescue_bounds(cfg, s.grid, *s.agent_pos, planner=agent)
    assert b["exact"] == b["individual"]


def test_planner_parameters_are_checked():
    agent = PlannerAgent(SMALL)
    assert agent.get_params() == {"max_survivors": 12}
    assert repr(PlannerAgent(SMALL, max_survivors=5)) == "PlannerAgent(max_survivors=5)"
    for bad in (0, 17, 2.5, "4", True, None):
        with pytest.raises(ValueError, match="max_survivors"):
            PlannerAgent(SMALL, max_survivors=bad)
    with pytest.raises(ValueError, match="max_survivors"):
        agent.set_params(max_survivors=40)
    assert agent.max_survivors == 12
    with pytest.raises(ValueError, match="step limit"):
        PlannerAgent(SMALL.replace(max_steps=None))
    with pytest.raises(ValueError, match="budget"):
        agent.learn(-1)
    with pytest.raises(ValueError, match="steps"):
        agent.action_values(StateBatch(np.zeros((1, 5, 5), np.int8), [0], [0], [3], [99]))
    with pytest.raises(ValueError, match="grids"):
        agent.action_values(StateBatch(np.zeros((1, 4, 4), np.int8), [0], [0], [3]))
