"""Environment steps per second: gymnasium.make, the bare env, and the compiled fast path.

    python -m benchmarks.scripts.env_speed --steps 200000 --rules v1

Every path takes uniformly random actions and starts a new episode whenever one ends
(terminated or truncated), so the figures include reset costs at their natural rate.
"""

from __future__ import annotations

import argparse
import time

import gymnasium
import numpy as np
from numba import njit

import dzenv
from dzenv.config import EnvConfig
from dzenv.episode import EP_SIZE, make_world, reset_episode, step_draw, step_episode
from dzenv.world import RULE_SETS


def _gym_loop(env, n_steps: int, seed: int) -> float:
    rng = np.random.default_rng(seed)
    actions = rng.integers(0, 4, n_steps)
    env.reset(seed=seed)
    t0 = time.perf_counter()
    for a in actions:
        _, _, terminated, truncated, _ = env.step(int(a))
        if terminated or truncated:
            env.reset()
    return time.perf_counter() - t0


@njit(cache=True)
def fast_loop(rng, n_steps, world):
    """The tabular learner's inner loop without the learning (``dzenv.episode``'s episode,
    random actions): returns (episodes, total reward)."""
    grid = np.empty_like(world.fixed_grid)
    ep = np.zeros(EP_SIZE + grid.size, np.int64)  # ep_length, inside compiled code
    reset_episode(world, rng, grid, ep)
    episodes, total = 0, 0.0
    for _ in range(n_steps):
        action = rng.integers(0, 4)
        reward, terminated, truncated, _, _ = step_episode(world, grid, ep, action,
                                                           step_draw(world, rng))
        total += reward
        if terminated or truncated:
            reset_episode(world, rng, grid, ep)
            episodes += 1
    return episodes, total


def _fast(cfg: EnvConfig, n_steps: int, seed: int) -> float:
    world = make_world(cfg)
    fast_loop(np.random.default_rng(seed), 1000, world)  # compile (or load the cache) first
    t0 = time.perf_counter()
    fast_loop(np.random.default_rng(seed), n_steps, world)
    return time.perf_counter() - t0


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--steps", type=int, default=100_000,
                   help="steps for the Gymnasium paths (default 100000)")
    p.add_argument("--fast-steps", type=int, default=None,
                   help="steps for the compiled path (default 100 x --steps)")
    p.add_argument("--rules", choices=RULE_SETS, default="v1",
                   help="rule set (default v1)")
    p.add_argument("--size", type=int, default=4, help="grid side (default 4)")
    p.add_argument("--seed", type=int, default=0)
    a = p.parse_args(argv)
    fast_steps = 100 * a.steps if a.fast_steps is None else a.fast_steps
    if min(a.steps, fast_steps) < 1:
        p.error(f"--steps and --fast-steps must be at least 1, got {a.steps}, {fast_steps}")
    try:
        cfg = EnvConfig(size=a.size, rules=a.rules)
    except ValueError as e:
        p.error(str(e))

    rows = [
        ("gymnasium.make (checker + order wrappers)",
         a.steps, _gym_loop(gymnasium.make(dzenv.ENV_ID, **cfg.kwargs()), a.steps, a.seed)),
        ("DisasterZoneEnv, unwrapped",
         a.steps, _gym_loop(gymnasium.make(dzenv.ENV_ID, **cfg.kwargs()).unwrapped,
                            a.steps, a.seed)),
        ("compiled fast path (numba loop of dzenv.episode)", fast_steps,
         _fast(cfg, fast_steps, a.seed)),
    ]
    print(f"DisasterZone {cfg.n_rows}x{cfg.n_cols}, rules={cfg.rules}, random actions, "
          "reset on episode end")
    for name, n, secs in rows:
        print(f"  {name:<44} {n / secs:>14,.0f} steps/s   ({n:,} steps in {secs:.2f} s)")


if __name__ == "__main__":
    main()
