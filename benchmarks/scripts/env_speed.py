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
from dzenv.world import RULE_SETS, is_terminal, sample_layout, step_world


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
def fast_loop(rng, n_steps, n_rows, n_cols, n_obstacles, n_survivors, n_chargers,
              max_battery, max_steps, thesis, rewards):
    """The tabular learner's inner loop without the learning: returns (episodes, total reward)."""
    grid, row, col = sample_layout(rng, n_rows, n_cols, n_obstacles, n_survivors, n_chargers)
    battery, left, t = max_battery, n_survivors, 0
    episodes, total = 0, 0.0
    for _ in range(n_steps):
        action = rng.integers(0, 4)
        row, col, battery, reward, _, rescued = step_world(grid, row, col, battery, action,
                                                           max_battery, thesis, rewards)
        total += reward
        left -= rescued
        t += 1
        if is_terminal(left, battery) or t >= max_steps:
            grid, row, col = sample_layout(rng, n_rows, n_cols, n_obstacles, n_survivors,
                                           n_chargers)
            battery, left, t = max_battery, n_survivors, 0
            episodes += 1
    return episodes, total


def _fast(cfg: EnvConfig, n_steps: int, seed: int) -> float:
    args = (cfg.n_rows, cfg.n_cols, cfg.n_obstacles, cfg.n_survivors, cfg.n_chargers,
            cfg.max_battery, cfg.step_limit, cfg.thesis, cfg.rewards)
    fast_loop(np.random.default_rng(seed), 1000, *args)  # compile (or load the cache) first
    t0 = time.perf_counter()
    fast_loop(np.random.default_rng(seed), n_steps, *args)
    return time.perf_counter() - t0


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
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
        ("compiled fast path (numba step_world loop)", fast_steps, _fast(cfg, fast_steps, a.seed)),
    ]
    print(f"DisasterZone {cfg.n_rows}x{cfg.n_cols}, rules={cfg.rules}, random actions, "
          "reset on episode end")
    for name, n, secs in rows:
        print(f"  {name:<44} {n / secs:>14,.0f} steps/s   ({n:,} steps in {secs:.2f} s)")


if __name__ == "__main__":
    main()
