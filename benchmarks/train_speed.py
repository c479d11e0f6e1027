"""Training speed of the compiled ``qtable`` learner against the plain-Python reference.

    python -m benchmarks.train_speed                       # the thesis run, both rule sets
    python -m benchmarks.train_speed --episodes 100000 --rules v1 --reference-episodes 5000

The thesis's run: 1,000,500 episodes on a 4x4 grid, 5 obstacles, 4 survivors, 2 chargers,
battery 20, 100 steps. Each rule set is timed in a fresh process, so that its peak memory
(``ru_maxrss``) is its own; compilation is done (and cached) before the clock starts.
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import time

THESIS_EPISODES = 1_000_500


def _measure(rules: str, episodes: int, reference_episodes: int, seed: int) -> dict:
    from agents.qtable import QTableAgent
    from agents.qtable_reference import train_reference
    from dzenv.config import EnvConfig

    cfg = EnvConfig(rules=rules)
    QTableAgent(cfg, seed=seed).learn(10)  # compile / load the numba cache off the clock
    base_rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    agent = QTableAgent(cfg, seed=seed)
    t0 = time.perf_counter()
    curve = agent.learn(episodes)
    seconds = time.perf_counter() - t0
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    steps = int(curve["steps"].sum())
    out = {"rules": rules, "faithful": agent.faithful, "episodes": episodes, "steps": steps,
           "seconds": seconds, "steps_per_s": steps / seconds, "episodes_per_s":
           episodes / seconds, "distinct_states": agent.n_states,
           "peak_rss_mib": peak / 1024, "process_rss_before_mib": base_rss / 1024,
           "mean_rescued_last_10k": float(curve["rescued"].tail(10_000).mean())}
    if reference_episodes:
        t0 = time.perf_counter()
        _, ref = train_reference(cfg, reference_episodes, seed=seed, faithful=agent.faithful)
        ref_seconds = time.perf_counter() - t0
        out["reference_episodes"] = reference_episodes
        out["reference_steps_per_s"] = int(ref["steps"].sum()) / ref_seconds
        out["speedup"] = out["steps_per_s"] / out["reference_steps_per_s"]
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=THESIS_EPISODES)
    ap.add_argument("--rules", choices=["v1", "thesis", "both"], default="both")
    ap.add_argument("--reference-episodes", type=int, default=20_000,
                    help="episodes for the plain-Python reference (0 skips it)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", action="store_true", help="print one JSON record per rule set")
    ap.add_argument("--_child", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.episodes < 1 or args.reference_episodes < 0:
        print("train_speed: --episodes must be >= 1 and --reference-episodes >= 0",
              file=sys.stderr)
        return 2
    if args._child:
        print(json.dumps(_measure(args.rules, args.episodes, args.reference_episodes,
                                  args.seed)))
        return 0
    for rules in (["v1", "thesis"] if args.rules == "both" else [args.rules]):
        cmd = [sys.executable, "-m", "benchmarks.train_speed", "--_child", "--rules", rules,
               "--episodes", str(args.episodes), "--reference-episodes",
               str(args.reference_episodes), "--seed", str(args.seed)]
        rec = json.loads(subprocess.run(cmd, check=True, capture_output=True,
                                        text=True).stdout.strip().splitlines()[-1])
        if args.json:
            print(json.dumps(rec))
            continue
        print(f"rules={rec['rules']} faithful={rec['faithful']}: {rec['episodes']:,} episodes, "
              f"{rec['steps']:,} steps in {rec['seconds']:.2f} s = "
              f"{rec['steps_per_s'] / 1e6:.2f} M steps/s, {rec['episodes_per_s']:,.0f} "
              f"episodes/s; {rec['distinct_states']:,} states; peak RSS "
              f"{rec['peak_rss_mib']:,.0f} MiB (process before training "
              f"{rec['process_rss_before_mib']:,.0f} MiB)")
        if "reference_steps_per_s" in rec:
            print(f"  reference (plain Python, {rec['reference_episodes']:,} episodes): "
                  f"{rec['reference_steps_per_s']:,.0f} steps/s; compiled/reference = "
                  f"{rec['speedup']:,.0f}x")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
