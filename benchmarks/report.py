"""Study tables and ``report.md``: one row per cell, then mean and bootstrap CI per pair."""

from __future__ import annotations

import json
import math
import shlex
from pathlib import Path

import numpy as np
import pandas as pd

from benchmarks.folder import Cell, cell_relpath
from benchmarks.stats import MIN_SEEDS_FOR_CI, bootstrap_ci, iqm

# The thesis's reported figures, the one place they live (its 4x4 setup, Q-table + k-means).
THESIS = {
    "valid_pct": 31.92,
    "obstacle_pct": 11.38,
    "static_pct": 56.69,
    "training_minutes": 18.0,
    "extraction_minutes": 7.0,
    "rule_lines": 30_000_000,
}
ID_COLUMNS = ["preset", "agent", "extractor", "seed"]
HEADLINE = ["valid_pct", "obstacle_pct", "static_pct", "agent_valid_pct", "fidelity",
            "fidelity_weighted", "fidelity_ceiling",
            "coverage", "rules_rescue_rate", "rules_default_pct", "rules_fallback_rescue_rate",
            "agent_rescue_rate", "agent_explore_rescue_rate", "rules_mean_return",
            "agent_mean_return",
            "n_rules", "n_conditions", "rules_read_mean", "conditions_read_mean", "text_lines",
            "training_seconds", "warmup_seconds",
            "extraction_seconds"]
_NOT_METRICS = set(ID_COLUMNS) | {"status", "error", "stage"}

# Every column the report shows: what it is, its unit, and which way is better.
GLOSSARY = {
    "seeds": ("finished seeds (cells) the row rests on; failed ones in brackets", "count", ""),
    "valid_pct": ("(rule, state) pairs whose action, applied once, rescues or moves without "
                  "hitting an obstacle (the thesis's measure)", "%", "higher"),
    "obstacle_pct": ("(rule, state) pairs whose action walks into an obstacle", "%", "lower"),
    "valid_pct_reachable": ("valid_pct on the pairs whose state has a survivor a walk around "
                            "obstacles reaches (where none is left to reach, a return-"
                            "maximising agent camps on a charger by bumping: static by design)",
                            "%", "higher"),
    "agent_valid_pct": ("valid_pct of the agent's own greedy actions on the same held-out "
                        "states (one pair per distinct grid + position and action): rules "
                        "faithful to an agent that bumps bump too", "%", "higher"),
    "agent_valid_pct_reachable": ("agent_valid_pct where a survivor is reachable, beside "
                                  "valid_pct_reachable", "%", "higher"),
    "reachable_pairs_pct": ("share of the validity pairs whose state has a survivor left to "
                            "reach", "%", ""),
    "static_pct": ("(rule, state) pairs whose action leaves grid and position unchanged "
                   "(a border bump)", "%", "lower"),
    "fidelity": ("agreement of the rules' decision with the agent's greedy action, on "
                 "held-out states where the rule set decides (default rule included)",
                 "fraction 0-1", "higher"),
    "fidelity_weighted": ("fidelity with each state weighted by the agent's gap between its "
                          "best and worst action value (VIPER's l(s); PPO: the log-probability "
                          "gap), so near-ties count little", "fraction 0-1", "higher"),
    "fidelity_ceiling": ("the most fidelity_weighted any rule set in the same vocabulary could "
                         "reach on the same held-out states: states with one feature row (one "
                         "grid and position for exact-state rules) share an action, at best "
                         "their weighted majority one", "fraction 0-1", ""),
    "coverage": ("share of held-out states where a rule other than the default fires",
                 "fraction 0-1", "higher"),
    "rules_rescue_rate": ("survivors rescued by the rules alone played as a policy (the "
                          "default rule decides where no other rule fires), on held-out "
                          "layouts", "fraction 0-1", "higher"),
    "rules_default_pct": ("decisions of the rule policy made by the default rule", "%",
                          "lower"),
    "rules_fallback_rescue_rate": ("survivors rescued by the rules without their default, a "
                                   "uniform random action where none fires (random play "
                                   "alone rescues about half)", "fraction 0-1", "higher"),
    "agent_rescue_rate": ("survivors rescued by the agent itself, greedy, on the same "
                          "held-out layouts", "fraction 0-1", "higher"),
    "agent_explore_rescue_rate": ("the agent's exploring policy on the same layouts: "
                                  "epsilon-greedy 0.05, or PPO's sampled actions",
                                  "fraction 0-1", "higher"),
    "rules_mean_return": ("mean episode return of the rules played as a policy",
                          "reward points", "higher"),
    "agent_mean_return": ("mean episode return of the agent on the same layouts",
                          "reward points", "higher"),
    "rules_success_rate": ("episodes in which the rules rescue every survivor", "fraction 0-1",
                           "higher"),
    "agent_success_rate": ("episodes in which the agent rescues every survivor",
                           "fraction 0-1", "higher"),
    "rules_fallback_pct": ("decisions of the rule policy no rule made (random instead)", "%",
                           "lower"),
    "n_rules": ("rules in the rule set", "count", "lower (for the same fidelity)"),
    "n_conditions": ("size of the rules: predicates, or listed states for exact-state rules",
                     "count", "lower (for the same fidelity)"),
    "rules_read_mean": ("rules a reader goes through, in order, to the one that decides a "
                        "held-out state (all of them where none fires): how long simulating "
                        "one decision by hand takes", "rules", "lower"),
    "conditions_read_mean": ("conditions of those rules (each read in full: an upper bound)",
                             "conditions", "lower"),
    "conditions_per_rule": ("conditions per rule, n_conditions / n_rules", "conditions",
                            "lower"),
    "text_lines": ("lines of the rules written in the thesis's text format", "lines", "lower"),
    "training_seconds": ("wall-clock training time, after a warm-up (compilation excluded)",
                         "s", "lower"),
    "warmup_seconds": ("warm-up before training: compiling and first-call set-up, on a "
                       "throwaway agent", "s", "lower"),
    "extraction_seconds": ("wall-clock time of the extractor's fit", "s", "lower"),
}


