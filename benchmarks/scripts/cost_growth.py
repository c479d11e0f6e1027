"""What each world of the ladder costs: stepping, training, planning, extracting, validating.

    python -m benchmarks.scripts.cost_growth --out results/benchmarks/cost_growth

Per world (``dzenv.worlds``), on one core, in CPU seconds of this process: environment steps
per second through the Gymnasium API (``DisasterZoneEnv``, random actions) and through the
vector env (64 worlds, next-step autoreset, the egocentric window that sees the whole grid);
``qtable``'s training seconds per 10,000 episodes on its preset's key (learning alone: the
city preset's table checks, ``select_every``, are in the study's training seconds, not here);
the exact oracle's and
the planner's seconds per held-out layout and the oracle's plan size (the city's oracle is
refused: its plan would not fit); and, from a published study folder of the world where there
is one, the median training, experience, extraction and validation seconds per cell, their
sum over the study (each agent's training once), and each learner's median training seconds
over its seeds (wall time in the study, so beside whatever else ran then). Writes
``cost_growth.md`` (the table) and ``cost_growth.png`` (cost against the number of cells, log
scales) into ``--out``.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from benchmarks.config import resolve
from benchmarks.scripts.ladder_table import BASELINE, FLOOR, PLANNERS
from dzenv.plumbing.files import atomic_path, save_figure
from dzenv.worlds import WORLDS, world

PRESETS = {"thesis": "thesis", "battery8": "battery8", "city16": "city16"}
STUDIES = {"thesis": "results/thesis-v1", "battery8": "results/ladder/battery8",
           "city16": "results/ladder/city16"}


def _cpu(fn) -> float:
    t0 = time.process_time()
    fn()
    return time.process_time() - t0


def gym_rate(cfg, n_steps: int) -> float:
    from dzenv.env import DisasterZoneEnv

    env = DisasterZoneEnv(**cfg.kwargs())
    actions = np.random.default_rng(0).integers(0, 4, n_steps)
    env.reset(seed=0)
    for a in actions[:10]:  # compile outside the clock
        env.step(int(a))
    env.reset(seed=0)

    def play():
        for a in actions:
            _, _, terminated, truncated, _ = env.step(int(a))
            if terminated or truncated:
                env.reset()
    return n_steps / _cpu(play)


def vector_rate(cfg, n_steps: int, n_envs: int = 64) -> float:
    from dzenv.vector import DisasterZoneVectorEnv

    venv = DisasterZoneVectorEnv(cfg, n_envs, radius=cfg.n_rows - 1)
    actions = np.random.default_rng(0).integers(0, 4, (max(n_steps // n_envs, 1), n_envs))
    venv.reset(seed=0)
    for a in actions[:10]:  # compile outside the clock
        venv.step(a)

    def play():
        for a in actions:
            venv.step(a)
    return actions.size / _cpu(play)


def qtable_seconds(name: str, episodes: int) -> float:
    from agents import make_agent

    settings = resolve(PRESETS[name], [], ["qtable"], [])
    params = {**settings.agents["qtable"]["params"], "select_every": 0}
    agent = make_agent("qtable", world(name), seed=0, **params)
    agent.learn(10)  # compile outside the clock
    return _cpu(lambda: agent.learn(episodes)) * 10_000 / episodes


def planning(name: str, layouts: int) -> dict:
    from agents.oracle import OracleAgent, plan_bytes
    from benchmarks.scripts.ceilings import heldout_layouts
    from dzenv.batch import StateBatch

    cfg = world(name)
    out = {"plan_mib": plan_bytes(cfg) / 2**20}
    starts = heldout_layouts(cfg, layouts, 0)
    batch = StateBatch(np.array([g for g, _ in starts]), [p[0] for _, p in starts],
                       [p[1] for _, p in starts], np.full(layouts, cfg.max_battery),
                       np.zeros(layouts, np.int64))
    from agents import make_agent

    planner = make_agent("planner", cfg, seed=0)
    planner.predict(batch[:1])  # compile outside the clock
    planner = make_agent("planner", cfg, seed=0)
    out["planner_s"] = _cpu(lambda: planner.predict(batch)) / layouts
    try:
        oracle = OracleAgent(cfg)
    except ValueError:
        out["oracle_s"] = None
        return out
    oracle.predict(batch[:1])
    oracle = OracleAgent(cfg)
    out["oracle_s"] = _cpu(lambda: oracle.predict(batch)) / layouts
    return out


_TIMES = ("training_seconds", "experience_seconds", "extraction_seconds", "validation_seconds")


def study_costs(folder: Path) -> dict | None:
    """Median seconds per cell of each stage, from a published study folder's summary (an
    agent's training counted once per agent and seed, as the study trains it once)."""
    import pandas as pd

    summary = folder / "summary.csv"
    if not summary.is_file():
        return None
    rows = pd.read_csv(summary)
    out = {k: float(rows[k].median()) for k in _TIMES if k in rows}
    trained = rows.drop_duplicates(["agent", "seed"])
    out["total_s"] = float(trained["training_seconds"].sum() + rows[list(_TIMES[1:])].sum().sum())
    out["cells"] = int(len(rows))
    learners = trained[~trained.agent.isin((FLOOR, BASELINE, *PLANNERS))]
    out["learners"] = {agent: (float(t.training_seconds.median()), int(len(t)))
                       for agent, t in learners.groupby("agent")}
    return out


