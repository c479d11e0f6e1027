"""Uniform random actions: the floor every learner must beat."""

from __future__ import annotations

import numpy as np
import pandas as pd

from agents.base import Agent, register_agent
from agents.rollout import run_episodes


@register_agent
class RandomAgent(Agent):
    """Acts uniformly at random. Its action values are i.i.d. uniform noise drawn from a
    generator seeded by the agent's seed and the state, so that ``predict`` (their argmax) is a
    reproducible random choice."""

    name = "random"
    budget_unit = "episodes"
    defaults: dict = {}

    def learn(self, budget: int, progress: bool = False) -> pd.DataFrame:
        # Nothing to learn; the curve records what random play earns, for the plots.
        rng = np.random.default_rng(self.seed)
        return run_episodes(self.env_config, lambda obs: int(rng.integers(4)), budget,
                            seed=self.seed, progress=progress, desc="random")

    def action_values(self, states):
        keys = states.keys(1)
        out = np.empty((len(states), 4))
        for i, k in enumerate(keys):
            out[i] = np.random.default_rng([self.seed, int(k) & 0xFFFFFFFF,
                                            int(states.batteries[i]) + 1]).random(4)
        return out
