"""The feature-keyed ``qtable`` over seeds: greedy and epsilon-0.05 rescue on held-out layouts.

    python -m benchmarks.scripts.qtable_features              # class defaults, seeds 0..4
    python -m benchmarks.scripts.qtable_features --seeds 0 1 --episodes 500000 --set alpha=0.05 \\
        --set epsilon_decay=0.999995 --checkpoints 4

Each seed trains a fresh agent (one core) on the thesis preset's layout sizes (``EnvConfig()``,
v1 unless ``--rules``; or a world of the ladder, ``--world``, with ``--env`` settings over its
own), then plays ``evaluate_policy(agent.predict, cfg, --eval-episodes,
seed=s)`` greedily and with epsilon 0.05 (a seeded wrapper). ``--checkpoints K`` also evaluates
after each K-th of the budget (greedy only), to show whether the policy has settled. Prints one
row per seed and the mean with a 95% bootstrap interval over seeds (``benchmarks.stats``).
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np

from agents import make_agent
from agents.oracle import OracleAgent
from benchmarks.config import check_section, env_defaults, parse_value
from benchmarks.scripts.ceilings import normalised_return
from benchmarks.stats import bootstrap_ci
from dzenv.config import EnvConfig
from dzenv.evaluate import evaluate_policy

EVAL_EPSILON = 0.05


def epsilon_policy(policy, epsilon: float, seed: int):
    """``policy`` with a uniformly random action instead at rate ``epsilon`` (seeded)."""
    rng = np.random.default_rng([int(seed), 0xE95])

    def act(states):
        actions = np.asarray(policy(states), dtype=np.int64).copy()
        explore = rng.random(len(actions)) < epsilon
        actions[explore] = rng.integers(0, 4, size=int(explore.sum()))
        return actions

    return act


def run_seed(cfg, seed, episodes, params, eval_episodes, checkpoints) -> dict:
    agent = make_agent("qtable", cfg, seed=seed, **params)
    parts = [episodes // checkpoints] * checkpoints
    parts[-1] += episodes - sum(parts)
    train_s, marks = 0.0, []
    for part in parts:
        t0 = time.perf_counter()
        agent.learn(part)
        train_s += time.perf_counter() - t0
        if checkpoints > 1:
            marks.append(evaluate_policy(agent.predict, cfg, eval_episodes,
                                         seed=seed)["rescue_rate"])
    greedy = evaluate_policy(agent.predict, cfg, eval_episodes, seed=seed)
    noisy = evaluate_policy(epsilon_policy(agent.predict, EVAL_EPSILON, seed), cfg,
                            eval_episodes, seed=seed)
    return {"seed": seed, "train_s": train_s, "rows": agent.n_states,
            "greedy": greedy["rescue_rate"], "greedy_return": greedy["mean_return"],
            "eps": noisy["rescue_rate"], "eps_return": noisy["mean_return"],
            "checkpoints": marks, "view": agent.key_view}


def floor_and_ceiling(cfg, seed, eval_episodes) -> tuple[float, float]:
    """Random play's and the return-objective oracle's mean return on the seed's layouts."""
    rand = evaluate_policy(make_agent("random", cfg, seed=seed).predict, cfg, eval_episodes,
                           seed=seed)["mean_return"]
    best = evaluate_policy(OracleAgent(cfg, objective="return").predict, cfg, eval_episodes,
                           seed=seed)["mean_return"]
    return rand, best


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    ap.add_argument("--episodes", type=int, default=None,
                    help="training episodes (default: the thesis preset's qtable budget)")
    ap.add_argument("--rules", choices=["v1", "thesis"], default="v1")
    ap.add_argument("--world", default=None,
                    help="a world of dzenv.worlds instead of the thesis preset's sizes")
    ap.add_argument("--env", action="extend", nargs="+", default=[], metavar="NAME=VALUE",
                    help="an environment setting over the world's, e.g. reward_rescue=3401")
    ap.add_argument("--normalise", action="store_true",
                    help="also play random and the return-objective oracle on each seed's "
                         "layouts and print the normalised return (0 random, 1 the best)")
    ap.add_argument("--eval-episodes", type=int, default=1000)
    ap.add_argument("--checkpoints", type=int, default=1)
    ap.add_argument("--set", action="extend", nargs="+", default=[], metavar="NAME=VALUE",
                    help="a qtable parameter, e.g. alpha=0.05 (a literal, as benchmarks.run reads"
                         " --set)")
    args = ap.parse_args(argv)
    params, env = {}, {}
    for flag, items, into in (("--set", args.set, params), ("--env", args.env, env)):
        for item in items:
            name, sep, value = item.partition("=")
            if not sep:
                print(f"qtable_features: {flag} wants NAME=VALUE, got {item!r}",
                      file=sys.stderr)
                return 2
            into[name] = parse_value(value)
    if args.episodes is None:
        from benchmarks.config import load_presets

        args.episodes = int(load_presets()["thesis"]["agents"]["qtable"]["budget"])
    if args.episodes < 1 or args.checkpoints < 1 or args.eval_episodes < 1:
        print("qtable_features: --episodes, --checkpoints and --eval-episodes must be >= 1",
              file=sys.stderr)
        return 2
    try:  # a HarnessError (an unknown or mistyped --env setting) is a ValueError
        from dzenv.worlds import world

        cfg = EnvConfig(rules=args.rules) if args.world is None else world(args.world)
        cfg = cfg.replace(**check_section("env", env, env_defaults())) if env else cfg
        make_agent("qtable", cfg, **params)
    except ValueError as exc:
        print(f"qtable_features: {exc}", file=sys.stderr)
        return 2
    where = f"world {args.world}" if args.world else f"rules {args.rules}"
    print(f"qtable {params or '(class defaults)'}, {args.episodes:,} episodes, {where}"
          f"{f' with {env}' if env else ''}, {args.eval_episodes} held-out layouts per seed")
    norm_head = " greedy norm. return | eps 0.05 norm. return |" if args.normalise else ""
    print("| seed | view | train s | rows | greedy rescue | eps 0.05 rescue | greedy return | "
          f"eps 0.05 return |{norm_head} greedy at checkpoints |")
    print("|---|---|---|---|---|---|---|---|" + ("---|---|" if args.normalise else "") + "---|")
    recs = []
    for seed in args.seeds:
        r = run_seed(cfg, seed, args.episodes, params, args.eval_episodes, args.checkpoints)
        norms = ""
        if args.normalise:
            rand, best = floor_and_ceiling(cfg, seed, args.eval_episodes)
            r["greedy_norm"] = float(normalised_return(r["greedy_return"], rand, best))
            r["eps_norm"] = float(normalised_return(r["eps_return"], rand, best))
            norms = f" {r['greedy_norm']:.3f} | {r['eps_norm']:.3f} |"
        recs.append(r)
        marks = " ".join(f"{m:.3f}" for m in r["checkpoints"]) or "-"
        print(f"| {seed} | {r['view']} | {r['train_s']:.1f} | {r['rows']:,} | "
              f"{r['greedy']:.3f} | {r['eps']:.3f} | {r['greedy_return']:.1f} | "
              f"{r['eps_return']:.1f} |{norms} {marks} |", flush=True)
    cells = []
    names = ["train_s", "greedy", "eps", "greedy_return", "eps_return"]
    for name in names + (["greedy_norm", "eps_norm"] if args.normalise else []):
        point, low, high = bootstrap_ci([r[name] for r in recs])
        digits = 1 if name in ("train_s", "greedy_return", "eps_return") else 3
        cells.append(f"{point:.{digits}f} [{low:.{digits}f}, {high:.{digits}f}]")
    norms = f" {cells[5]} | {cells[6]} |" if args.normalise else ""
    print(f"| mean [95% CI] | | {cells[0]} | | {cells[1]} | {cells[2]} | {cells[3]} | "
          f"{cells[4]} |{norms} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