def table(rows: list[dict]) -> str:
    def f(v, fmt):
        return "—" if v is None else format(v, fmt)

    lines = ["| world | cells | Gym steps/s | vector steps/s (64 worlds) | qtable s per 10k "
             "episodes | oracle s/layout | oracle plan MiB | planner s/layout | study: train / "
             "experience / extract / validate s per cell (median) | study: cells, seconds in "
             "all | study: each learner's training s (median, seeds) |",
             "|---|---:|---:|---:|---:|---:|---:|---:|---|---:|---|"]
    for r in rows:
        s = r.get("study") or {}
        per_cell = " / ".join(f(s.get(k), ".2f") for k in _TIMES) if s else "—"
        total = f"{s['cells']}, {s['total_s']:,.0f}" if s else "—"
        learners = ", ".join(f"{agent} {t:,.0f} ({n})" for agent, (t, n)
                             in s.get("learners", {}).items()) or "—"
        lines.append(f"| {r['world']} | {r['cells']} | {r['gym']:,.0f} | {r['vector']:,.0f} | "
                     f"{r['qtable_s']:.2f} | {f(r['oracle_s'], '.3f')} | "
                     f"{f(r['plan_mib'] if r['oracle_s'] is not None else None, '.1f')} | "
                     f"{r['planner_s']:.4f} | {per_cell} | {total} | {learners} |")
    return "\n".join(lines)


def plot(rows: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cells = [r["cells"] for r in rows]
    fig, ax = plt.subplots(figsize=(6.5, 4.2))
    series = {"us per Gym step": [1e6 / r["gym"] for r in rows],
              "us per vector step": [1e6 / r["vector"] for r in rows],
              "qtable s per 10k episodes": [r["qtable_s"] for r in rows],
              "planner s per layout": [r["planner_s"] for r in rows],
              "oracle s per layout": [r["oracle_s"] for r in rows]}
    for label, ys in series.items():
        xs = [c for c, y in zip(cells, ys, strict=True) if y is not None]
        ax.plot(xs, [y for y in ys if y is not None], marker="o", label=label)
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xticks(cells, [f"{r['world']}\n{c} cells" for c, r in zip(cells, rows, strict=True)])
    ax.minorticks_off()
    ax.set_xlabel("world (grid cells, log scale)")
    ax.set_ylabel("cost (one core, CPU)")
    ax.set_title("What each world of the ladder costs")
    ax.legend(fontsize=8)
    fig.tight_layout()
    save_figure(fig, path, dpi=120)
    plt.close(fig)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--worlds", nargs="+", default=list(WORLDS), help=", ".join(WORLDS))
    ap.add_argument("--steps", type=int, default=50_000, help="Gym API steps per world")
    ap.add_argument("--vector-steps", type=int, default=1_000_000,
                    help="vector env steps per world (all 64 worlds together)")
    ap.add_argument("--episodes", type=int, default=10_000, help="qtable training episodes")
    ap.add_argument("--layouts", type=int, default=20, help="held-out layouts planned")
    ap.add_argument("--out", type=Path, default=Path("results/benchmarks/cost_growth"))
    args = ap.parse_args(argv)
    unknown = [w for w in args.worlds if w not in WORLDS]
    if unknown or min(args.steps, args.vector_steps, args.episodes, args.layouts) < 1:
        print(f"cost_growth: worlds must be among {', '.join(WORLDS)} (got {unknown or 'ok'}) "
              "and every count positive", file=sys.stderr)
        return 2
    rows = []
    for name in args.worlds:
        cfg = world(name)
        print(f"{name}: stepping, training, planning ...", file=sys.stderr, flush=True)
        row = {"world": name, "cells": cfg.n_rows * cfg.n_cols,
               "gym": gym_rate(cfg, args.steps), "vector": vector_rate(cfg, args.vector_steps),
               "qtable_s": qtable_seconds(name, args.episodes),
               **planning(name, args.layouts), "study": study_costs(Path(STUDIES[name]))}
        rows.append(row)
    text = (f"# Cost growth over the ladder's worlds\n\n`python -m benchmarks.scripts."
            f"cost_growth --steps {args.steps} --vector-steps {args.vector_steps} --episodes "
            f"{args.episodes} --layouts {args.layouts}`; one core, CPU seconds of the process; "
            f"vector env with the window that sees the whole grid; planning on held-out "
            f"layouts of seed 0.\n\n{table(rows)}\n")
    args.out.mkdir(parents=True, exist_ok=True)
    with atomic_path(args.out / "cost_growth.md") as tmp:
        tmp.write_text(text)
    plot(rows, args.out / "cost_growth.png")
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
