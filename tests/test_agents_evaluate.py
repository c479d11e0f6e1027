"""Held-out evaluation: seeds, metrics, the -1 fallback."""

import numpy as np
import pytest

from agents import make_agent
from dzenv.config import EnvConfig
from dzenv.env import DisasterZoneEnv
from dzenv.evaluate import EVAL_SEED_BASE, evaluate_agent, evaluate_policy

CFG = EnvConfig(size=3, n_obstacles=1, n_survivors=2, n_chargers=1, max_battery=10,
                max_steps=30)
KEYS = {"mean_return", "std_return", "rescue_rate", "std_rescue_rate", "success_rate",
        "std_success_rate", "battery_death_rate", "std_battery_death_rate", "mean_length",
        "std_length", "n_episodes"}


def test_held_out_layouts_and_keys():
    seen = []

    def policy(states):
        seen.append(states)
        return np.zeros(len(states), dtype=np.int64)

    m = evaluate_policy(policy, CFG, n_episodes=3, seed=2)
    assert set(m) == KEYS and all(isinstance(v, float) for v in m.values())
    for i in range(3):
        env = DisasterZoneEnv(**CFG.kwargs())
        env.reset(seed=EVAL_SEED_BASE + 2 * 100_000 + i)
        np.testing.assert_array_equal(seen[0].grids[i], env.get_state().grid)


def test_metrics_of_a_known_policy():
    # Pressing Up forever: no rescue unless a survivor lies straight above.
    cfg = EnvConfig(layout="S . .\n. . .\nA C .", max_battery=3, max_steps=30)
    m = evaluate_policy(lambda s: np.zeros(len(s), np.int64), cfg, n_episodes=4)
    assert m["rescue_rate"] == 1.0 and m["success_rate"] == 1.0 and m["mean_length"] == 2
    assert m["battery_death_rate"] == 0.0 and m["std_return"] == 0.0
    m = evaluate_policy(lambda s: np.full(len(s), 3, np.int64), cfg, n_episodes=2)
    assert m["rescue_rate"] == 0.0 and m["battery_death_rate"] == 1.0


def test_no_action_goes_to_the_fallback():
    none = lambda s: np.full(len(s), -1, np.int64)  # noqa: E731
    a = evaluate_policy(none, CFG, n_episodes=20, seed=1)
    assert a == evaluate_policy(none, CFG, n_episodes=20, seed=1)
    left = evaluate_policy(none, CFG, n_episodes=20, fallback=lambda s: np.full(len(s), 2))
    assert left["mean_return"] != a["mean_return"]


def test_oracle_beats_random():
    oracle = evaluate_agent(make_agent("oracle", CFG), n_episodes=30)
    rand = evaluate_agent(make_agent("random", CFG), n_episodes=30)
    assert oracle["rescue_rate"] > rand["rescue_rate"]
    assert oracle["rescue_rate"] >= evaluate_agent(make_agent("qtable", CFG),
                                                   n_episodes=30)["rescue_rate"]


@pytest.mark.parametrize("kwargs, match", [({"n_episodes": 0}, "n_episodes"),
                                           ({"seed": -1}, "seed")])
def test_bad_arguments(kwargs, match):
    with pytest.raises(ValueError, match=match):
        evaluate_policy(lambda s: np.zeros(len(s), np.int64), CFG, **kwargs)


def test_bad_policy_output():
    with pytest.raises(ValueError, match="outside"):
        evaluate_policy(lambda s: np.full(len(s), 7), CFG, n_episodes=2)


def test_predict_is_argmax_follows_an_override():
    from agents.base import Agent

    class Plain(Agent):
        name = "plain-test"

        def learn(self, budget, progress=False):
            raise NotImplementedError

        def action_values(self, states):
            return np.zeros((len(states), 4))

    class Own(Plain):
        name = "own-test"

        def predict(self, states):
            return np.full(len(states), 3, dtype=np.int64)

    assert Plain.predict_is_argmax and not Own.predict_is_argmax
    assert make_agent("qtable", CFG).predict_is_argmax
