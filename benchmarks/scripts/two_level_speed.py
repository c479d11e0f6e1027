"""Training speed of the compiled ``two-level`` agent (``agents.two_level_fast``), the size of
its rule store as it learns, and optionally its greedy rescue rate against ``qtable``'s.

    python -m benchmarks.scripts.two_level_speed                     # thesis preset: 5k, 20k, 100k
    python -m benchmarks.scripts.two_level_speed --episodes 1000500 --chunks 10 --evaluate 1000
    python -m benchmarks.scripts.two_level_speed --set p_rules=0.3 --episodes 1000500 \\
        --evaluate 1000

Each count trains a fresh agent (``--seed``) with the preset's environment and the agent's
defaults (``--set NAME=VALUE`` overrides a parameter); compilation is done (and cached) before
the clock starts. With ``--chunks K`` a run learns in K calls of ``learn`` (which continue one
another exactly) and prints the store after each: its active rules, the slots its rules and
their hidden predecessors hold, and the share of steps the rules took part in. Per-step times
are process CPU time over the steps trained (``learn`` includes building ``rer_rules_`` at its
end, about a second for ten thousand rules). Run with ``NUMBA_NUM_THREADS=1`` for one core.

``--evaluate N``: after the last count, the agent's greedy play (``dzenv.evaluate.
evaluate_agent``, N held-out layouts of evaluation seed ``--seed``, as the study's
``agent_rescue_rate``) beside a ``qtable`` agent trained with the preset's budget and the same
seed.
"""

from __future__ import annotations

import argparse
import json
import time

from agents import make_agent
from benchmarks.config import get_preset
from dzenv.config import EnvConfig
from dzenv.evaluate import evaluate_agent


def _value(text: str):
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text


def train(cfg, episodes: int, seed: int, params: dict, chunks: int) -> tuple:
    agent = make_agent("two-level", cfg, seed=seed, **params)
    wall = cpu = 0.0
    steps = 0
    bounds = [episodes * k // chunks for k in range(chunks + 1)]
    for lo, hi in zip(bounds, bounds[1:], strict=False):
        t0, c0 = time.perf_counter(), time.process_time()
        curve = agent.learn(hi - lo)
        wall += time.perf_counter() - t0
        cpu += time.process_time() - c0
        steps += int(curve["steps"].sum())
        store = agent.rer_
        if chunks > 1:
            print(f"  {hi:>9,} episodes  {wall:8.1f} s wall  {cpu:8.1f} s cpu  "
                  f"{steps:>11,} steps  {store.n_rules:>7,} rules  "
                  f"{int(store.meta[0]):>7,} slots used  top share "
                  f"{agent.top_level_share_:.4f}  rescued (this chunk) "
                  f"{curve['rescued'].mean():.3f}", flush=True)
    return agent, wall, cpu, steps


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--preset", default="thesis")
    ap.add_argument("--episodes", type=int, nargs="+", default=[5_000, 20_000, 100_000])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--chunks", type=int, default=1, help="learn calls per run (default 1)")
    ap.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                    help="a two-level parameter (JSON value), e.g. p_rules=0.3")
    ap.add_argument("--evaluate", type=int, default=0, metavar="N",
                    help="held-out episodes for the rescue comparison (0: none)")
    args = ap.parse_args(argv)
    preset = get_preset(args.preset)
    cfg = EnvConfig(**preset.get("env", {}))
    params = dict(item.split("=", 1) for item in args.set)
    params = {k: _value(v) for k, v in params.items()}
    make_agent("two-level", cfg, seed=args.seed, **params).learn(3)  # compile
    agent = None
    for episodes in args.episodes:
        print(f"two-level, {args.preset} preset, seed {args.seed}, {episodes:,} episodes"
              f"{', ' + str(params) if params else ''}:", flush=True)
        agent, wall, cpu, steps = train(cfg, episodes, args.seed, params, args.chunks)
        print(f"{episodes:>9,} episodes: {wall:.1f} s wall, {cpu:.1f} s cpu, {steps:,} steps, "
              f"{1e6 * cpu / steps:.2f} us/step; {agent.rer_.n_rules:,} rules, "
              f"{int(agent.rer_.meta[0]):,} slots used; top-level share "
              f"{agent.top_level_share_:.4f}", flush=True)
    if args.evaluate and agent is not None:
        mine = evaluate_agent(agent, n_episodes=args.evaluate, seed=args.seed)
        budget = preset["agents"]["qtable"]["budget"]
        qtable = make_agent("qtable", cfg, seed=args.seed)
        t0 = time.perf_counter()
        qtable.learn(budget)
        q_seconds = time.perf_counter() - t0
        theirs = evaluate_agent(qtable, n_episodes=args.evaluate, seed=args.seed)
        print(f"rescue on {args.evaluate} held-out layouts (seed {args.seed}): two-level "
              f"{mine['rescue_rate']:.4f} (return {mine['mean_return']:.1f}), qtable "
              f"{theirs['rescue_rate']:.4f} (return {theirs['mean_return']:.1f}; "
              f"{budget:,} episodes, {q_seconds:.1f} s)", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
