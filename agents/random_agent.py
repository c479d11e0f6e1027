"""Uniform random actions: the floor every learner must beat."""

from __future__ import annotations

import numpy as np
import pandas as pd

from agents.base import Agent
from dzenv.plumbing.params import declared
from dzenv.rollout import run_episodes

_NOISE_STREAM = 0xACE  # the action-value generator: default_rng([seed, _NOISE_STREAM])


@declared
class RandomAgent(Agent):
    """Acts uniformly at random. Its action values are fresh uniform noise on every call, drawn
    from a generator seeded by the agent's seed, so that ``predict`` (their argmax) is a uniform
    random action and a run is reproducible from its seed. (Noise fixed per state would make a
    deterministic policy that can loop forever on a fixed layout: not a floor.)"""

    name = "random"
    budget_unit = "episodes"
    stochastic_values = True

    def __post_init__(self):
        super().__post_init__()
        self._noise = np.random.default_rng([self.seed, _NOISE_STREAM])

    def learn(self, budget: int, progress: bool = False) -> pd.DataFrame:
        # Nothing to learn; the curve records what random play earns, for the plots.
        rng = np.random.default_rng(self.seed)
        return run_episodes(self.env_config, lambda obs, steps: int(rng.integers(4)), budget,
                            seed=self.seed, progress=progress, desc="random")

    def action_values(self, states):
        return self._noise.random((len(states), 4))
