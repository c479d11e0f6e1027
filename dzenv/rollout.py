"""Playing whole episodes: ``rollout`` plays many side by side with a batch policy (evaluation,
experience, VIPER); ``run_episodes`` plays one after another with a per-observation policy.

``rollout`` asks the policy once per step for all running episodes: a neural agent's per-call
overhead then counts once per step, not once per state. The layouts come from
``env.reset(seed=...)`` of real environments, so they are exactly the layouts every other part
of the harness sees for those seeds.

An environment without a step limit (``EnvConfig(max_steps=None)``) lets a policy that camps on
a charger play forever, so both players keep their own cap: ``max_episode_steps``, by default
the environment's ``max_steps``, and ``ROLLOUT_CAP`` steps when it has none. An episode cut by
the cap ends as truncated (not terminated).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import pandas as pd
from tqdm.auto import tqdm

import dzenv
from dzenv.batch import StateBatch
from dzenv.config import EnvConfig
from dzenv.plumbing.params import check_int

Policy = Callable[[StateBatch], np.ndarray]

# Steps after which an episode of an environment without a step limit is cut off. The thesis's
# episodes (no limit, 4x4, battery 20) end within about 36 steps on average during training;
# a greedy policy that camps on a charger would never end.
ROLLOUT_CAP = 1_000


def episode_cap(env_or_config, max_episode_steps: int | None = None) -> int:
    """The number of steps after which the players stop an episode: ``max_episode_steps`` if
    given, else the environment's ``max_steps``, else ``ROLLOUT_CAP`` (no step limit)."""
    if max_episode_steps is not None:
        check_int("max_episode_steps", max_episode_steps, 1)
        return int(max_episode_steps)
    cfg = env_or_config if isinstance(env_or_config, EnvConfig) else \
        getattr(getattr(env_or_config, "unwrapped", env_or_config), "config", None)
    if isinstance(cfg, EnvConfig) and cfg.max_steps is not None:
        return int(cfg.max_steps)
    # Not one of ours (its own limit, if any, still applies) or no limit at all.
    return ROLLOUT_CAP


def run_episodes(env_config: EnvConfig, policy: Callable[[dict, int], int], n_episodes: int,
                 seed: int, progress: bool = False, desc: str = "episodes",
                 max_episode_steps: int | None = None) -> pd.DataFrame:
    """Play ``n_episodes`` with ``policy(base_observation, steps_taken) -> action``; episode
    ``i`` is reset with seed ``seed + i``; each stops after ``episode_cap(env_config,
    max_episode_steps)`` steps at most. Returns one row per episode with
    ``agents.base.CURVE_COLUMNS``."""
    cap = episode_cap(env_config, max_episode_steps)
    env = dzenv.make(env_config)
    rows = []
    for i in tqdm(range(n_episodes), desc=desc, disable=not progress, leave=False):
        obs, info = env.reset(seed=seed + i)
        start = info["survivors_left"]
        total, done = 0.0, False
        while not done:
            obs, reward, terminated, truncated, info = env.step(policy(obs, info["steps"]))
            total += reward
            done = terminated or truncated or info["steps"] >= cap
        rows.append((i, total, start - info["survivors_left"] - info["survivors_lost"],
                     info["steps"],
                     info["battery"] <= 0))
    env.close()
    return pd.DataFrame(rows, columns=["episode", "return", "rescued", "steps", "battery_out"])


@dataclass
class Rollout:
    """Every step of the episodes played: ``states[t] --actions[t], rewards[t]--> next_states[t]``;
    per episode (in the order of ``seeds``): return, survivors rescued and at the start."""

    states: StateBatch
    next_states: StateBatch
    actions: np.ndarray
    rewards: np.ndarray
    terminated: np.ndarray
    episode: np.ndarray
    returns: np.ndarray
    rescued: np.ndarray
    survivors: np.ndarray

    @property
    def success(self) -> np.ndarray:
        return self.rescued == self.survivors

    @property
    def lengths(self) -> np.ndarray:
        """Steps per episode."""
        return np.bincount(self.episode, minlength=len(self.returns))

    @property
    def final_battery(self) -> np.ndarray:
        """The battery after each episode's last step (episodes interleave in the record)."""
        last = np.full(len(self.returns), -1, dtype=np.int64)
        np.maximum.at(last, self.episode, np.arange(len(self.episode)))
        return self.next_states.batteries[last]


def rollout(make_env: Callable[[], object], seeds: Sequence[int], policy: Policy, *,
            epsilon: float = 0.0, rng: np.random.Generator | None = None,
            n_parallel: int = 64, max_episode_steps: int | None = None) -> Rollout:
    """Play one episode per seed with ``policy(StateBatch) -> int64[N]`` (actions 0..3), taking
    a uniformly random action instead with probability ``epsilon`` (drawn from ``rng``).
    Each episode stops after ``episode_cap(env, max_episode_steps)`` steps at most."""
    if not 0.0 <= epsilon <= 1.0:
        raise ValueError(f"epsilon must lie in [0, 1], got {epsilon!r}")
    episode_cap(None, max_episode_steps)  # check it before any environment is made
    rng = rng if rng is not None else np.random.default_rng(0)
    seeds = [int(s) for s in seeds]
    n_eps = len(seeds)
    returns = np.zeros(n_eps)
    rescued = np.zeros(n_eps, dtype=np.int64)
    survivors = np.zeros(n_eps, dtype=np.int64)
    obs_before, obs_after, acts, rews, terms, eps = [], [], [], [], [], []
    steps_before = []
    envs = [make_env() for _ in range(min(n_parallel, n_eps))]
    cap = episode_cap(envs[0], max_episode_steps) if envs else ROLLOUT_CAP
    try:
        for wave in range(0, n_eps, len(envs) or 1):
            ids = list(range(wave, min(wave + len(envs), n_eps)))
            obs, taken = {}, {}
            for env, i in zip(envs, ids, strict=False):
                obs[i], info = env.reset(seed=seeds[i])
                survivors[i] = info["survivors_left"]
                taken[i] = 0
            running = list(zip(envs, ids, strict=False))
            while running:
                batch = StateBatch.from_observations([obs[i] for _, i in running],
                                                     [taken[i] for _, i in running])
                actions = np.asarray(policy(batch), dtype=np.int64)
                if actions.shape != (len(running),) or actions.min() < 0 or actions.max() > 3:
                    raise ValueError("policy must return one action 0..3 per state")
                if epsilon > 0:
                    explore = rng.random(len(running)) < epsilon
                    actions = np.where(explore, rng.integers(0, 4, len(running)), actions)
                still = []
                for (env, i), a in zip(running, actions, strict=True):
                    nxt, reward, terminated, truncated, info = env.step(int(a))
                    obs_before.append(obs[i])
                    steps_before.append(taken[i])
                    obs_after.append(nxt)
                    acts.append(int(a))
                    rews.append(float(reward))
                    terms.append(bool(terminated))
                    eps.append(i)
                    returns[i] += reward
                    rescued[i] += int(info["rescued"])
                    obs[i] = nxt
                    taken[i] = info["steps"]
                    if not (terminated or truncated or taken[i] >= cap):
                        still.append((env, i))
                running = still
    finally:
        for env in envs:
            env.close()
    steps_before = np.array(steps_before, dtype=np.int64)
    return Rollout(StateBatch.from_observations(obs_before, steps_before),
                   StateBatch.from_observations(obs_after, steps_before + 1),
                   np.array(acts, dtype=np.int64),
                   np.array(rews), np.array(terms, dtype=bool),
                   np.array(eps, dtype=np.int64), returns, rescued, survivors)
