"""Environment steps per second: the compiled vector env, as Gymnasium's ``VectorEnv``
(``dzenv.vector.DisasterZoneVectorEnv``, both autoreset modes) and through SB3's ``VecEnv`` face
(``agents.sb3_vec.DisasterZoneVecEnv``), beside SB3's ``DummyVecEnv`` of the same worlds
(``EgocentricObservation(DisasterZoneEnv)``), in one run, with uniform random actions drawn
beforehand (so the policy costs nothing).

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
    if hasattr(venv, "seed"):  # SB3
        venv.seed(0)
        venv.reset()
    else:
        venv.reset(seed=0)
    for a in actions[:10]:  # compile and warm caches outside the clock
        venv.step(a)
    cpu, wall = time.process_time(), time.perf_counter()
    for a in actions:
        venv.step(a)
    return (actions.size / (time.process_time() - cpu),
            actions.size / (time.perf_counter() - wall))


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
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

    from agents.sb3_vec import DisasterZoneVecEnv
    from dzenv.config import EnvConfig
    from dzenv.env import DisasterZoneEnv
    from dzenv.vector import DisasterZoneVectorEnv
    from dzenv.wrappers import EgocentricObservation

    torch.set_num_threads(1)
    cfg = EnvConfig(rules=args.rules)
    rng = np.random.default_rng(0)
    n = args.n_envs
    actions = rng.integers(0, 4, (args.steps // n, n))
    rows = [(f"DisasterZoneVectorEnv (Gymnasium, {mode}, infos={args.infos})",
             _rate(DisasterZoneVectorEnv(cfg, n, infos=args.infos, autoreset_mode=mode),
                   actions)) for mode in ("next-step", "same-step")]
    rows.append((f"DisasterZoneVecEnv (SB3 face, infos={args.infos})",
                 _rate(DisasterZoneVecEnv(cfg, n, infos=args.infos), actions)))
    dummy = _rate(DummyVecEnv([lambda: EgocentricObservation(DisasterZoneEnv(**cfg.kwargs()))
                               for _ in range(n)]),
                  rng.integers(0, 4, (args.dummy_steps // n, n)))
    print(f"thesis layout sizes, rules {args.rules}, {n} worlds, egocentric view (7x7), "
          f"random actions, one core")
    print("| env | steps/s (CPU time) | steps/s (wall) | x DummyVecEnv (CPU) |")
    print("|---|---:|---:|---:|")
    for name, (cpu, wall) in rows:
        print(f"| {name} | {cpu:,.0f} | {wall:,.0f} | {cpu / dummy[0]:.1f} |")
    print(f"| SB3 DummyVecEnv of EgocentricObservation(DisasterZoneEnv) | {dummy[0]:,.0f} | "
          f"{dummy[1]:,.0f} | 1.0 |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
