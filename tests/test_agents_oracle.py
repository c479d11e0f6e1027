"""The oracle against an independent brute-force search over concrete environment states."""

import itertools

import numpy as np
import pytest

from agents.oracle import OracleAgent
from dzenv.batch import StateBatch
from dzenv.config import EnvConfig
from dzenv.env import DisasterZoneEnv
from dzenv.evaluate import eval_seed, evaluate_policy
from dzenv.world import SURVIVOR, step_world

# Rewards unlike the thesis's: all positive (so stopping early is not free), and fractional.
ODD_REWARDS = {"reward_move": 5.0, "reward_obstacle": 5.5, "reward_rescue": 1.0}
FRACTIONAL_REWARDS = {"reward_move": -0.25, "reward_obstacle": -7.5, "reward_rescue": 30.0}


def brute_force(grid, pos, cfg, objective="rescue", battery=None, steps_taken=0):
    """The best outcome over all action sequences, memoised on the concrete state:
    ``(rescued, sum of steps left at the rescues, return)`` compared as a tuple for the rescue
    objective, the return alone for the return objective."""
    max_battery, max_steps, thesis, rewards = (cfg.max_battery, cfg.max_steps, cfg.thesis,
                                               cfg.rewards)
    memo = {}

    def best(grid, r, c, b, steps):
        if steps == max_steps or b <= 0 or not (grid == SURVIVOR).any():
            return (0, 0, 0.0) if objective == "rescue" else 0.0
        key = (grid.tobytes(), r, c, b, steps)
        if key not in memo:
            outcomes = []
            for a in range(4):
                g = grid.copy()
                r2, c2, b2, rew, _, resc = step_world(g, r, c, b, a, max_battery, thesis,
                                                      rewards)
                after = best(g, r2, c2, b2, steps + 1)
                if objective == "rescue":
                    n, timing, ret = after
                    left = max_steps - steps
                    outcomes.append((n + int(resc), timing + left * int(resc), ret + rew))
                else:
                    outcomes.append(after + rew)
            memo[key] = max(outcomes)
        return memo[key]

    return best(grid, pos[0], pos[1], max_battery if battery is None else battery, steps_taken)


def oracle_outcome(oracle, grid, pos, battery, steps_taken):
    batch = StateBatch(grid[None], [pos[0]], [pos[1]], [battery], [steps_taken])
    value = float(oracle.value(batch)[0])
    return oracle.decode(value) if oracle.objective == "rescue" else value


def assert_same(got, expect):
    if isinstance(expect, tuple):
        assert got[:2] == expect[:2]
        got, expect = got[2], expect[2]
    assert got == pytest.approx(expect, abs=1e-9)


