"""Evaluation on held-out layouts: seeds that training never uses.

Held-out episode ``i`` of evaluation seed ``s`` is ``reset(seed=EVAL_SEED_BASE + s*100_000 + i)``.
Episodes run in lockstep, in blocks of 64, so that the policy is asked once per step for a
batch of states (a network or a rule set is far cheaper batched than called state by state).

Per episode: return; rescue rate = survivors rescued / survivors at the start; success = all
rescued; battery death = the battery ran out with survivors left; length = steps. Each mean
comes with its sample standard deviation across episodes (``std_*``; 0 for one episode).
Without a step limit (``max_steps=None``) an episode stops after ``dzenv.rollout.ROLLOUT_CAP``
steps (or ``max_episode_steps``): a policy that camps on a charger still ends.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from dzenv.batch import StateBatch
from dzenv.config import EnvConfig
from dzenv.env import DisasterZoneEnv
from dzenv.plumbing.params import check_int
from dzenv.rollout import episode_cap, rollout

EVAL_SEED_BASE = 1_000_000_000
_SEEDS_PER_EVAL = 100_000
_BLOCK = 64

Policy = Callable[[StateBatch], np.ndarray]


def eval_seed(seed: int, i: int) -> int:
    return EVAL_SEED_BASE + seed * _SEEDS_PER_EVAL + i


def random_fallback(seed: int) -> Policy:
    """Uniform random actions from a generator seeded by the evaluation seed."""
    rng = np.random.default_rng([EVAL_SEED_BASE, seed])
    return lambda states: rng.integers(0, 4, size=len(states)).astype(np.int64)


def _check_actions(actions, n: int, who: str) -> np.ndarray:
    actions = np.asarray(actions)
    if actions.shape != (n,) or not np.issubdtype(actions.dtype, np.integer):
        raise ValueError(f"{who} must return int64[{n}] actions, got {actions.dtype} "
                         f"array of shape {actions.shape}")
    if ((actions < -1) | (actions > 3)).any():
        raise ValueError(f"{who} returned actions outside -1 (none) and 0..3: "
                         f"{sorted(set(actions[(actions < -1) | (actions > 3)].tolist()))}")
    return actions.astype(np.int64)


def evaluate_policy(policy: Policy, env_config: EnvConfig, n_episodes: int = 1000,
                    seed: int = 0, fallback: Policy | None = None,
                    max_episode_steps: int | None = None) -> dict:
    """Play ``n_episodes`` held-out episodes with ``policy(StateBatch) -> int64[N]``.

    An action of -1 means "no action": ``fallback(StateBatch)`` chooses instead (default:
    uniform random). ``max_episode_steps`` caps each episode (default: the config's
    ``max_steps``, ``dzenv.rollout.ROLLOUT_CAP`` without one). Returns floats:
    ``mean_return, rescue_rate, success_rate, battery_death_rate, mean_length``, each with its
    ``std_*``, and ``n_episodes``.
    """
    check_int("n_episodes", n_episodes, 1, _SEEDS_PER_EVAL)
    check_int("seed", seed, 0, (2**62 - EVAL_SEED_BASE) // _SEEDS_PER_EVAL - 1)
    fallback = fallback or random_fallback(int(seed))

    def act(states: StateBatch) -> np.ndarray:
        actions = _check_actions(policy(states), len(states), "policy")
        none = np.flatnonzero(actions < 0)
        if none.size:
            chosen = _check_actions(fallback(states[none]), none.size, "fallback")
            if (chosen < 0).any():
                raise ValueError("fallback must choose an action 0..3 for every state")
            actions[none] = chosen
        return actions

    # Waves of _BLOCK episodes bound the memory of planners that cache a plan per layout.
    ro = rollout(lambda: DisasterZoneEnv(**env_config.kwargs()),
                 [eval_seed(int(seed), i) for i in range(n_episodes)], act, n_parallel=_BLOCK,
                 max_episode_steps=episode_cap(env_config, max_episode_steps))
    returns = ro.returns
    rescue = ro.rescued / ro.survivors
    success = ro.success.astype(float)
    death = ((ro.final_battery <= 0) & ~ro.success).astype(float)
    length = ro.lengths.astype(float)
    out = {}
    for name, values in (("return", returns), ("rescue_rate", rescue),
                         ("success_rate", success), ("battery_death_rate", death),
                         ("length", length)):
        mean_name = name if name.endswith("rate") else f"mean_{name}"
        out[mean_name] = float(values.mean())
        out[f"std_{name}"] = float(values.std(ddof=1)) if n_episodes > 1 else 0.0
    out["n_episodes"] = float(n_episodes)
    return out


def evaluate_agent(agent, env_config: EnvConfig | None = None, n_episodes: int = 1000,
                   seed: int = 0, max_episode_steps: int | None = None) -> dict:
    """``evaluate_policy`` with the agent's greedy ``predict`` (on its own config by default)."""
    return evaluate_policy(agent.predict, env_config or agent.env_config, n_episodes, seed,
                           max_episode_steps=max_episode_steps)
