"""The ladder's table: per world, its floor, the nearest-first baseline, every learner and the
ceiling, and how much of the nearest-to-ceiling gap each learner closes.

    python -m benchmarks.scripts.ladder_table results/ladder/battery8 [results/ladder/city16 ...]

Reads each study folder's ``summary.csv`` (the agents' held-out rescue rate per seed, the same
in every cell of an agent and seed). Each seed evaluates on its own held-out layouts, so the
*gap closed*, ``(agent - nearest) / (ceiling - nearest)``, is taken seed by seed and then
averaged; it is shown only where the ceiling beats nearest by at least ``MIN_GAP`` (0.02).
The ceiling is ``--ceiling`` (default: ``oracle`` where the study has it, else ``planner``,
exact for the rescue count on deterministic worlds); the city's planner is the best known
plan, with its bound beside it in ``results/benchmarks/ladder_ceilings.md``. Intervals: the
seeded 95% percentile bootstrap over seeds (``benchmarks.stats``), with at least 5 seeds.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import pandas as pd

from benchmarks.stats import MIN_SEEDS_FOR_CI, bootstrap_ci

MIN_GAP = 0.02
FLOOR, BASELINE = "random", "nearest"
PLANNERS = ("oracle", "planner")


def per_seed(folder: Path) -> pd.DataFrame:
    """Agent x seed -> held-out rescue rate."""
    rows = pd.read_csv(folder / "summary.csv")
    rows = rows[rows.status == "ok"].drop_duplicates(["agent", "seed"])
    return rows.pivot(index="seed", columns="agent", values="agent_eval_rescue_rate")


def _fmt(values) -> str:
    values = np.asarray(values, dtype=float)
    values = values[~np.isnan(values)]
    if len(values) >= MIN_SEEDS_FOR_CI:
        point, low, high = bootstrap_ci(values)
        return f"{point:.4f} [{low:.4f}, {high:.4f}]"
    if len(values) > 1:
        return f"{values.mean():.4f} ({values.min():.4f} to {values.max():.4f})"
    return f"{values[0]:.4f}" if len(values) else "—"


def world_rows(folder: Path, ceiling: str | None) -> list[str]:
    rates = per_seed(folder)
    name = folder.name
    ceiling = ceiling or next((p for p in PLANNERS if p in rates), None)
    if ceiling is None or BASELINE not in rates:
        raise ValueError(f"{folder}: the study needs agent {BASELINE!r} and a ceiling "
                         f"({' or '.join(PLANNERS)}); it has {', '.join(rates.columns)}")
    gap = rates[ceiling] - rates[BASELINE]
    show_gap = gap.mean() >= MIN_GAP
    order = [FLOOR, BASELINE] + sorted(c for c in rates if c not in (FLOOR, BASELINE,
                                                                     *PLANNERS)) + [ceiling]
    out = []
    for agent in order:
        if agent not in rates:
            continue
        role = {FLOOR: "floor", BASELINE: "nearest-first", ceiling: "ceiling"}.get(agent,
                                                                                 "learner")
        closed = "—"
        if show_gap and role == "learner":
            closed = _fmt((rates[agent] - rates[BASELINE]) / gap)
        out.append(f"| {name} | {agent} | {role} | {int(rates[agent].notna().sum())} | "
                   f"{_fmt(rates[agent])} | {closed} |")
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("folders", nargs="+", type=Path, help="study folders, one per world")
    ap.add_argument("--ceiling", default=None, help=f"the ceiling agent ({' or '.join(PLANNERS)})")
    args = ap.parse_args(argv)
    lines = ["| world | agent | role | seeds | held-out rescue | gap closed |",
             "|---|---|---|---:|---|---|"]
    try:
        for folder in args.folders:
            if not (folder / "summary.csv").is_file():
                raise ValueError(f"{folder}: no summary.csv (not a finished study folder)")
            lines += world_rows(folder, args.ceiling)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
