"""``reward_flat_step``: running the battery flat with survivors left costs every step left, so
it is no escape from the low-battery penalty; the oracle plans with the same reward."""

import pytest

from agents.base import make_agent
from dzenv.batch import StateBatch
from dzenv.config import EnvConfig
from dzenv.env import DisasterZoneEnv
from dzenv.evaluate import evaluate_agent


def test_running_flat_pays_for_every_step_left():
    cfg = EnvConfig(layout="A . . S", max_battery=2, max_steps=10, reward_flat_step=-5.0)
    env = DisasterZoneEnv(**cfg.kwargs())
    env.reset(seed=0)
    _, r1, term, *_ = env.step(3)
    assert (r1, term) == (-2.0 - 1.0, False)
    _, r2, term, _, info = env.step(3)  # battery 0, two survivors' cells away: flat
    assert term and info["battery"] == 0
    assert r2 == -2.0 - 2.0 + (-5.0) * (10 - 2)
    # Without the field the same step pays the plain reward.
    env = DisasterZoneEnv(**cfg.replace(reward_flat_step=0.0).kwargs())
    env.reset(seed=0)
    env.step(3)
    assert env.step(3)[1] == -4.0


def test_a_rescue_on_the_last_unit_of_battery_is_not_flat():
    cfg = EnvConfig(layout="A S", max_battery=1, max_steps=10, reward_flat_step=-5.0)
    env = DisasterZoneEnv(**cfg.kwargs())
    env.reset(seed=0)
    assert env.step(3)[1] == 4.0 - 1.0


@pytest.mark.parametrize("objective", ["return", "rescue"])
def test_oracle_outcome_equals_playing_its_plan(objective):
    # A tight battery, so that plans run flat on some layouts.
    cfg = EnvConfig(max_battery=6, n_chargers=1, max_steps=30, reward_flat_step=-8.0)
    oracle = make_agent("oracle", cfg, objective=objective)
    env = DisasterZoneEnv(**cfg.kwargs())
    flat = 0
    for seed in range(40):
        env.reset(seed=seed)
        s = env.get_state()
        start = StateBatch(s.grid[None], [s.agent_pos[0]], [s.agent_pos[1]], [s.battery], [0])
        rescued, ret, steps = oracle.outcome(start)[0]
        total, done, info = 0.0, False, {}
        while not done:
            s = env.get_state()
            b = StateBatch(s.grid[None], [s.agent_pos[0]], [s.agent_pos[1]], [s.battery],
                           [s.steps])
            _, reward, te, tr, info = env.step(int(oracle.predict(b)[0]))
            total += reward
            done = te or tr
        flat += info["battery"] <= 0 and info["survivors_left"] > 0
        assert (ret, steps) == (pytest.approx(total), info["steps"])
    assert flat > 0  # layouts without a reachable charger run flat: the penalty was played
    assert evaluate_agent(oracle, cfg, n_episodes=20, seed=1)["mean_return"] > -1e4
