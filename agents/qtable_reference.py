"""The plain-Python reference of the ``qtable`` learner: the real Gymnasium environment, a dict.

It drives ``DisasterZoneEnv`` through ``StateKeyObservation`` with the generic loop of
``agents.tabular``; the compiled learner must produce the very same table from the same seed.
Also the baseline of ``benchmarks/train_speed.py``.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from agents.base import CURVE_COLUMNS
from agents.tabular import q_learning
from dzenv.config import EnvConfig
from dzenv.env import DisasterZoneEnv
from dzenv.wrappers import StateKeyObservation


def _dz_columns(first: dict, last: dict) -> tuple:
    return first["survivors_left"] - last["survivors_left"], last["battery"] <= 0


def train_reference(env_config: EnvConfig, n_episodes: int, seed: int = 0, *,
                    alpha: float = 0.1, gamma: float = 0.99, epsilon: float = 0.1,
                    epsilon_decay: float = 1.0, epsilon_min: float = 0.0,
                    faithful: bool = False, rng: np.random.Generator | None = None):
    """Returns ``(q, curve)``: ``q`` maps packed keys (``dzenv.keys``; without battery when
    ``faithful``) to float64[4] Q-vectors; ``curve`` has ``agents.base.CURVE_COLUMNS``."""
    env = StateKeyObservation(DisasterZoneEnv(**env_config.kwargs()), with_battery=not faithful)
    q, rows, _ = q_learning(
        env, n_episodes, np.random.default_rng(seed) if rng is None else rng, alpha=alpha,
        gamma=gamma, epsilon=epsilon, epsilon_decay=epsilon_decay, epsilon_min=epsilon_min,
        post_step_update=faithful, episode_info=_dz_columns)
    curve = pd.DataFrame([(ep, ret, resc, steps, out) for ep, ret, steps, _, resc, out in rows],
                         columns=list(CURVE_COLUMNS))
    return q, curve