def load_summary(out: Path, cells: list[Cell]) -> pd.DataFrame:
    """One row per cell: its ids, status and every metric (failed cells carry the error).
    A record that is not valid JSON reads as status "damaged" (a rerun redoes the cell)."""
    from dzenv.plumbing.files import read_json

    rows = []
    for cell in cells:
        folder = cell.folder(out)
        row = {"preset": cell.preset, "agent": cell.agent, "extractor": cell.extractor,
               "seed": cell.seed, "status": "missing", "error": ""}
        for name in ("metrics.json", "failed.json"):
            if (folder / name).is_file():
                record = read_json(folder / name)
                if isinstance(record, dict) and record.get("status") in ("ok", "failed"):
                    row.update(record)
                else:
                    row.update(status="damaged", error=f"{name} is not a valid record")
                break
        rows.append(row)
    frame = pd.DataFrame(rows, columns=None if rows else ID_COLUMNS + ["status", "error"])
    first = ID_COLUMNS + ["status", "error"]
    return frame[first + [c for c in frame.columns if c not in first]]


def metric_columns(summary: pd.DataFrame) -> list[str]:
    numeric = [c for c in summary.columns if c not in _NOT_METRICS
               and pd.api.types.is_numeric_dtype(summary[c])
               and not pd.api.types.is_bool_dtype(summary[c])]
    return numeric


def headline_columns(summary: pd.DataFrame) -> list[str]:
    cols = [c for c in HEADLINE if c in summary.columns]
    return cols or metric_columns(summary)


def comparison(summary: pd.DataFrame, n_boot: int = 2000, seed: int = 0) -> pd.DataFrame:
    """Per (preset, agent, extractor) over finished seeds, for every numeric metric M:
    ``M`` (mean), ``M_iqm`` (interquartile mean, rliable's aggregate) and ``M_low``,
    ``M_high``: with at least ``MIN_SEEDS_FOR_CI`` seeds the seeded 95% percentile bootstrap
    interval of the mean, with fewer the plain [min, max] range (``interval`` says which)."""
    ok = summary[summary["status"] == "ok"]
    metrics = metric_columns(ok)
    rows = []
    for (preset, agent, extractor), group in summary.groupby(
            ["preset", "agent", "extractor"], sort=True):
        done = ok[(ok.preset == preset) & (ok.agent == agent) & (ok.extractor == extractor)]
        n = len(done)
        row = {"preset": preset, "agent": agent, "extractor": extractor,
               "n_seeds": n, "n_failed": int((group.status != "ok").sum()),
               "interval": interval_kind(n)}
        for m in metrics:
            values = done[m].to_numpy(dtype=float)
            point, low, high = bootstrap_ci(values, n_boot=n_boot, seed=seed)
            finite = values[~np.isnan(values)]
            if len(finite) < MIN_SEEDS_FOR_CI:
                low, high = ((float(finite.min()), float(finite.max())) if len(finite)
                             else (float("nan"), float("nan")))
            row.update({m: point, f"{m}_iqm": float(iqm(finite)) if len(finite) else np.nan,
                        f"{m}_low": low, f"{m}_high": high})
        rows.append(row)
    return pd.DataFrame(rows)


