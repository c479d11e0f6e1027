"""Training throughput of each library's agents on one world: environment steps per second of
wall time and of CPU time, one process, one torch thread, the preset's parameters.

    python -m benchmarks.scripts.library_speed --preset thesis-matched \\
        --agents ppo torchrl-ppo rllib-ppo dqn torchrl-dqn rllib-dqn --steps 50000

Each agent trains ``--steps`` steps from scratch in this process (``--steps-rllib`` for
RLlib's, which are slower), after an untimed warm-up training of 1,000 steps that imports and
compiles what every training of a process shares; the rest of a training's start (building
networks, RLlib's algorithm, DQN's random steps before learning) counts, as it does in a
study. An agent whose library is not installed is reported as such.
"""

from __future__ import annotations

import argparse
import sys
import time

WARM_UP = 1_000


def measure(name: str, preset: str, steps: int) -> dict:
    from agents import agent_class, make_agent
    from benchmarks.config import get_preset, preset_env
    from dzenv.config import EnvConfig

    cls = agent_class(name)
    if cls.missing():
        return {"agent": name, "note": f"not installed ({cls.install})"}
    params = {k: v for k, v in get_preset(preset).get("agents", {}).get(name, {}).items()
              if k != "budget"}
    config = EnvConfig(**preset_env(preset))
    # Untimed: the imports and compiled code every training of the process shares (and, for
    # RLlib, the local Ray instance), which a study pays once a worker.
    make_agent(name, config, seed=1, **params).learn(WARM_UP)
    agent = make_agent(name, config, seed=0, **params)
    wall, cpu = time.perf_counter(), time.process_time()
    agent.learn(steps)
    wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
    return {"agent": name, "steps": steps, "wall_s": wall, "cpu_s": cpu,
            "steps_per_wall_s": steps / wall, "steps_per_cpu_s": steps / cpu, "note": ""}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--preset", default="thesis-matched")
    parser.add_argument("--agents", nargs="+",
                        default=["ppo", "torchrl-ppo", "rllib-ppo", "dqn", "torchrl-dqn",
                                 "rllib-dqn"])
    parser.add_argument("--steps", type=int, default=50_000)
    parser.add_argument("--steps-rllib", type=int, default=20_000)
    args = parser.parse_args(argv)
    from agents import available_agents

    unknown = [a for a in args.agents if a not in available_agents()]
    if unknown or args.steps < 1 or args.steps_rllib < 1:
        print(f"error: unknown agents {unknown} (allowed: {', '.join(available_agents())}) "
              f"or a budget below 1", file=sys.stderr)
        return 2
    print(f"preset {args.preset}; one process, one torch thread\n")
    print("| agent | steps | wall s | CPU s | steps / wall s | steps / CPU s | note |")
    print("|---|---|---|---|---|---|---|")
    for name in args.agents:
        steps = args.steps_rllib if name.startswith("rllib-") else args.steps
        r = measure(name, args.preset, steps)
        if r["note"]:
            print(f"| {name} | | | | | | {r['note']} |", flush=True)
            continue
        print(f"| {name} | {r['steps']} | {r['wall_s']:.1f} | {r['cpu_s']:.1f} | "
              f"{r['steps_per_wall_s']:.0f} | {r['steps_per_cpu_s']:.0f} | |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
