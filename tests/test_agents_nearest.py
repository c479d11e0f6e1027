"""The nearest-first baseline: a shortest path around obstacles to the nearest survivor."""

import numpy as np

from agents.base import make_agent
from dzenv.batch import StateBatch
from dzenv.config import EnvConfig
from dzenv.evaluate import evaluate_agent
from dzenv.layout import parse_map


def test_nearest_walks_around_the_obstacle_and_moves_up_when_walled_off():
    cfg = EnvConfig(size=3, n_obstacles=1, n_survivors=1, n_chargers=0)
    agent = make_agent("nearest", cfg)
    # The survivor is to the right, behind an obstacle: the shortest path starts Down.
    grid, (r, c) = parse_map("A X S\n. . .\n. . .")
    walled, (r2, c2) = parse_map("A X S\nX . .\n. . .")
    states = StateBatch(np.stack([grid, walled]), [r, r2], [c, c2], [20, 20])
    assert agent.predict(states).tolist() == [1, 0]
    assert agent.action_values(states).tolist() == [[0, 1, 0, 0], [1, 0, 0, 0]]


def test_nearest_is_rescue_optimal_on_the_thesis_world():
    # On the thesis's sizes the nearest-first path rescues what the exact oracle rescues.
    cfg = EnvConfig()
    nearest = evaluate_agent(make_agent("nearest", cfg), cfg, n_episodes=100, seed=3)
    oracle = evaluate_agent(make_agent("oracle", cfg), cfg, n_episodes=100, seed=3)
    assert nearest["rescue_rate"] == oracle["rescue_rate"]
    curve = make_agent("nearest", cfg, seed=5).learn(20)
    assert len(curve) == 20 and (curve["rescued"] >= 0).all()