def interval_kind(n: int) -> str:
    if n >= MIN_SEEDS_FOR_CI:
        return f"95% bootstrap CI over {n} seeds"
    if n >= 2:
        return f"range over {n} seeds (fewer than {MIN_SEEDS_FOR_CI}: no CI)"
    return "one seed: no interval" if n == 1 else "no finished seed"


def _fmt(x: float) -> str:
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return "—"
    if abs(x) >= 1000 or float(x).is_integer():
        return f"{x:,.0f}"
    return f"{x:.3g}" if abs(x) < 1 else f"{x:.2f}"


def markdown_table(header: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return "\n".join(lines) + "\n"


def comparison_markdown(comp: pd.DataFrame, metrics: list[str]) -> str:
    header = ["agent", "extractor", "seeds"] + metrics
    rows = []
    for _, r in comp.iterrows():
        cells = [r.agent, r.extractor, f"{r.n_seeds}" + (f" ({r.n_failed} failed)"
                                                        if r.n_failed else "")]
        for m in metrics:
            if m not in comp.columns:
                cells.append("—")
                continue
            if r.n_seeds >= MIN_SEEDS_FOR_CI:
                ci = f" [{_fmt(r[m + '_low'])}, {_fmt(r[m + '_high'])}]"
            elif r.n_seeds >= 2:
                ci = f" ({_fmt(r[m + '_low'])} to {_fmt(r[m + '_high'])})"
            else:
                ci = ""
            cells.append(_fmt(r[m]) + ci)
        rows.append(cells)
    counts = sorted(set(int(n) for n in comp.n_seeds)) if len(comp) else []
    note = ("Mean over seeds. `[low, high]`: seeded 95% percentile-bootstrap interval of the "
            f"mean (seeds resampled), given only with at least {MIN_SEEDS_FOR_CI} seeds; "
            f"`(min to max)`: the range over 2-{MIN_SEEDS_FOR_CI - 1} seeds, too few for an "
            "interval; one seed: the value alone. Rows rest on "
            f"{', '.join(map(str, counts)) or 'no'} seed(s) (column `seeds`). "
            "`comparison.csv` adds the IQM (`_iqm`) of every metric.\n\n")
    return note + markdown_table(header, rows)


def glossary_markdown(columns: list[str]) -> str:
    """One table defining every column the report shows (name, meaning, unit, better)."""
    rows = [["agent, extractor", "the cell's agent and rule extractor (`--list`)", "", ""]]
    for col in ["seeds", *columns]:
        what, unit, better = GLOSSARY.get(col, (_derived_meaning(col), "", ""))
        rows.append([f"`{col}`", what, unit, better])
    return markdown_table(["column", "what", "unit", "better"], rows)


def _derived_meaning(col: str) -> str:
    for suffix, meaning in (("_iqm", "interquartile mean over seeds of"),
                            ("_low", "lower end of the interval of"),
                            ("_high", "upper end of the interval of")):
        if col.endswith(suffix) and col[:-len(suffix)] in GLOSSARY:
            return f"{meaning} `{col[:-len(suffix)]}`"
    return "see docs/rules.md (the validator's record) and docs/harness.md"


_CEILINGS = (("oracle", "the `oracle` (an exact planner)"),
             ("planner", "the `planner` (exact for the rescue count where moves are "
                         "deterministic; under slip a plan, not a bound)"))


def ceiling_line(summary: pd.DataFrame) -> str:
    """The solvable ceiling next to the rescue rates: the oracle's, else the planner's, when
    the study has one; and the nearest-first baseline where the study has it."""
    ok = summary[summary.status == "ok"] if "status" in summary else summary
    tail = ("Random layouts can wall survivors off, which caps every rescue rate; "
            "`python -m benchmarks.scripts.ceilings` measures the cap (docs/harness.md).")
    if "agent_rescue_rate" not in ok.columns:
        return f"Ceiling: no agent rescue rates in this study. {tail}\n"
    nearest = ok[ok.agent == "nearest"].groupby("seed")["agent_rescue_rate"].first()
    base = (f" The nearest-first baseline (`nearest`) rescues {100 * float(nearest.mean()):.1f}%."
            if len(nearest) else "")
    for agent, what in _CEILINGS:
        rate = ok[ok.agent == agent].groupby("seed")["agent_rescue_rate"].first()
        if len(rate):
            return (f"Ceiling: {what} rescues {100 * float(rate.mean()):.1f}% of survivors on "
                    f"these held-out layouts (`agent_rescue_rate`, {len(rate)} seed(s)); no "
                    f"agent can do better here.{base} {tail}\n")
    return ("Ceiling: no `oracle` or `planner` cell in this study (add `--agent oracle` for the "
            f"solvable ceiling on these layouts).{base} {tail}\n")


def thesis_rows(summary: pd.DataFrame, config: dict, out: Path) -> list[list[str]] | None:
    """Our figures next to the thesis's, for its experiment (qtable + kmeans, thesis rules)."""
    if config["preset"] != "thesis" or config["env"].get("rules") != "thesis":
        return None
    mine = summary[(summary.agent == "qtable") & (summary.extractor == "kmeans")
                   & (summary.status == "ok")]
    if mine.empty:
        return None

    def mean(col, scale=1.0):
        return float(mine[col].mean()) * scale if col in mine else float("nan")

    lines = mean("text_lines") if "text_lines" in mine else float(np.mean(
        [_count_lines(out / f"cells/thesis/qtable/kmeans/seed{s}/rules.txt") for s in mine.seed]))
    ours = {"valid_pct": mean("valid_pct"), "obstacle_pct": mean("obstacle_pct"),
            "static_pct": mean("static_pct"), "training_minutes": mean("training_seconds", 1 / 60),
            "extraction_minutes": mean("extraction_seconds", 1 / 60), "rule_lines": lines}
    labels = {"valid_pct": "valid rules (%)", "obstacle_pct": "into an obstacle (%)",
              "static_pct": "static (%)", "training_minutes": "training (minutes)",
              "extraction_minutes": "extraction (minutes)", "rule_lines": "lines of rules"}
    return [[labels[k], _fmt(THESIS[k]), _fmt(ours[k])] for k in THESIS]


def _count_lines(path: Path) -> float:
    if not path.is_file():
        return float("nan")
    with open(path, "rb") as fh:
        return float(sum(chunk.count(b"\n") for chunk in iter(lambda: fh.read(1 << 20), b"")))


def best_rule_pictures(summary: pd.DataFrame, out: Path) -> list[tuple[str, str, int, str]]:
    """``(agent, extractor, seed, relative path)`` of each pair's best cell's rules.png."""
    if "rules_rescue_rate" not in summary or summary.empty:
        return []
    ok = summary[summary.status == "ok"]
    found = []
    for (agent, ext), group in ok.groupby(["agent", "extractor"]):
        best = group.sort_values(["rules_rescue_rate", "seed"],
                                 ascending=[False, True]).iloc[0]
        rel = Path(cell_relpath(best.preset, agent, ext, int(best.seed))) / "rules.png"
        if (out / rel).is_file():
            found.append((agent, ext, int(best.seed), rel.as_posix()))
    return found


def write_report(out: Path, cells: list[Cell], config: dict, command: list[str],
                 seed: int = 0, skipped: list[str] | None = None) -> dict[str, Path]:
    """summary.csv, comparison.csv/.md, the plots and report.md over ``cells`` (the caller
    passes every cell of the study folder); returns their paths."""
    from benchmarks import plots
    from benchmarks.folder import STUDY_FILE, write_text
    from dzenv.plumbing.files import read_json

    out = Path(out)
    summary = load_summary(out, cells)
    comp = comparison(summary, seed=seed)
    paths = {"summary": out / "summary.csv", "comparison": out / "comparison.csv",
             "comparison_md": out / "comparison.md", "report": out / "report.md"}
    write_text(paths["summary"], summary.to_csv(index=False))
    write_text(paths["comparison"], comp.to_csv(index=False))
    columns = headline_columns(summary)
    table = comparison_markdown(comp, columns)
    write_text(paths["comparison_md"], table)
    figures = plots.make_all(out, summary, cells)
    paths.update(figures)
    from benchmarks.verdict import study_verdict, verdict_markdown, verdict_records

    verdicts = study_verdict(summary, comp, out, seed=seed)
    paths["verdict"] = out / "verdict.json"
    write_text(paths["verdict"], json.dumps(verdict_records(verdicts), indent=1))

    study = read_json(out / STUDY_FILE)
    runs = study.get("runs", []) if isinstance(study, dict) else []
    commands = "\n".join(shlex.join(c) for c in (runs or [command]))
    n_ok, n_bad = int((summary.status == "ok").sum()), int((summary.status != "ok").sum())
    parts = [f"# Study report: preset `{config['preset']}`\n",
             f"Made by (every run into this folder, oldest first):\n\n```\n{commands}\n```\n",
             f"{len(summary)} cells: {n_ok} finished, {n_bad} failed or missing. Environment: "
             f"`{json.dumps(config['env'], sort_keys=True)}`.\n",
             "## Verdict\n", verdict_markdown(verdicts),
             "## Comparison\n", table, ceiling_line(summary),
             "## Glossary\n", glossary_markdown(columns)]
    thesis = thesis_rows(summary, config, out)
    if thesis:
        parts += ["## The thesis, reproduced\n",
                  markdown_table(["figure", "thesis", "this run"], thesis)]
    failed = summary[summary.status != "ok"]
    if len(failed):
        parts += ["## Failed cells\n", markdown_table(
            ["agent", "extractor", "seed", "status", "error"],
            [[r.agent, r.extractor, r.seed, r.status,
              str(r.error).replace("|", "\\|")[:200]] for r in failed.itertuples()])]
    if skipped:
        parts += ["## Skipped plugins\n",
                  "These plugins failed to load or are not installed, and are not in this "
                  "run:\n",
                  "".join(f"- {text}\n" for text in skipped)]
    if figures:
        parts.append("## Plots\n")
        parts += [f"![{name}]({path.relative_to(out)})\n" for name, path in figures.items()]
    pictures = best_rule_pictures(summary, out)
    if pictures:
        parts += ["## Rules, pictured\n",
                  "For each pair, the seed whose rules alone rescue the most (`rules.png` in "
                  "every cell): each rule's condition on the agent's neighbourhood (blank: any "
                  "value), its action as an arrow, the other conditions, support and "
                  "confidence beneath; the first rule that fires decides.\n"]
        parts += [f"### {agent} + {ext} (seed {seed})\n\n![{agent} {ext}]({rel})\n"
                  for agent, ext, seed, rel in pictures]
    parts.append("Tables: `summary.csv` (one row per cell), `comparison.csv` (every metric "
                 "with its IQM `_iqm` and `_low`/`_high` bounds, `interval` saying which kind). "
                 "Cells: `cells/<preset>/<agent>/<extractor>/seed<k>/`.\n")
    write_text(paths["report"], "\n".join(parts))
    from benchmarks.site import write_site

    paths["site"] = write_site(out, summary, comp, verdict_records(verdicts), config, commands,
                               thesis, GLOSSARY)
    return paths


def build_site(out: Path, seed: int = 0) -> Path:
    """The site of a study folder from its cells as they are (``--html``): its tables, verdict
    and pages, without touching report.md or the plots."""
    from benchmarks.folder import STUDY_FILE, cells_on_disk
    from benchmarks.site import write_site
    from benchmarks.verdict import study_verdict, verdict_records
    from dzenv.plumbing.files import read_json

    out = Path(out)
    study = read_json(out / STUDY_FILE) if (out / STUDY_FILE).is_file() else None
    if not isinstance(study, dict) or not (out / "cells").is_dir():
        raise ValueError(f"{out} is not a study folder (no {STUDY_FILE} and cells/ in it)")
    summary = load_summary(out, cells_on_disk(out))
    comp = comparison(summary, seed=seed)
    config = study.get("settings", {})
    commands = "\n".join(shlex.join(c) for c in study.get("runs", []))
    verdicts = study_verdict(summary, comp, out, seed=seed)
    return write_site(out, summary, comp, verdict_records(verdicts), config, commands,
                      thesis_rows(summary, config, out) if "preset" in config else None,
                      GLOSSARY)


def main(argv=None) -> int:
    import argparse
    import sys

    ap = argparse.ArgumentParser(
        prog="python -m benchmarks.report",
        description="Rebuild a study folder's static web site (STUDY/site/index.html) from its "
                    "cells, fronts and plots; it opens from the file system, offline.")
    ap.add_argument("--html", required=True, metavar="STUDY", help="the study folder")
    args = ap.parse_args(argv)
    try:
        index = build_site(Path(args.html))
    except (OSError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(f"site: {index}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
