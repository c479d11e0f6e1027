"""Floor, nearest-first baseline and ceilings of every world of the ladder, on the same
held-out layouts: random play, ``nearest`` (a shortest path to the nearest reachable survivor),
and the exact oracle under both objectives (``rescue``: the ceiling; ``return``: the best a
reward-maximising learner can do), with the oracle's seconds and plan memory per layout.

    python -m benchmarks.scripts.ladder_ceilings --episodes 100 --seed 0
"""

from __future__ import annotations

import argparse
import sys
import time


def measure(name: str, slip: bool, n: int, seed: int) -> dict:
    from agents.base import make_agent
    from dzenv.evaluate import evaluate_agent
    from dzenv.worlds import world

    cfg = world(name, slip=slip)
    row = {"world": name + ("-slip" if slip else ""), "episodes": n}
    for agent in ("random", "nearest"):
        row[agent] = evaluate_agent(make_agent(agent, cfg, seed=seed), cfg, n, seed)["rescue_rate"]
    for objective in ("rescue", "return"):
        oracle = make_agent("oracle", cfg, seed=seed, objective=objective)
        t = time.process_time()
        res = evaluate_agent(oracle, cfg, n, seed)
        row[f"oracle_{objective}"] = res["rescue_rate"]
        row[f"oracle_{objective}_return"] = res["mean_return"]
        row[f"oracle_{objective}_s"] = (time.process_time() - t) / n
        plans = [p for ps in oracle._cache.values() for p in ps]
        row[f"oracle_{objective}_mb"] = max(p.nbytes for p in plans) / 2**20 if plans else 0.0
    return row


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=100, help="held-out layouts per world")
    parser.add_argument("--seed", type=int, default=0, help="evaluation seed (its layouts)")
    parser.add_argument("--worlds", nargs="+", default=None,
                        help="world names (dzenv.worlds.WORLDS; default: all)")
    parser.add_argument("--no-slip", action="store_true", help="skip the slip variants")
    args = parser.parse_args(argv)
    from dzenv.worlds import WORLDS

    names = args.worlds or list(WORLDS)
    bad = [n for n in names if n not in WORLDS]
    if bad or args.episodes < 1 or args.seed < 0:
        print(f"ladder_ceilings: worlds must be among {', '.join(WORLDS)} (got {bad}); "
              "--episodes >= 1, --seed >= 0", file=sys.stderr)
        return 2
    print(f"held-out layouts of evaluation seed {args.seed}, {args.episodes} per world; rescue "
          "rate; oracle CPU seconds and largest plan (MiB) per layout")
    print("| world | random | nearest | oracle (return) | oracle (rescue): ceiling | "
          "return-oracle return | s/layout (rescue) | plan MiB |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|")
    for name in names:
        for slip in (False,) if args.no_slip else (False, True):
            r = measure(name, slip, args.episodes, args.seed)
            print(f"| {r['world']} | {r['random']:.4f} | {r['nearest']:.4f} | "
                  f"{r['oracle_return']:.4f} | {r['oracle_rescue']:.4f} | "
                  f"{r['oracle_return_return']:.1f} | {r['oracle_rescue_s']:.2f} | "
                  f"{r['oracle_rescue_mb']:.1f} |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
