"""Size-fidelity fronts: every extractor at every rule budget, on a study's trained agents.

    python -m benchmarks.fronts --study results/thesis-v1 --agents qtable ppo \\
        --extractors tree viper rer kmeans-gen --sizes 4 8 16 32 64 128 256

For each (agent, seed) trained in the study folder (``OUT/agents/<preset>/<agent>/seed<k>``),
the agent's experience is collected once, as the study did, and each extractor is fitted with
``max_rules=N`` for every size N, then scored by the study's ``RuleValidator`` on the very
held-out states and episodes of the agent's own evaluation. One JSON row per (agent, extractor,
seed, size) is written atomically under ``OUT/fronts/rows/``, so a rerun resumes; beside it
the rule set itself (``rulesN.ruleset.json``, the format of a cell's ``rules.json``), for
``benchmarks.play`` and ``benchmarks.scripts.stability --fronts``. The summary
(``fronts.csv``: mean and bootstrap interval over seeds), the plots (per agent: weighted
fidelity and the rule policy's rescue rate as a share of the agent's, against rules) and
``fronts.md`` (the smallest rule set reaching weighted fidelity 0.95 and rescue 0.90x the
agent's) are rewritten from every row at the end.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd

from benchmarks.config import HarnessError, resolve
from benchmarks.stats import bootstrap_ci
from dzenv.plumbing.files import atomic_write, save_figure
from dzenv.plumbing.plugins import PluginLoadError

FIDELITY_GOAL = 0.95
RESCUE_GOAL = 0.90
# The rule budgets the goals come with (issue 10): rescue with 16 rules, fidelity with 64.
RESCUE_BUDGET, FIDELITY_BUDGET = 16, 64
DEFAULT_SIZES = (4, 8, 16, 32, 64, 128, 256)
ROW_KEYS = ("valid_pct", "obstacle_pct", "static_pct", "valid_pct_reachable",
            "reachable_pairs_pct", "fidelity", "fidelity_weighted",
            "coverage", "rules_rescue_rate", "rules_default_pct", "rules_fallback_rescue_rate",
            "agent_rescue_rate", "n_rules", "n_conditions", "extraction_seconds",
            "agent_valid_pct", "agent_valid_pct_reachable", "fidelity_ceiling")


def _write_json(path: Path, obj) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write(path, [json.dumps(obj, indent=1, default=float)])


def _row_path(out: Path, agent: str, extractor: str, seed: int, size: int) -> Path:
    return out / "rows" / agent / extractor / f"seed{seed}" / f"rules{size}.json"


def ruleset_path(out: Path, agent: str, extractor: str, seed: int, size: int) -> Path:
    """Where a front keeps the rule set of one row (rows written before it have none)."""
    return _row_path(out, agent, extractor, seed, size).with_suffix(".ruleset.json")


def run_fronts(study: Path, preset: str, agents: list[str], extractors: list[str],
               sizes: list[int], seeds: list[int], overrides: list[str], out: Path,
               progress: bool = True) -> pd.DataFrame:
    """Fit and score every missing row; returns all rows in ``out`` as a DataFrame."""
    from agents import load_agent
    from dzenv.config import EnvConfig
    from extractors import make_extractor
    from extractors.experience import collect_experience
    from extractors.formats import write_rules_json
    from extractors.validator import RuleValidator

    config = resolve(preset, overrides, agents, extractors)
    env_config = EnvConfig(**config.env)
    todo = [(a, s) for a in agents for s in seeds
            if any(not _row_path(out, a, e, s, n).is_file() for e in extractors for n in sizes)]
    for k, (agent_name, seed) in enumerate(todo):
        folder = study / "agents" / preset / agent_name / f"seed{seed}" / "agent"
        if not folder.is_dir():
            raise HarnessError(f"{folder} holds no trained agent: run the study for "
                               f"--agent {agent_name} --seeds {seed} first")
        agent = load_agent(folder)
        experience = collect_experience(agent, env_config, seed=seed, **config.experience)
        validator = RuleValidator(env_config, seed=seed, **config.validator)
        agent_eval = validator.agent_evaluation(agent)
        for ext in extractors:
            for size in sizes:
                path = _row_path(out, agent_name, ext, seed, size)
                if path.is_file():
                    continue
                params = {**config.extractors[ext], "max_rules": int(size)}
                t0 = time.perf_counter()
                ruleset = make_extractor(ext, **params).fit(experience).rules_
                seconds = time.perf_counter() - t0
                rec = validator.score(ruleset, agent, experience, seconds)
                # The rule set before its row: a row on disk means both are.
                path.parent.mkdir(parents=True, exist_ok=True)
                write_rules_json(ruleset, ruleset_path(out, agent_name, ext, seed, size))
                row = {"agent": agent_name, "extractor": ext, "seed": seed, "max_rules": size,
                       "vocabulary": ruleset.vocabulary,
                       **{key: rec.get(key, float("nan")) for key in ROW_KEYS},
                       "agent_rescue_rate": agent_eval["rescue_rate"]}
                _write_json(path, row)
                if progress:
                    print(f"[{k + 1}/{len(todo)}] {agent_name} seed {seed} {ext} <= {size}: "
                          f"{row['n_rules']} rules, weighted fidelity "
                          f"{row['fidelity_weighted']:.3f}, rules rescue "
                          f"{row['rules_rescue_rate']:.3f} (agent "
                          f"{row['agent_rescue_rate']:.3f})", file=sys.stderr, flush=True)
    return read_rows(out)


def read_rows(out: Path) -> pd.DataFrame:
    rows = [json.loads(p.read_text()) for p in sorted((out / "rows").rglob("rules*.json"))
            if not p.name.endswith(".ruleset.json")]
    return pd.DataFrame(rows)


def summarise(rows: pd.DataFrame) -> pd.DataFrame:
    """Mean and bootstrap interval over seeds per (agent, extractor, max_rules)."""
    rows = rows.assign(rescue_share=rows["rules_rescue_rate"] / rows["agent_rescue_rate"])
    out = []
    for (agent, ext, size), g in rows.groupby(["agent", "extractor", "max_rules"]):
        rec = {"agent": agent, "extractor": ext, "max_rules": int(size), "n_seeds": len(g),
               # Rows written before vocabularies had names are symbolic.
               "vocabulary": ", ".join(sorted(set(g["vocabulary"].fillna("symbolic"))))
               if "vocabulary" in g else "symbolic"}
        for key in ("n_rules", "fidelity", "fidelity_weighted", "rules_rescue_rate",
                    "rescue_share", "agent_rescue_rate", "valid_pct", "valid_pct_reachable",
                    "rules_default_pct", "agent_valid_pct", "agent_valid_pct_reachable",
                    "fidelity_ceiling"):
            # Rows written before a key existed read NaN.
            values = g[key].to_numpy(dtype=float) if key in g else np.full(len(g), np.nan)
            _, lo, hi = bootstrap_ci(values, seed=0)
            rec.update({key: float(np.nanmean(values)), f"{key}_lo": lo, f"{key}_hi": hi})
        out.append(rec)
    return pd.DataFrame(out).sort_values(["agent", "extractor", "max_rules"])


def smallest(summary: pd.DataFrame, key: str, goal: float) -> pd.DataFrame:
    """Per (agent, extractor), the fewest mean rules whose mean ``key`` reaches ``goal``."""
    hit = summary[summary[key] >= goal].sort_values("n_rules")
    return hit.groupby(["agent", "extractor"], as_index=False).first()


def plot_fronts(summary: pd.DataFrame, path: Path) -> Path:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    agents = sorted(summary["agent"].unique())
    extractors = sorted(summary["extractor"].unique())
    colours = dict(zip(extractors, [f"C{i}" for i in range(len(extractors))], strict=True))
    fig = Figure(figsize=(10, 3.6 * len(agents)))
    FigureCanvasAgg(fig)
    panels = (("fidelity_weighted", "weighted fidelity", FIDELITY_GOAL),
              ("rescue_share", "rules rescue / agent rescue", RESCUE_GOAL))
    for i, agent in enumerate(agents):
        for j, (key, label, goal) in enumerate(panels):
            ax = fig.add_subplot(len(agents), 2, 2 * i + j + 1)
            for ext in extractors:
                g = summary[(summary["agent"] == agent) & (summary["extractor"] == ext)]
                if g.empty:
                    continue
                g = g.sort_values("n_rules")
                ax.plot(g["n_rules"], g[key], marker="o", color=colours[ext], label=ext)
                ax.fill_between(g["n_rules"], g[f"{key}_lo"], g[f"{key}_hi"],
                                color=colours[ext], alpha=0.15)
            ax.axhline(goal, color="grey", linestyle="--", linewidth=1)
            ax.set_xscale("log", base=2)
            ax.set_xlabel("rules (mean over seeds)")
            ax.set_ylabel(label)
            n = int(summary[summary["agent"] == agent]["n_seeds"].min())
            ax.set_title(f"{agent}: {label} ({n} seed{'s' if n != 1 else ''})", fontsize=10)
    # One legend beneath the panels: inside an axes it covered the fronts.
    handles, labels = fig.axes[0].get_legend_handles_labels() if fig.axes else ([], [])
    fig.legend(handles, labels, loc="lower center", ncol=max(len(labels), 1), fontsize=9,
               frameon=False)
    fig.tight_layout(rect=(0, 0.05 if len(agents) == 1 else 0.03, 1, 1))
    path.parent.mkdir(parents=True, exist_ok=True)
    return save_figure(fig, path, dpi=110)


def write_summary(rows: pd.DataFrame, out: Path, command: str) -> pd.DataFrame:
    summary = summarise(rows)
    atomic_write(out / "fronts.csv", [summary.to_csv(index=False)])
    plot_fronts(summary, out / "fronts.png")
    lines = [f"# Size-fidelity fronts\n\n`{command}`\n",
             "Per agent and extractor, mean over seeds (95% bootstrap interval in fronts.csv) "
             "at each rule budget `max_rules`. *Weighted fidelity* is agreement with the agent "
             "on its held-out states, each weighted by the agent's gap between its best and "
             "worst action value (VIPER's l(s); for PPO the log-probability gap), so near-ties "
             "do not count; *rescue share* is the rule policy's rescue rate (rules alone, the "
             "default rule deciding where no other rule fires) over the agent's own, on the "
             "same held-out episodes.\n",
             "![fronts](fronts.png)\n"]
    for key, goal, heading in (
            ("fidelity_weighted", FIDELITY_GOAL, f"weighted fidelity {FIDELITY_GOAL}"),
            ("rescue_share", RESCUE_GOAL, f"rescue {RESCUE_GOAL}x the agent's")):
        lines.append(f"## Smallest rule set reaching {heading}\n")
        best = smallest(summary, key, goal)
        if best.empty:
            lines.append("None reaches it.")
        else:
            lines.append("| agent | extractor | max_rules | rules | weighted fidelity | "
                         "rescue share | valid % | valid % where a survivor is reachable |\n"
                         "|---|---|---|---|---|---|---|---|")
            for r in best.itertuples():
                lines.append(f"| {r.agent} | {r.extractor} | {r.max_rules} | {r.n_rules:.1f} | "
                             f"{r.fidelity_weighted:.3f} | {r.rescue_share:.3f} | "
                             f"{r.valid_pct:.1f} | {r.valid_pct_reachable:.1f} |")
        lines.append("")
    lines += goals_section(summary)
    lines.append("## Every point\n\n*valid % reachable*: where a survivor is reachable, the "
                 "rules' and (after the slash) the agent's own on the same states.\n\n"
                 "| agent | extractor | vocabulary | max_rules | rules | fidelity | "
                 "weighted fidelity | rules rescue | agent rescue | rescue share | valid % | "
                 "valid % reachable | default % | seeds |\n"
                 "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for r in summary.itertuples():
        lines.append(f"| {r.agent} | {r.extractor} | {r.vocabulary} | {r.max_rules} | "
                     f"{r.n_rules:.1f} | {r.fidelity:.3f} | {r.fidelity_weighted:.3f} | "
                     f"{r.rules_rescue_rate:.3f} | {r.agent_rescue_rate:.3f} | "
                     f"{r.rescue_share:.3f} | {r.valid_pct:.1f} | "
                     f"{r.valid_pct_reachable:.1f} / {r.agent_valid_pct_reachable:.1f} | "
                     f"{r.rules_default_pct:.1f} | {r.n_seeds} |")
    atomic_write(out / "fronts.md", ["\n".join(lines) + "\n"])
    return summary


def goals_section(summary: pd.DataFrame) -> list[str]:
    """Per agent and extractor, the best point within each rule budget of the goals: rescue
    share with at most 16 rules, weighted fidelity with at most 64, and their validity."""
    lines = [f"## Within the goals' budgets (rescue share at <= {RESCUE_BUDGET} rules, weighted "
             f"fidelity at <= {FIDELITY_BUDGET})\n",
             "| agent | extractor | best rescue share (max_rules) | its valid % | best weighted "
             "fidelity (max_rules) | its valid % | its valid % where reachable |\n"
             "|---|---|---|---|---|---|---|"]
    for (agent, ext), g in summary.groupby(["agent", "extractor"]):
        small = g[g["max_rules"] <= RESCUE_BUDGET]
        mid = g[g["max_rules"] <= FIDELITY_BUDGET]
        if small.empty or mid.empty:
            continue
        r = small.loc[small["rescue_share"].idxmax()]
        f = mid.loc[mid["fidelity_weighted"].idxmax()]
        lines.append(f"| {agent} | {ext} | {r.rescue_share:.3f} ({r.max_rules}) | "
                     f"{r.valid_pct:.1f} | {f.fidelity_weighted:.3f} ({f.max_rules}) | "
                     f"{f.valid_pct:.1f} | {f.valid_pct_reachable:.1f} |")
    return lines + [""]


def _positive(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {value}")
    return value


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.fronts",
                                description=__doc__.splitlines()[0])
    p.add_argument("--study", type=Path, required=True,
                   help="study folder whose agents/ holds the trained agents")
    p.add_argument("--preset", default="thesis", help="the study's preset (default thesis)")
    p.add_argument("--agents", nargs="+", required=True, help="agents trained in the study")
    p.add_argument("--extractors", nargs="+", default=["tree", "viper", "rer", "kmeans-gen"])
    p.add_argument("--sizes", nargs="+", type=_positive, default=list(DEFAULT_SIZES),
                   help="rule budgets max_rules (default 4 8 16 32 64 128 256)")
    p.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2, 3, 4])
    p.add_argument("--set", dest="overrides", action="extend", nargs="+", default=[],
                   metavar="KEY=VALUE", help="the study's --set overrides, the same way")
    p.add_argument("--out", type=Path, default=None,
                   help="where the fronts go (default STUDY/fronts)")
    p.add_argument("--quiet", action="store_true", help="no per-row progress lines")
    args = p.parse_args(argv)
    out = args.out or args.study / "fronts"
    command = "python -m benchmarks.fronts " + " ".join(argv if argv is not None
                                                         else sys.argv[1:])
    try:
        rows = run_fronts(args.study, args.preset, args.agents, args.extractors, args.sizes,
                          args.seeds, args.overrides, out, progress=not args.quiet)
    except (HarnessError, ValueError, PluginLoadError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    summary = write_summary(rows, out, command)
    print(f"{len(rows)} rows, {len(summary)} points -> {out / 'fronts.md'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
