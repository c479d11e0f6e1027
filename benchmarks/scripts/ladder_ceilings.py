"""Floor, nearest-first baseline and ceilings of every world of the ladder, on the same
held-out layouts: random play, ``nearest`` (a shortest path to the nearest reachable survivor),
``planner`` (exact for the rescue count on deterministic worlds, ``agents.planner``) with the
upper bound it proves (``rescue_bounds``), and the exact oracle under both objectives
(``rescue``: the ceiling; ``return``: the best a reward-maximising learner can do) where its
plan fits in memory, with its seconds and plan memory per layout. Each world is measured plain
and with slip, and with ``--deadlines`` with its survivor deadlines too (where the planner,
which does not model deadlines, and its bound read nan).

    python -m benchmarks.scripts.ladder_ceilings --episodes 100 --seed 0
"""

from __future__ import annotations

import argparse
import sys
import time

VARIANTS = ("", "slip", "deadlines")


def measure(name: str, variant: str, n: int, seed: int) -> dict:
    from agents.base import make_agent
    from agents.oracle import machine_bytes, plan_bytes
    from agents.planner import rescue_bounds
    from dzenv.env import DisasterZoneEnv
    from dzenv.evaluate import eval_seed, evaluate_agent
    from dzenv.worlds import world

    cfg = world(name, slip=variant == "slip", deadlines=variant == "deadlines")
    row = {"world": name + (f"-{variant}" if variant else ""), "episodes": n}
    row["planner"] = row["planner_s"] = row["bound"] = float("nan")
    agents = ("random", "nearest") if cfg.deadlines else ("random", "nearest", "planner")
    for agent in agents:
        t = time.process_time()
        row[agent] = evaluate_agent(make_agent(agent, cfg, seed=seed), cfg, n, seed)["rescue_rate"]
        row[f"{agent}_s"] = (time.process_time() - t) / n
    if not cfg.deadlines:
        env, planner, bound = DisasterZoneEnv(**cfg.kwargs()), make_agent("planner", cfg), 0.0
        for i in range(n):
            env.reset(seed=eval_seed(seed, i))
            s = env.get_state()
            b = rescue_bounds(cfg, s.grid, *s.agent_pos, planner=planner)
            bound += b["exact"] / b["survivors"] / n
        row["bound"] = bound
    row["oracle_rescue"] = row["oracle_return"] = row["oracle_return_return"] = float("nan")
    row["oracle_rescue_s"] = row["oracle_rescue_mb"] = float("nan")
    if plan_bytes(cfg) > machine_bytes() / 2:
        return row  # the oracle refuses: its plan would not fit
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
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--episodes", type=int, default=100, help="held-out layouts per world")
    parser.add_argument("--seed", type=int, default=0, help="evaluation seed (its layouts)")
    parser.add_argument("--worlds", nargs="+", default=None,
                        help="world names (dzenv.worlds.WORLDS; default: all)")
    parser.add_argument("--no-slip", action="store_true", help="skip the slip variants")
    parser.add_argument("--deadlines", action="store_true",
                        help="also measure the survivor-deadlines variants")
    parser.add_argument("--no-plain", action="store_true", help="skip the plain worlds")
    args = parser.parse_args(argv)
    from dzenv.worlds import WORLDS

    names = args.worlds or list(WORLDS)
    bad = [n for n in names if n not in WORLDS]
    if bad or args.episodes < 1 or args.seed < 0:
        print(f"ladder_ceilings: worlds must be among {', '.join(WORLDS)} (got {bad}); "
              "--episodes >= 1, --seed >= 0", file=sys.stderr)
        return 2
    print(f"held-out layouts of evaluation seed {args.seed}, {args.episodes} per world; rescue "
          "rate; CPU seconds per layout; the oracle's largest plan (MiB); nan: the oracle's "
          "plan would not fit in memory")
    print("| world | random | nearest | planner (s) | bound | oracle (return) | "
          "oracle (rescue): ceiling | return-oracle return | oracle s | plan MiB |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    variants = [v for v in VARIANTS if (v != "" or not args.no_plain)
                and (v != "slip" or not args.no_slip) and (v != "deadlines" or args.deadlines)]
    for name in names:
        for variant in variants:
            r = measure(name, variant, args.episodes, args.seed)
            print(f"| {r['world']} | {r['random']:.4f} | {r['nearest']:.4f} | "
                  f"{r['planner']:.4f} ({r['planner_s']:.3f}) | {r['bound']:.4f} | "
                  f"{r['oracle_return']:.4f} | {r['oracle_rescue']:.4f} | "
                  f"{r['oracle_return_return']:.1f} | {r['oracle_rescue_s']:.2f} | "
                  f"{r['oracle_rescue_mb']:.1f} |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
