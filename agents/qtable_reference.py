"""The plain-Python reference of the ``qtable`` learner: the real Gymnasium environment, a dict.

It drives ``DisasterZoneEnv`` through ``StateKeyObservation`` (the state view) or
``SymbolicObservation`` + ``FeatureCodeObservation`` (the feature view) with the generic loop of
``agents.tabular``; the compiled learner must produce the very same table from the same seed.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pandas as pd
from gymnasium import spaces

from agents.base import CURVE_COLUMNS
from agents.qtable import KEY_FEATURES
from agents.tabular import q_learning
from dzenv.config import EnvConfig
from dzenv.env import DisasterZoneEnv
from dzenv.features import code_space, feature_codes, feature_radix
from dzenv.wrappers import StateKeyObservation, SymbolicObservation


class FeatureCodeObservation(gym.ObservationWrapper):
    """A ``Discrete`` observation: the mixed-radix code of ``SymbolicObservation``'s features."""

    def __init__(self, env: gym.Env, key_features=None):
        super().__init__(env)
        self.radix = feature_radix(key_features)
        self.observation_space = spaces.Discrete(code_space(self.radix))

    def observation(self, obs):
        return int(feature_codes(np.asarray(obs)[None], self.radix)[0])


def _dz_columns(first: dict, last: dict) -> tuple:
    return first["survivors_left"] - last["survivors_left"], last["battery"] <= 0


def train_reference(env_config: EnvConfig, n_episodes: int, seed: int = 0, *,
                    alpha: float = 0.1, gamma: float = 0.99, epsilon: float = 0.1,
                    epsilon_decay: float = 1.0, epsilon_min: float = 0.0,
                    faithful: bool = False, rng: np.random.Generator | None = None,
                    view: str = "state", alpha_decay: float = 1.0, alpha_min: float = 0.0,
                    key_features="auto", lam: float = 0.0):
    """Returns ``(q, curve)``: ``q`` maps keys (``view`` "state": packed keys of
    ``dzenv.keys``, without battery when ``faithful``; "features": feature codes over
    ``key_features``, as ``QTableAgent``'s: "auto" its ``KEY_FEATURES``, None all) to float64[4]
    Q-vectors; ``curve`` has ``agents.base.CURVE_COLUMNS``."""
    base = DisasterZoneEnv(**env_config.kwargs())
    if view == "features":
        keep = KEY_FEATURES if key_features == "auto" else key_features
        env = FeatureCodeObservation(SymbolicObservation(base), keep)
    elif view == "state":
        env = StateKeyObservation(base, with_battery=not faithful)
    else:
        raise ValueError(f"view must be 'state' or 'features', got {view!r}")
    q, rows, _ = q_learning(
        env, n_episodes, np.random.default_rng(seed) if rng is None else rng, alpha=alpha,
        gamma=gamma, epsilon=epsilon, epsilon_decay=epsilon_decay, epsilon_min=epsilon_min,
        post_step_update=faithful, episode_info=_dz_columns, alpha_decay=alpha_decay,
        alpha_min=alpha_min, lam=lam)
    curve = pd.DataFrame([(ep, ret, resc, steps, out) for ep, ret, steps, _, resc, out in rows],
                         columns=list(CURVE_COLUMNS))
    return q, curve