def tiny_layouts():
    """Every 2x3 layout with 1 obstacle, 2 survivors, 1 charger and the agent."""
    for cells in itertools.permutations(range(6), 5):
        if cells[1] > cells[2]:  # survivors are interchangeable
            continue
        grid = np.zeros((2, 3), np.int8)
        for cell, code in zip(cells[:4], (1, 2, 2, 3), strict=True):
            grid[cell // 3, cell % 3] = code
        yield grid, (cells[4] // 3, cells[4] % 3)


@pytest.mark.parametrize("objective", ["rescue", "return"])
@pytest.mark.parametrize("rules", ["v1", "thesis"])
def test_oracle_matches_brute_force_on_every_tiny_layout(rules, objective):
    # The oracle plans for the grid it is given; the map only fixes the shape and limits.
    cfg = EnvConfig(layout="A . S\nX S C", max_battery=4, max_steps=6, rules=rules)
    oracle = OracleAgent(cfg, objective=objective)
    n = 0
    for grid, pos in tiny_layouts():
        for steps_taken in (0, 2):
            expect = brute_force(grid, pos, cfg, objective, steps_taken=steps_taken)
            assert_same(oracle_outcome(oracle, grid, pos, 4, steps_taken), expect)
        n += 1
    assert n == 360


@pytest.mark.parametrize("objective", ["rescue", "return"])
@pytest.mark.parametrize("rewards", [ODD_REWARDS, FRACTIONAL_REWARDS])
@pytest.mark.parametrize("rules", ["v1", "thesis"])
def test_oracle_matches_brute_force_with_other_rewards(rules, rewards, objective):
    cfg = EnvConfig(layout="A . S\nX S C", max_battery=4, max_steps=5, rules=rules, **rewards)
    oracle = OracleAgent(cfg, objective=objective)
    for grid, pos in itertools.islice(tiny_layouts(), 0, 360, 9):
        for battery, steps_taken in ((4, 0), (2, 1), (3, 3)):
            expect = brute_force(grid, pos, cfg, objective, battery, steps_taken)
            assert_same(oracle_outcome(oracle, grid, pos, battery, steps_taken), expect)


@pytest.mark.parametrize("objective", ["rescue", "return"])
@pytest.mark.parametrize("rules", ["v1", "thesis"])
def test_oracle_matches_brute_force_on_random_4x4_layouts(rules, objective):
    cfg = EnvConfig(max_battery=6, max_steps=9, rules=rules)
    oracle = OracleAgent(cfg, objective=objective)
    rescued_any = 0
    for seed in range(6):
        grid, pos = _layout(cfg, seed)
        for steps_taken in (0, 4):
            expect = brute_force(grid, pos, cfg, objective, steps_taken=steps_taken)
            assert_same(oracle_outcome(oracle, grid, pos, 6, steps_taken), expect)
        rescued_any += oracle.best_value(grid, pos)[0]
    assert rescued_any > 0


def _layout(cfg, seed, countdown=False):
    env = DisasterZoneEnv(**cfg.kwargs())
    env.reset(seed=seed)
    s = env.get_state()
    return (s.grid, s.agent_pos, s.countdown) if countdown else (s.grid, s.agent_pos)


@pytest.mark.parametrize("deadlines", [(0, 0), (3, 12)])
@pytest.mark.parametrize("objective", ["rescue", "return"])
def test_evaluation_achieves_the_plan_at_every_start_state(objective, deadlines):
    # A step limit that binds: a plan that ignored the steps taken would fall short of it.
    # With deadlines, a plan that forgot them would count rescues that cannot happen.
    cfg = EnvConfig(size=4, n_obstacles=3, n_survivors=3, n_chargers=1, max_battery=6,
                    max_steps=10, deadline_min=deadlines[0], deadline_max=deadlines[1])
    oracle = OracleAgent(cfg, objective=objective)
    n, seed = 60, 2
    result = evaluate_policy(oracle.predict, cfg, n, seed)
    starts, survivors = [], []
    for i in range(n):
        grid, pos, count = _layout(cfg, eval_seed(seed, i), countdown=True)
        starts.append(StateBatch(grid[None], [pos[0]], [pos[1]], [cfg.max_battery], [0],
                                 None if count is None else count[None]))
        survivors.append(int((grid == SURVIVOR).sum()))
    starts = StateBatch.concat(starts)
    values = oracle.value(starts)
    if objective == "rescue":
        decoded = [oracle.decode(v) for v in values]
        rescued = np.array([d[0] for d in decoded])
        returns = np.array([d[2] for d in decoded])
    else:
        rescued, returns = oracle.outcome(starts)[:, 0], values
    assert result["rescue_rate"] == pytest.approx(np.mean(rescued / np.array(survivors)))
    assert result["mean_return"] == pytest.approx(returns.mean())
    # The episodes the agent plays itself agree too.
    assert result["mean_return"] > -1e3 and oracle.outcome(starts)[:, 1] == pytest.approx(
        returns)


def test_rescue_objective_rescues_as_early_as_possible():
    # The survivor at the bottom right is walled off, so no episode ends by rescuing all; the
    # agent starts next to a charger. Rescuing the reachable survivor at once or on the last
    # step gives the same count and, under v1's rewards, the same return.
    cfg = EnvConfig(layout="S A X\nX C X\nX X S", max_battery=8, max_steps=12)
    grid, pos = _layout(cfg, 0)
    batch = StateBatch(grid[None], [pos[0]], [pos[1]], [8], [0])
    by_return = OracleAgent(cfg, objective="return").action_values(batch)[0]
    assert by_return[0] == by_return[2]  # Up (wait) ties with Left (rescue now) on return
    rescue = OracleAgent(cfg)
    q = rescue.action_values(batch)[0]
    assert q[2] > q[[0, 1, 3]].max()
    rescued, timing, ret = rescue.decode(float(q.max()))
    assert (rescued, timing, ret) == (1, cfg.max_steps, by_return.max())
    env = DisasterZoneEnv(**cfg.kwargs())
    env.reset(seed=0)
    assert env.step(int(rescue.predict(batch)[0]))[4]["rescued"]


def test_oracle_episodes_achieve_its_plan():
    cfg = EnvConfig()
    oracle = OracleAgent(cfg, seed=11)
    curve = oracle.learn(4)
    for i, row in curve.iterrows():
        grid, pos = _layout(cfg, 11 + i)
        rescued, ret = oracle.best_value(grid, pos)
        assert row["rescued"] == rescued and row["return"] == pytest.approx(ret)


def test_steps_taken_change_the_plan():
    # Two steps from the survivor: with one step left there is nothing to rescue.
    cfg = EnvConfig(layout="A . S\nX X C", max_battery=5, max_steps=6)
    oracle = OracleAgent(cfg)
    grid, pos = _layout(cfg, 0)
    fresh = StateBatch(grid[None], [pos[0]], [pos[1]], [5], [-1])
    late = StateBatch(grid[None], [pos[0]], [pos[1]], [5], [5])
    assert oracle.decode(float(oracle.value(fresh)[0]))[0] == 1
    assert oracle.decode(float(oracle.value(late)[0]))[0] == 0
    np.testing.assert_array_equal(oracle.action_values(late),
                                  oracle.action_values(fresh, steps_left=1))
    with pytest.raises(ValueError, match="states.steps"):
        oracle.action_values(StateBatch(grid[None], [0], [0], [5], [7]))


def test_subset_of_survivors_reuses_the_cached_plan():
    cfg = EnvConfig(max_battery=10, max_steps=20)
    oracle = OracleAgent(cfg)
    grid, pos = _layout(cfg, 3)
    oracle.best_value(grid, pos)
    fewer = grid.copy()
    fewer[tuple(np.argwhere(grid == SURVIVOR)[0])] = 0
    batch = StateBatch(fewer[None], [pos[0]], [pos[1]], [7], [8])
    q = oracle.action_values(batch)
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


def test_bad_parameters_are_refused_in_one_line():
    with pytest.raises(ValueError, match=r"objective must be one of rescue, return; got 'best'"):
        OracleAgent(EnvConfig(), objective="best")
    with pytest.raises(ValueError, match="max_steps=None"):
        OracleAgent(EnvConfig(max_steps=None))
    with pytest.raises(ValueError, match="decode"):
        OracleAgent(EnvConfig(), objective="return").decode(1.0)


def test_ceilings_helpers_agree_with_the_oracle_and_count_layouts():
    from benchmarks.scripts.ceilings import exact_best_rescues, n_layouts, normalised_return

    cfg = EnvConfig(layout="A . S\nX S C", max_battery=3, max_steps=4)
    oracle = OracleAgent(cfg)
    for grid, pos in itertools.islice(tiny_layouts(), 0, 360, 7):
        assert exact_best_rescues(grid, pos, cfg) == oracle.best_value(grid, pos)[0]
    assert n_layouts(EnvConfig(size=4, n_obstacles=2, n_survivors=1, n_chargers=1)) == 262_080
    assert n_layouts(EnvConfig(size=2, n_obstacles=1, n_survivors=2, n_chargers=0)) == 12
    assert normalised_return(-300.0, -300.0, -100.0) == 0.0
    assert normalised_return(-100.0, -300.0, -100.0) == 1.0
    with pytest.raises(ValueError, match="must exceed"):
        normalised_return(-1.0, -5.0, -5.0)


def test_cache_keeps_the_latest_layouts_and_plans_each_layout_once_per_batch(monkeypatch):
    import agents.oracle as oracle_module

    made = []
    plan_class = oracle_module._Plan

    def counting_plan(*args):
        made.append(args[1])
        return plan_class(*args)

    monkeypatch.setattr(oracle_module, "_CACHE_BYTES", 1)
    monkeypatch.setattr(oracle_module, "_KEEP_PLANS", 2)
    monkeypatch.setattr(oracle_module, "_Plan", counting_plan)
    cfg = EnvConfig(max_battery=6, max_steps=8)
    oracle = OracleAgent(cfg)
    starts = [_layout(cfg, seed) for seed in (0, 1, 2, 0, 1, 2)]
    batch = StateBatch(np.array([g for g, _ in starts]), [p[0] for _, p in starts],
                       [p[1] for _, p in starts], [6] * 6, [0, 1, 2, 3, 4, 5])
    q = oracle.action_values(batch)
    assert len(made) == 3 and len(oracle._cache) == 2
    cached = [i for i in range(3)
              if np.where(batch.grids[i] == SURVIVOR, 0, batch.grids[i]).tobytes()
              in oracle._cache]
    assert len(cached) == 2
    oracle.action_values(batch[cached])  # the two layouts planned last are still cached
    assert len(made) == 3
    assert oracle.action_values(batch[:0]).shape == (0, 4)
    monkeypatch.setattr(oracle_module, "_Plan", plan_class)
    np.testing.assert_array_equal(q, OracleAgent(cfg).action_values(batch))


def test_oracle_check_script_finds_the_oracle_exact_and_its_slip_values_unbiased(capsys):
    from benchmarks.scripts.oracle_check import main

    assert main(["--world", "thesis", "--layouts", "6"]) == 0
    assert "differ from the independent search on 0;" in capsys.readouterr().out
    assert main(["--world", "thesis", "--slip", "--layouts", "3", "--rollouts", "40"]) == 0
    import re

    out = capsys.readouterr().out
    zs = [abs(float(z)) for z in re.findall(r"\(z ([+-][0-9.]+)\)", out)]
    assert zs and max(zs) < 4, out  # the exact expectation lies within the rollouts' error
    assert main(["--world", "city16"]) == 2  # refused in one line: the plan would not fit
    assert "GiB" in capsys.readouterr().err


def brute_force_env(env, state, objective):
    """``brute_force`` over the environment itself (``set_state``/``step``): the deadlines
    are the env's, never the oracle's."""
    cfg = env.config
    memo = {}

    def best(s):
        if s.steps == cfg.max_steps or s.battery <= 0 or not (s.grid == SURVIVOR).any():
            return (0, 0, 0.0) if objective == "rescue" else 0.0
        key = (s.grid.tobytes(), s.agent_pos, s.battery, s.steps, s.countdown.tobytes())
        if key not in memo:
            outcomes = []
            for a in range(4):
                env.set_state(s)
                _, rew, *_, info = env.step(a)
                after = best(env.get_state())
                if objective == "rescue":
                    n, timing, ret = after
                    resc = int(info["rescued"])
                    outcomes.append((n + resc, timing + (cfg.max_steps - s.steps) * resc,
                                     ret + rew))
                else:
                    outcomes.append(after + rew)
            memo[key] = max(outcomes)
        return memo[key]

    return best(state)


@pytest.mark.parametrize("objective", ["rescue", "return"])
def test_oracle_matches_brute_force_with_deadlines(objective):
    """Survivors lost to their deadlines: the oracle's plan, from the first step and from one
    part-way through, against a search over the env's own states."""
    cfg = EnvConfig(max_battery=7, max_steps=10, deadline_min=2, deadline_max=9)
    oracle = OracleAgent(cfg, objective=objective)
    env = DisasterZoneEnv(**cfg.kwargs())
    deadline_bound = 0
    for seed in range(8):
        env.reset(seed=seed)
        start = env.get_state()
        for steps_taken in (0, 2):
            s = start.copy()
            s.steps = steps_taken
            s.countdown = np.where(s.countdown > 0, np.maximum(s.countdown - steps_taken, 1), 0)
            expect = brute_force_env(env, s, objective)
            batch = StateBatch(s.grid[None], [s.agent_pos[0]], [s.agent_pos[1]], [s.battery],
                               [s.steps], s.countdown[None])
            value = float(oracle.value(batch)[0])
            got = oracle.decode(value) if objective == "rescue" else value
            assert_same(got, expect)
            # the same layout without deadlines: deadlines must bind somewhere
            free = OracleAgent(cfg.replace(deadline_min=0, deadline_max=0), objective=objective)
            plain = free.value(StateBatch(s.grid[None], [s.agent_pos[0]], [s.agent_pos[1]],
                                          [s.battery], [s.steps]))[0]
            deadline_bound += int(not np.isclose(plain, value))
    assert deadline_bound > 0
