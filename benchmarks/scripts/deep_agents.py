"""Train one SB3 agent (``dqn`` or ``ppo``) on the thesis preset's layout sizes (or a world of
the ladder, ``--world``), then evaluate it greedy (``predict``) and sampled (``sample_actions``:
PPO's distribution, DQN epsilon 0.05) on the held-out layouts of ``evaluate_policy(...,
seed=SEED)``. Prints one JSON line with the training seconds (wall and process CPU: on a
shared machine the CPU time is the one-core figure).

    NUMBA_NUM_THREADS=1 python -m benchmarks.scripts.deep_agents ppo --steps 1000000 --seed 0
    python -m benchmarks.scripts.deep_agents dqn --steps 100000 --set batch_size=128
    python -m benchmarks.scripts.deep_agents ppo --world battery8 --steps 500000 \
        --episodes 200 --env reward_rescue=3401 --set radius=7 reward_scale=0.0003
"""

from __future__ import annotations

import argparse
import json
import sys
import time


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("agent", choices=("dqn", "ppo"))
    parser.add_argument("--steps", type=int, required=True, help="training budget (env steps)")
    parser.add_argument("--seed", type=int, default=0, help="training and evaluation seed")
    parser.add_argument("--episodes", type=int, default=1000, help="held-out episodes")
    parser.add_argument("--rules", default="v1")
    parser.add_argument("--world", default=None,
                        help="a world of dzenv.worlds (default: the thesis's, under --rules)")
    parser.add_argument("--env", action="extend", nargs="+", default=[], metavar="KEY=JSON",
                        help="an environment setting over the world's, e.g. reward_rescue=3401")
    parser.add_argument("--set", action="extend", nargs="+", default=[], metavar="KEY=JSON",
                        help="an agent parameter, e.g. --set 'net_arch=[128, 128]'")
    args = parser.parse_args(argv)
    params, env = {}, {}
    for flag, items, into in (("--set", args.set, params), ("--env", args.env, env)):
        for item in items:
            key, sep, value = item.partition("=")
            try:
                if not sep:
                    raise ValueError("no '='")
                into[key] = json.loads(value)
            except ValueError as exc:
                print(f"deep_agents: {flag} {item!r} must be KEY=JSON ({exc})", file=sys.stderr)
                return 2
    import numpy as np
    import torch

    from agents import make_agent
    from benchmarks.config import check_section, env_defaults
    from dzenv.config import EnvConfig
    from dzenv.evaluate import evaluate_policy
    from dzenv.worlds import world

    torch.set_num_threads(1)
    try:  # a HarnessError (an unknown or mistyped --env setting) is a ValueError
        cfg = EnvConfig(rules=args.rules) if args.world is None else world(args.world)
        cfg = cfg.replace(**check_section("env", env, env_defaults())) if env else cfg
        agent = make_agent(args.agent, cfg, seed=args.seed, **params)
        wall, cpu = time.perf_counter(), time.process_time()
        curve = agent.learn(args.steps)
        wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
        greedy = evaluate_policy(agent.predict, cfg, args.episodes, seed=args.seed)
        rng = np.random.default_rng(args.seed)
        sampled = evaluate_policy(lambda s: agent.sample_actions(s, rng), cfg, args.episodes,
                                  seed=args.seed)
    except ValueError as exc:
        print(f"deep_agents: {exc}", file=sys.stderr)
        return 2
    print(json.dumps({
        "agent": args.agent, "world": args.world or "thesis", "env": env, "seed": args.seed,
        "steps": args.steps, "params": params,
        "train_s": round(wall, 1), "cpu_s": round(cpu, 1),
        "greedy_rescue": round(greedy["rescue_rate"], 4),
        "greedy_return": round(greedy["mean_return"], 2),
        "greedy_battery_death_rate": round(greedy["battery_death_rate"], 4),
        "sampled_rescue": round(sampled["rescue_rate"], 4),
        "sampled_return": round(sampled["mean_return"], 2),
        "train_episodes": len(curve),
        "last_2000_rescued": round(float(curve.tail(2000)["rescued"].mean()), 3),
    }), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
