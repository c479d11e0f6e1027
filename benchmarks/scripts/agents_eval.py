"""Rescue rates of the agents on 1,000 held-out layouts: the table ``docs/agents.md`` reports.

    python -m benchmarks.scripts.agents_eval             # thesis preset (v1) and FIXED_LAYOUT
    python -m benchmarks.scripts.agents_eval --agents random oracle --episodes 200

Each agent trains with its budget (``--qtable-episodes``, ``--dqn-steps``; the fixed layout uses
the ``--fixed-*`` budgets), then plays the held-out episodes of ``dzenv.evaluate``.
"""

from __future__ import annotations

import argparse
import time

from agents import make_agent
from dzenv.config import EnvConfig
from dzenv.evaluate import evaluate_agent

FIXED_LAYOUT = """A . S X
X . C .
S . X S
X C X S"""


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--agents", nargs="+", default=["random", "qtable", "dqn", "oracle"])
    ap.add_argument("--scenarios", nargs="+", choices=["random", "fixed"],
                    default=["random", "fixed"])
    ap.add_argument("--rules", choices=["v1", "thesis"], default="v1")
    ap.add_argument("--episodes", type=int, default=1000, help="held-out episodes")
    ap.add_argument("--qtable-episodes", type=int, default=1_000_500)
    ap.add_argument("--dqn-steps", type=int, default=200_000)
    ap.add_argument("--fixed-qtable-episodes", type=int, default=20_000)
    ap.add_argument("--fixed-dqn-steps", type=int, default=50_000)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    print("| scenario | agent | budget | train s | eval s | rescue rate | success | return |")
    print("|---|---|---|---|---|---|---|---|")
    for scenario in args.scenarios:
        cfg = EnvConfig(rules=args.rules, layout=FIXED_LAYOUT if scenario == "fixed" else None)
        budgets = {"qtable": args.fixed_qtable_episodes if scenario == "fixed"
                   else args.qtable_episodes,
                   "dqn": args.fixed_dqn_steps if scenario == "fixed" else args.dqn_steps,
                   "ppo": args.fixed_dqn_steps if scenario == "fixed" else args.dqn_steps}
        for name in args.agents:
            agent = make_agent(name, cfg, seed=args.seed)
            budget = budgets.get(name, 0)
            t0 = time.perf_counter()
            if budget:
                agent.learn(budget)
            train_s = time.perf_counter() - t0
            t0 = time.perf_counter()
            m = evaluate_agent(agent, n_episodes=args.episodes, seed=args.seed)
            eval_s = time.perf_counter() - t0
            unit = agent.budget_unit if budget else "-"
            print(f"| {scenario} | {name} | {budget:,} {unit} | {train_s:.1f} | {eval_s:.1f} | "
                  f"{m['rescue_rate']:.3f} ± {m['std_rescue_rate']:.3f} | "
                  f"{m['success_rate']:.3f} | {m['mean_return']:.1f} |", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
