"""The library comparison: one row per (algorithm, library) of a study, beside its floor, its
nearest-first baseline and its ceiling, with each library's rescue difference to the best
library of its algorithm, paired by seed.

    python -m benchmarks.scripts.libraries --study results/libraries-thesis-matched \\
        --baseline results/thesis-v2 --out results/libraries-thesis-matched/libraries.md

Agents are grouped by algorithm from their names (``ppo``, ``torchrl-ppo``, ``rllib-ppo``: the
library is the prefix, none for Stable-Baselines3). ``--baseline`` is a study of the same
preset with ``random``, ``nearest`` and ``oracle`` (the same held-out layouts, which a preset's
validator seeds fix): their rescue rates and returns are the floor, the baseline and the
ceiling, and normalise the return, (return - random) / (oracle - random). Where the world has
no oracle, its ``planner`` is the rescue ceiling and the return is not normalised. The
difference to the best library gets a 95% bootstrap interval from 5 paired seeds, and
Student's t interval from 2 to 4 (``benchmarks.stats.t_interval``):

    python -m benchmarks.scripts.libraries --study results/libraries-battery8-matched \
        --baseline results/ladder/battery8
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import pandas as pd

from benchmarks.stats import bootstrap_ci, t_interval
from benchmarks.verdict import Difference, paired_difference, paired_differences

LIBRARIES = {"": "Stable-Baselines3", "torchrl-": "TorchRL", "rllib-": "RLlib"}


def library_of(agent: str) -> tuple[str, str]:
    """(algorithm, library) of an agent name."""
    for prefix, library in sorted(LIBRARIES.items(), key=lambda kv: -len(kv[0])):
        if prefix and agent.startswith(prefix):
            return agent[len(prefix):], library
    return agent, LIBRARIES[""]


def _per_agent(summary: pd.DataFrame, column: str) -> dict[str, pd.Series]:
    ok = summary[summary["status"] == "ok"]
    return {a: g.drop_duplicates("seed").set_index("seed")[column]
            for a, g in ok.groupby("agent")}


def _budgets(study: Path) -> dict[str, int]:
    """Each agent's training budget, from its cells' config.json."""
    import json

    out = {}
    for path in sorted(study.glob("cells/*/*/*/seed*/config.json")):
        agent = json.loads(path.read_text())["settings"]["agent"]
        out.setdefault(agent["name"], agent["budget"])
    return out


def curve_rescue(curve: pd.DataFrame, n_survivors: int, seconds: float, at: float,
                 window: float = 0.1) -> float:
    """The rescue rate of the training episodes that ended in the last ``window`` of the first
    ``at`` seconds of a training that took ``seconds``; an episode's end time is taken as
    proportional to the environment steps before it (a training's steps per second are about
    constant once it learns)."""
    if curve.empty or seconds <= 0:
        return math.nan
    ended = curve["steps"].cumsum().to_numpy() / curve["steps"].sum() * seconds
    return _rescue_before(curve, n_survivors, ended, at, window)


def curve_rescue_at_steps(curve: pd.DataFrame, n_survivors: int, at: int,
                          window: float = 0.1) -> float:
    """``curve_rescue`` by environment steps: the episodes that ended in the last ``window`` of
    the first ``at`` steps (NaN where the finished episodes do not reach into that window; the
    episodes still running when a training stops are not in its curve)."""
    if curve.empty or curve["steps"].sum() <= (1 - window) * at:
        return math.nan
    return _rescue_before(curve, n_survivors, curve["steps"].cumsum().to_numpy(), at, window)


def _rescue_before(curve, n_survivors, ended, at, window) -> float:
    pick = (ended > (1 - window) * at) & (ended <= at)
    if not pick.any():
        return math.nan
    return float(curve["rescued"].to_numpy()[pick].sum() / (n_survivors * pick.sum()))


def _curves(study: Path, agent: str, preset: str) -> list[tuple[pd.DataFrame, int, float]]:
    """(curve, survivors, training seconds) of each trained seed of ``agent``, from its
    curve.csv and training.json; none where a published study left the curves local
    (.gitignore's size budget)."""
    import json

    out = []
    for folder in sorted((study / "agents" / preset / agent).glob("seed*")):
        if not (folder / "curve.csv").is_file() or not (folder / "training.json").is_file():
            continue
        training = json.loads((folder / "training.json").read_text())
        out.append((pd.read_csv(folder / "curve.csv"),
                    int(training["settings"]["env"].get("n_survivors", 4)),
                    float(training["training_seconds"])))
    return out


def _mean_curve_rescue(curves: list, at: float, by: str = "seconds") -> float:
    """The mean over seeds of ``curve_rescue`` at ``at`` seconds (``by="steps"``:
    ``curve_rescue_at_steps`` at ``at`` steps); NaN without curves or without ``at``."""
    if pd.isna(at):
        return math.nan
    rates = [curve_rescue(c, n, sec, at) if by == "seconds" else
             curve_rescue_at_steps(c, n, int(at)) for c, n, sec in curves]
    return float(pd.Series(rates, dtype=float).mean()) if rates else math.nan


def _ci(values: pd.Series) -> str:
    mean, low, high = bootstrap_ci(values.to_numpy(dtype=float))
    if len(values) < 2:
        return f"{mean:.4f}"
    return f"{mean:.4f} [{low:.4f}, {high:.4f}]"


def comparison(study: Path, baseline: Path | None,
               algorithms: tuple[str, ...] = ("ppo", "dqn")) -> tuple[pd.DataFrame, dict]:
    summary = pd.read_csv(study / "summary.csv")
    ok = summary[summary["status"] == "ok"]
    refs = {}
    if baseline is not None:
        base = pd.read_csv(baseline / "summary.csv")
        base = base[base["status"] == "ok"]
        # ``planner``: the rescue ceiling of a world without an oracle (battery8's); it plays
        # for rescues, not return, so returns are normalised against the oracle alone.
        for who in ("random", "nearest", "oracle", "planner"):
            rows = base[base["agent"] == who].drop_duplicates("seed")
            if len(rows):
                refs[who] = {"rescue": rows["agent_rescue_rate"].mean(),
                             "return": rows["agent_mean_return"].mean()}
    rescue = _per_agent(summary, "agent_rescue_rate")
    budgets = _budgets(study)
    rows = []
    for agent, cells in ok.groupby("agent"):
        algorithm, library = library_of(agent)
        if algorithm not in algorithms:
            continue
        seeds = cells.drop_duplicates("seed")
        budget = budgets.get(agent)
        ret = seeds["agent_mean_return"].mean()
        normalised = math.nan
        if "random" in refs and "oracle" in refs:
            span = refs["oracle"]["return"] - refs["random"]["return"]
            normalised = (ret - refs["random"]["return"]) / span
        best_rules = cells.groupby("seed")["fidelity_weighted"].max()
        rows.append({
            "algorithm": algorithm, "library": library, "agent": agent, "seeds": len(seeds),
            "rescue": _ci(seeds["agent_rescue_rate"]),
            "rescue_mean": seeds["agent_rescue_rate"].mean(),
            "exploring_rescue": seeds["agent_explore_rescue_rate"].mean(),
            "return": ret, "normalised_return": normalised,
            "training_s": seeds["training_seconds"].mean(),
            "budget": budget,
            "steps_per_s": (budget / seeds["training_seconds"]).mean() if budget else math.nan,
            "best_rules_fidelity_weighted": best_rules.mean(),
            "rules_rescue": cells["rules_rescue_rate"].mean()})
    table = pd.DataFrame(rows)
    # At equal wall-clock time: each library's training curve when the fastest library of its
    # algorithm had finished (and, to compare like with like, each at its own end).
    table["equal_time_s"] = table.groupby("algorithm")["training_s"].transform("min")
    # And at equal steps, where a library was trained on less (one too slow for the budget).
    table["equal_steps"] = table.groupby("algorithm")["budget"].transform("min")
    presets = ok.drop_duplicates("agent").set_index("agent")["preset"].to_dict()
    for i, row in table.iterrows():
        curves = _curves(study, row["agent"], presets[row["agent"]])
        table.loc[i, "curve_rescue_at_equal_time"] = _mean_curve_rescue(curves,
                                                                        row["equal_time_s"])
        table.loc[i, "curve_rescue_at_end"] = _mean_curve_rescue(curves, row["training_s"])
        table.loc[i, "curve_rescue_at_equal_steps"] = _mean_curve_rescue(
            curves, row["equal_steps"], by="steps")
    diffs = []
    for _, row in table.iterrows():
        group = table[table["algorithm"] == row["algorithm"]]
        best = group.loc[group["rescue_mean"].idxmax(), "agent"]
        if best == row["agent"]:
            diffs.append("best")
            continue
        d = paired_difference(rescue[row["agent"]], rescue[best])
        how = ""
        if math.isnan(d.low) and d.n_seeds >= 2:
            # Too few seeds for the bootstrap: Student's t on the paired differences.
            _, low, high = t_interval(paired_differences(rescue[row["agent"]], rescue[best]))
            d = Difference(d.mean, low, high, d.n_seeds)
            how = f", t interval over {d.n_seeds} seeds"
        if math.isnan(d.low):  # too few paired seeds for any interval
            diffs.append(f"{d.mean:+.4f} vs {best}: too few seeds for an interval")
            continue
        verdict = "includes 0" if not (d.low > 0 or d.high < 0) else "excludes 0"
        diffs.append(f"{d.mean:+.4f} [{d.low:+.4f}, {d.high:+.4f}] vs {best}: "
                     f"{verdict}{how}")
    table["difference_to_best"] = diffs
    return table.sort_values(["algorithm", "library"]).reset_index(drop=True), refs


def per_seed(study: Path, agents: list[str]) -> pd.DataFrame:
    """Greedy rescue of each agent by seed (rows: agents, columns: seeds)."""
    rescue = _per_agent(pd.read_csv(study / "summary.csv"), "agent_rescue_rate")
    return pd.DataFrame({a: rescue[a] for a in agents if a in rescue}).T.sort_index(axis=1)


def markdown(table: pd.DataFrame, refs: dict, study: Path) -> str:
    lines = [f"# Libraries compared: {study}", ""]
    if refs:
        lines.append("Floor, baseline and ceiling (greedy rescue; mean return): " + "; ".join(
            f"{who} {r['rescue']:.4f} ({r['return']:.2f})" for who, r in refs.items()) + ".")
        lines.append("")
    cols = ["algorithm", "library", "seeds", "budget", "rescue", "difference_to_best",
            "exploring_rescue", "return", "normalised_return", "training_s", "steps_per_s",
            "best_rules_fidelity_weighted", "rules_rescue", "equal_time_s",
            "curve_rescue_at_equal_time", "curve_rescue_at_end", "equal_steps",
            "curve_rescue_at_equal_steps"]
    lines.append("| " + " | ".join(cols) + " |")
    lines.append("|" + "---|" * len(cols))
    for _, row in table.iterrows():
        cells = []
        for c in cols:
            v = row[c]
            if c in ("budget", "equal_steps"):
                cells.append("" if pd.isna(v) else f"{int(v):,}")
                continue
            cells.append(f"{v:.4f}" if isinstance(v, float) and c not in (
                "training_s", "steps_per_s", "return", "equal_time_s") else
                f"{v:.1f}" if isinstance(v, float) else str(v))
        lines.append("| " + " | ".join(cells) + " |")
    seeds = per_seed(study, list(table["agent"]))
    lines += ["", "Greedy rescue by seed (the same held-out layouts in every row):", "",
              "| agent | " + " | ".join(f"seed {s}" for s in seeds.columns) + " |",
              "|---|" + "---|" * len(seeds.columns)]
    for agent, row in seeds.iterrows():
        lines.append(f"| {agent} | " + " | ".join(
            "" if pd.isna(v) else f"{v:.4f}" for v in row) + " |")
    lines += ["", "rescue: greedy held-out rescue rate, mean over seeds [95% bootstrap interval]; "
              "difference_to_best: paired by seed, to the library of the same algorithm with "
              "the highest mean, with a 95% bootstrap interval from 5 seeds and Student's t "
              "interval below that (3 seeds: wide, and it assumes the differences roughly "
              "normal); training_s and steps_per_s: the cells' training wall time, "
              "beside whatever else the study ran at once; best_rules_fidelity_weighted: the "
              "highest weighted fidelity among the study's extractors, per seed, averaged; "
              "curve_rescue_at_equal_time: the rescue rate of the training episodes (exploring, "
              "on training layouts) that ended in the last tenth of the first equal_time_s "
              "seconds of each training, equal_time_s being the fastest library's mean "
              "training time for that algorithm (an episode's end time taken as proportional "
              "to the steps before it); curve_rescue_at_end: the same at the agent's own mean "
              "training time; curve_rescue_at_equal_steps: the same over the first "
              "equal_steps environment steps, the smallest budget among the algorithm's "
              "libraries (where a library too slow for the budget was trained on less); all "
              "three read the agents' curve.csv, which published "
              "studies keep local (.gitignore), so a fresh clone shows nan there."]
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--study", type=Path, required=True, help="the study folder")
    parser.add_argument("--baseline", type=Path, default=None,
                        help="a study of the same preset with random, nearest and oracle")
    parser.add_argument("--algorithms", nargs="+", default=["ppo", "dqn"],
                        help="algorithms to compare (default: ppo dqn)")
    parser.add_argument("--out", type=Path, default=None, help="also write the Markdown here")
    args = parser.parse_args(argv)
    for folder in (args.study, args.baseline):
        if folder is not None and not (folder / "summary.csv").is_file():
            print(f"error: {folder}: no summary.csv, not a finished study", file=sys.stderr)
            return 2
    table, refs = comparison(args.study, args.baseline, tuple(args.algorithms))
    text = markdown(table, refs, args.study)
    print(text, end="")
    if args.out is not None:
        from dzenv.plumbing.files import atomic_path

        with atomic_path(args.out) as tmp:
            tmp.write_text(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
