"""Study tables and ``report.md``: one row per cell, then mean and bootstrap CI per pair."""

from __future__ import annotations

import json
import math
import shlex
from pathlib import Path

import numpy as np
import pandas as pd

from benchmarks.stats import bootstrap_ci
from benchmarks.study import Cell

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
HEADLINE = ["valid_pct", "obstacle_pct", "static_pct", "fidelity", "coverage",
            "rules_rescue_rate", "agent_rescue_rate", "rules_mean_return", "agent_mean_return",
            "n_rules", "n_conditions", "text_lines", "training_seconds", "extraction_seconds"]
_NOT_METRICS = set(ID_COLUMNS) | {"status", "error", "stage"}


def load_summary(out: Path, cells: list[Cell]) -> pd.DataFrame:
    """One row per cell: its ids, status and every metric (failed cells carry the error)."""
    rows = []
    for cell in cells:
        folder = cell.folder(out)
        row = {"preset": cell.preset, "agent": cell.agent, "extractor": cell.extractor,
               "seed": cell.seed, "status": "missing", "error": ""}
        for name in ("metrics.json", "failed.json"):
            if (folder / name).is_file():
                row.update(json.loads((folder / name).read_text()))
                break
        rows.append(row)
    frame = pd.DataFrame(rows)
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
    """Per (preset, agent, extractor) over finished seeds: ``METRIC``, ``METRIC_low`` and
    ``METRIC_high`` (mean and its seeded 95% bootstrap interval) for every numeric metric."""
    ok = summary[summary["status"] == "ok"]
    metrics = metric_columns(ok)
    rows = []
    for (preset, agent, extractor), group in summary.groupby(
            ["preset", "agent", "extractor"], sort=True):
        done = ok[(ok.preset == preset) & (ok.agent == agent) & (ok.extractor == extractor)]
        row = {"preset": preset, "agent": agent, "extractor": extractor,
               "n_seeds": len(done), "n_failed": int((group.status == "failed").sum())}
        for m in metrics:
            point, low, high = bootstrap_ci(done[m].to_numpy(dtype=float), n_boot=n_boot,
                                            seed=seed)
            row.update({m: point, f"{m}_low": low, f"{m}_high": high})
        rows.append(row)
    return pd.DataFrame(rows)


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
            ci = "" if r.n_seeds < 2 else f" [{_fmt(r[m + '_low'])}, {_fmt(r[m + '_high'])}]"
            cells.append(_fmt(r[m]) + ci)
        rows.append(cells)
    note = ("Mean over seeds with a seeded 95% percentile-bootstrap interval "
            "(resampling seeds; no interval with one seed).\n\n")
    return note + markdown_table(header, rows)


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


def write_report(out: Path, cells: list[Cell], config: dict, command: list[str],
                 seed: int = 0) -> dict[str, Path]:
    """summary.csv, comparison.csv/.md, the plots and report.md; returns their paths."""
    from benchmarks import plots
    from benchmarks.study import write_text

    out = Path(out)
    summary = load_summary(out, cells)
    comp = comparison(summary, seed=seed)
    paths = {"summary": out / "summary.csv", "comparison": out / "comparison.csv",
             "comparison_md": out / "comparison.md", "report": out / "report.md"}
    write_text(paths["summary"], summary.to_csv(index=False))
    write_text(paths["comparison"], comp.to_csv(index=False))
    table = comparison_markdown(comp, headline_columns(summary))
    write_text(paths["comparison_md"], table)
    figures = plots.make_all(out, summary, cells)
    paths.update(figures)

    cmd = shlex.join(command)
    parts = [f"# Study report: preset `{config['preset']}`\n",
             f"Made by:\n\n```\n{cmd}\n```\n",
             f"{len(summary)} cells: {int((summary.status == 'ok').sum())} finished, "
             f"{int((summary.status == 'failed').sum())} failed. Environment: "
             f"`{json.dumps(config['env'], sort_keys=True)}`.\n",
             "## Comparison\n", table]
    thesis = thesis_rows(summary, config, out)
    if thesis:
        parts += ["## The thesis, reproduced\n",
                  markdown_table(["figure", "thesis", "this run"], thesis)]
    failed = summary[summary.status == "failed"]
    if len(failed):
        parts += ["## Failed cells\n", markdown_table(
            ["agent", "extractor", "seed", "error"],
            [[r.agent, r.extractor, r.seed, str(r.error).replace("|", "\\|")[:200]]
             for r in failed.itertuples()])]
    if figures:
        parts.append("## Plots\n")
        parts += [f"![{name}]({path.relative_to(out)})\n" for name, path in figures.items()]
    parts.append("Tables: `summary.csv` (one row per cell), `comparison.csv` (every metric "
                 "with `_low`/`_high` bounds). Cells: `cells/<preset>/<agent>/<extractor>/"
                 "seed<k>/`.\n")
    write_text(paths["report"], "\n".join(parts))
    return paths
