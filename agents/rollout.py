"""Running a policy for whole episodes and recording the learning-curve columns."""

from __future__ import annotations

from collections.abc import Callable

import pandas as pd
from tqdm.auto import tqdm

import dzenv
from dzenv.config import EnvConfig


def run_episodes(env_config: EnvConfig, policy: Callable[[dict], int], n_episodes: int,
                 seed: int, progress: bool = False, desc: str = "episodes") -> pd.DataFrame:
    """Play ``n_episodes`` with ``policy(base_observation) -> action``; episode ``i`` is reset
    with seed ``seed + i``. Returns one row per episode with ``agents.base.CURVE_COLUMNS``."""
    env = dzenv.make(env_config)
    rows = []
    for i in tqdm(range(n_episodes), desc=desc, disable=not progress, leave=False):
        obs, info = env.reset(seed=seed + i)
        start = info["survivors_left"]
        total, done = 0.0, False
        while not done:
            obs, reward, terminated, truncated, info = env.step(policy(obs))
            total += reward
            done = terminated or truncated
        rows.append((i, total, start - info["survivors_left"], info["steps"],
                     info["battery"] <= 0))
    env.close()
    return pd.DataFrame(rows, columns=["episode", "return", "rescued", "steps", "battery_out"])
