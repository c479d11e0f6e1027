"""Environment steps per second: ``dzenv.vector.DisasterZoneVecEnv`` beside SB3's
``DummyVecEnv`` of the same worlds (``EgocentricObservation(DisasterZoneEnv)``), in one run,
with uniform random actions drawn beforehand (so the policy costs nothing).

    NUMBA_NUM_THREADS=1 python -m benchmarks.scripts.vec_speed --n-envs 64 --steps 2000000
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np


def _rate(venv, actions: np.ndarray) -> tuple[float, float]:
    """Steps per second of process CPU time (what one core gives, even on a shared machine)
    and of wall time."""
    venv.seed(0)
    venv.reset()
    for a in actions[:10]:  # compile and warm caches outside the clock
        venv.step(a)
    cpu, wall = time.process_time(), time.perf_counter()
    for a in actions:
        venv.step(a)
    return (actions.size / (time.process_time() - cpu),
            actions.size / (time.perf_counter() - wall))


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n-envs", type=int, default=64)
    parser.add_argument("--steps", type=int, default=2_000_000,
                        help="environment steps for the vector env (all worlds together)")
    parser.add_argument("--dummy-steps", type=int, default=200_000,
                        help="environment steps for DummyVecEnv (it is far slower)")
    parser.add_argument("--rules", default="v1")
    parser.add_argument("--infos", default="episode", choices=("episode", "full"))
    args = parser.parse_args(argv)
    if args.n_envs < 1 or args.steps < args.n_envs or args.dummy_steps < args.n_envs:
        print("vec_speed: --n-envs must be positive and the step counts at least --n-envs",
              file=sys.stderr)
        return 2
    import torch
    from stable_baselines3.common.vec_env import DummyVecEnv

    from dzenv.config import EnvConfig
    from dzenv.env import DisasterZoneEnv
    from dzenv.vector import DisasterZoneVecEnv
    from dzenv.wrappers import EgocentricObservation

    torch.set_num_threads(1)
    cfg = EnvConfig(rules=args.rules)
    rng = np.random.default_rng(0)
    n = args.n_envs
    vec = _rate(DisasterZoneVecEnv(cfg, n, infos=args.infos),
                rng.integers(0, 4, (args.steps // n, n)))
    dummy = _rate(DummyVecEnv([lambda: EgocentricObservation(DisasterZoneEnv(**cfg.kwargs()))
                               for _ in range(n)]),
                  rng.integers(0, 4, (args.dummy_steps // n, n)))
    print(f"thesis layout sizes, rules {args.rules}, {n} worlds, egocentric view (7x7), "
          f"random actions, one core")
    print("| env | steps/s (CPU time) | steps/s (wall) | x DummyVecEnv (CPU) |")
    print("|---|---:|---:|---:|")
    print(f"| DisasterZoneVecEnv (infos={args.infos}) | {vec[0]:,.0f} | {vec[1]:,.0f} | "
          f"{vec[0] / dummy[0]:.1f} |")
    print(f"| SB3 DummyVecEnv of EgocentricObservation(DisasterZoneEnv) | {dummy[0]:,.0f} | "
          f"{dummy[1]:,.0f} | 1.0 |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
