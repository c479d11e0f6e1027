"""Observation views, as Minigrid ships them: wrap the base environment for the learner at hand.

- ``FlatObservation``: one-hot grid, one-hot agent cell, battery; for neural agents.
- ``SymbolicObservation``: the named features of ``dzenv.features``; for rule extraction.
- ``StateKeyObservation``: one packed integer per Markov state; for tabular agents.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from dzenv.features import FEATURE_NAMES, FEATURES, symbolic_features
from dzenv.keys import key_space_size, pack_key


def flat_size(n_rows: int, n_cols: int, max_battery: int) -> int:
    n_cells = n_rows * n_cols
    return 4 * n_cells + n_cells + max_battery + 2


def flat_encode(grid, agent_pos, battery, max_battery) -> np.ndarray:
    """Grid one-hot (4 codes per cell), agent cell one-hot, battery one-hot over
    0..max_battery (clipped) and battery / max_battery (above 1 only under thesis rules)."""
    n_rows, n_cols = grid.shape
    n_cells = n_rows * n_cols
    out = np.zeros(flat_size(n_rows, n_cols, max_battery), dtype=np.float32)
    out[np.arange(n_cells) * 4 + grid.ravel().astype(np.int64)] = 1.0
    out[4 * n_cells + agent_pos[0] * n_cols + agent_pos[1]] = 1.0
    out[5 * n_cells + min(max(int(battery), 0), max_battery)] = 1.0
    out[-1] = battery / max_battery
    return out


class FlatObservation(gym.ObservationWrapper, gym.utils.RecordConstructorArgs):
    def __init__(self, env: gym.Env):
        gym.utils.RecordConstructorArgs.__init__(self)
        super().__init__(env)
        cfg = env.unwrapped.config
        n = flat_size(cfg.n_rows, cfg.n_cols, cfg.max_battery)
        high = np.ones(n, dtype=np.float32)
        high[-1] = cfg.battery_cap / cfg.max_battery
        self.observation_space = spaces.Box(np.zeros(n, np.float32), high, dtype=np.float32)

    def observation(self, obs):
        return flat_encode(obs["grid"], obs["agent"], int(obs["battery"][0]),
                           self.env.unwrapped.config.max_battery)


class SymbolicObservation(gym.ObservationWrapper, gym.utils.RecordConstructorArgs):
    """``MultiDiscrete`` features; ``feature_names`` and ``value_labels`` say what each means."""

    feature_names = FEATURE_NAMES
    value_labels = tuple(f.values for f in FEATURES)

    def __init__(self, env: gym.Env):
        gym.utils.RecordConstructorArgs.__init__(self)
        super().__init__(env)
        self.observation_space = spaces.MultiDiscrete([len(f.values) for f in FEATURES])

    def observation(self, obs):
        agent = obs["agent"]
        return symbolic_features(obs["grid"], int(agent[0]), int(agent[1]),
                                 int(obs["battery"][0]), self.env.unwrapped.config.max_battery)


class StateKeyObservation(gym.ObservationWrapper, gym.utils.RecordConstructorArgs):
    """A ``Discrete`` packed key of (grid, agent cell, battery); see ``dzenv.keys``.

    ``with_battery=False`` drops the battery from the key, as the thesis's Q-table did.
    """

    def __init__(self, env: gym.Env, with_battery: bool = True):
        gym.utils.RecordConstructorArgs.__init__(self, with_battery=with_battery)
        super().__init__(env)
        cfg = env.unwrapped.config
        self.n_battery = cfg.battery_cap + 1 if with_battery else 1
        self.observation_space = spaces.Discrete(
            key_space_size(cfg.n_rows, cfg.n_cols, self.n_battery)
        )

    def observation(self, obs):
        agent = obs["agent"]
        return int(pack_key(obs["grid"], int(agent[0]), int(agent[1]),
                            int(obs["battery"][0]), self.n_battery))
