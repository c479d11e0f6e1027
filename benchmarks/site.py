"""The study as a static web site: ``OUT/site/``, written by every study run and by
``python -m benchmarks.report --html OUT``.

Pages: ``index.html`` (the verdict: each agent against floor, nearest-first and ceiling, its
best rule sets within 16 and 64 rules), ``table.html`` (the comparison, columns grouped,
sortable, filterable), one page per (agent, extractor) under ``pairs/`` (rules as text and
pictures, the size-fidelity front, validity per seed, the commands), and ``fronts.html``,
``thesis.html``, ``plots.html`` where the study has them. Templates are Jinja2
(``benchmarks/site_templates``); sorting and search are a few lines of plain JavaScript, and
charts stay the report's matplotlib images, so every page opens from the file system with
nothing fetched.
"""

from __future__ import annotations

import json
import math
import shlex
import shutil
from pathlib import Path

import pandas as pd

from benchmarks.folder import cell_relpath
from benchmarks.stats import MIN_SEEDS_FOR_CI

TEMPLATES = Path(__file__).with_name("site_templates")
SITE = "site"
MAX_TEXT_LINES = 300  # rule text shown on a page; RER's sets run to thousands of rules

FRONT_COLUMNS = ("agent", "extractor", "max_rules", "n_rules", "fidelity_weighted", "fidelity",
                 "rules_rescue_rate", "valid_pct", "valid_pct_reachable")
# The comparison table's column groups: (group, [(column, short label)]).
GROUPS = (
    ("agent", (("agent_rescue_rate", "rescue"), ("agent_explore_rescue_rate", "exploring"),
               ("agent_mean_return", "return"))),
    ("rules' faithfulness", (("fidelity", "fidelity"), ("fidelity_weighted", "weighted"),
                             ("fidelity_ceiling", "ceiling"), ("coverage", "coverage"))),
    ("rules as a policy", (("rules_rescue_rate", "rescue"), ("rules_mean_return", "return"),
                           ("rules_default_pct", "default %"),
                           ("rules_fallback_rescue_rate", "no default"))),
    ("validity", (("valid_pct", "valid %"), ("valid_pct_reachable", "reachable"),
                  ("obstacle_pct", "obstacle %"), ("static_pct", "static %"),
                  ("agent_valid_pct", "agent's valid %"),
                  ("agent_valid_pct_reachable", "agent's reachable"))),
    ("size", (("n_rules", "rules"), ("n_conditions", "conditions"),
              ("text_lines", "text lines"))),
    ("simulatability", (("rules_read_mean", "rules read"),
                        ("conditions_read_mean", "conditions read"))),
    ("cost", (("training_seconds", "training s"), ("extraction_seconds", "extraction s"))),
)


def _finite(x) -> bool:
    return x is not None and not (isinstance(x, float) and math.isnan(x))


def _rate(x, digits: int = 3) -> str:
    return f"{float(x):.{digits}f}" if _finite(x) else "—"


def _pct(x) -> str:
    return f"{float(x):.1f}%" if _finite(x) else "—"


def _number(x) -> str:
    if not _finite(x):
        return "—"
    x = float(x)
    if abs(x) >= 1000 or x.is_integer():
        return f"{x:,.0f}"
    return f"{x:.3f}" if abs(x) < 10 else f"{x:.1f}"


def _environment():
    import jinja2

    env = jinja2.Environment(loader=jinja2.FileSystemLoader(TEMPLATES),
                             autoescape=jinja2.select_autoescape(["html", "j2"]),
                             undefined=jinja2.StrictUndefined, trim_blocks=True,
                             lstrip_blocks=True)
    env.filters.update(rate=_rate, pct=_pct)
    return env


def pair_page(agent: str, extractor: str) -> str:
    return f"pairs/{agent}--{extractor}.html"


def _cell(summary_row) -> str:
    return cell_relpath(summary_row.preset, summary_row.agent, summary_row.extractor,
                        int(summary_row.seed))


def _table_rows(comp: pd.DataFrame, glossary: dict) -> tuple[list[dict], list[dict]]:
    groups = []
    for name, columns in GROUPS:
        present = [(c, label) for c, label in columns if c in comp.columns]
        if present:
            groups.append({"name": name, "columns": [
                {"key": c, "label": label, "what": glossary.get(c, ("", "", ""))[0],
                 "unit": glossary.get(c, ("", "", ""))[1],
                 "better": glossary.get(c, ("", "", ""))[2]} for c, label in present]})
    rows = []
    for r in comp.itertuples():
        cells = []
        for g in groups:
            for c in g["columns"]:
                value = getattr(r, c["key"])
                ci = ""
                if r.n_seeds >= 2 and _finite(getattr(r, c["key"] + "_low", None)):
                    low, high = getattr(r, c["key"] + "_low"), getattr(r, c["key"] + "_high")
                    ci = (f"[{_number(low)}, {_number(high)}]" if r.n_seeds >= MIN_SEEDS_FOR_CI
                          else f"({_number(low)} to {_number(high)})")
                cells.append({"value": value if _finite(value) else "", "text": _number(value),
                              "ci": ci})
        rows.append({"agent": r.agent, "extractor": r.extractor, "n_seeds": int(r.n_seeds),
                     "page": pair_page(r.agent, r.extractor), "cells": cells})
    return groups, rows


def _front_for(fronts: dict[str, pd.DataFrame], agent: str, extractor: str) -> dict | None:
    for name, frame in fronts.items():
        rows = frame[(frame.agent == agent) & (frame.extractor == extractor)]
        if len(rows):
            return {"source": name, "page": "../fronts.html",
                    "rows": rows.sort_values("max_rules").to_dict("records")}
    return None


def _rule_text(path: Path) -> tuple[str | None, bool, int, int]:
    if not path.is_file():
        return None, False, 0, 0
    lines = []
    total = 0
    with open(path, encoding="utf-8", errors="replace") as fh:
        for line in fh:
            total += 1
            if total <= MAX_TEXT_LINES:
                lines.append(line)
    return "".join(lines), total > MAX_TEXT_LINES, min(total, MAX_TEXT_LINES), total


def _seed_rows(out: Path, rows: pd.DataFrame, study: str) -> list[dict]:
    seeds = []
    for r in rows.sort_values("seed").itertuples():
        rel = _cell(r)
        folder = out / rel
        href = f"../../{rel}/"
        text, truncated, shown, total = _rule_text(folder / "rules_readable.txt")
        rules_file = next((n for n in ("rules_readable.txt", "rules.json", "rules.txt")
                           if (folder / n).is_file()), "rules_readable.txt")
        seeds.append({
            **{k: getattr(r, k, math.nan) for k in (
                "agent_rescue_rate", "rules_rescue_rate", "fidelity", "fidelity_weighted",
                "coverage", "valid_pct", "obstacle_pct", "static_pct", "valid_pct_reachable")},
            "seed": int(r.seed), "n_rules": int(getattr(r, "n_rules", 0) or 0),
            "picture": href + "rules.png" if (folder / "rules.png").is_file() else None,
            "text": text, "truncated": truncated, "shown": shown, "total": total,
            "text_file": href + "rules_readable.txt",
            "files": [{"name": f.name, "href": href + f.name} for f in sorted(folder.iterdir())
                      if f.is_file() and f.suffix in (".json", ".txt", ".png", ".csv")],
            "play": shlex.join(["python", "-m", "benchmarks.play", f"{study}/{rel}/{rules_file}",
                                "--study", study, "--agent", r.agent, "--seed", str(int(r.seed))]),
        })
    return seeds


def _replay(out: Path, rows: pd.DataFrame, agents: dict) -> dict | None:
    """The first seed's held-out episode of this pair (``benchmarks.replay``), where the
    study folder holds its agent and rules.json; ``agents`` caches loaded agents."""
    from agents import AgentFileError, load_agent
    from dzenv.config import EnvConfig
    from extractors.formats import RuleFormatError, read_rules_json

    if rows.empty:
        return None
    first = rows.sort_values("seed").iloc[0]
    folder = out / _cell(first)
    try:
        config = json.loads((folder / "config.json").read_text())
        agent_dir = out / config["agent_dir"] / "agent"
        if not agent_dir.is_dir() or not (folder / "rules.json").is_file():
            return None
        if agent_dir not in agents:
            agents[agent_dir] = load_agent(agent_dir)
        from benchmarks.replay import episode_replay

        return episode_replay(agents[agent_dir], read_rules_json(folder / "rules.json"),
                              EnvConfig(**config["settings"]["env"]), int(first.seed))
    except (OSError, ValueError, KeyError, AgentFileError, RuleFormatError):
        return None  # a page without its replay beats no page


def write_site(out: Path, summary: pd.DataFrame, comp: pd.DataFrame, verdicts: list[dict],
               config: dict, commands: str, thesis_rows: list[list[str]] | None = None,
               glossary: dict | None = None, replays: bool = True) -> Path:
    """Write ``out/site/`` whole (built aside, then moved into place); returns index.html.
    ``glossary``: column -> (meaning, unit, better), shown on hover in the table; ``replays``:
    step-through episodes on the pair pages, where the folder holds the agents."""
    from benchmarks.folder import new_staging, write_text
    from benchmarks.verdict import RULE_BUDGETS, read_fronts

    out = Path(out)
    study = out.as_posix()
    ok = summary[summary.status == "ok"] if len(summary) else summary
    fronts = read_fronts(out)
    plots = sorted((out / "plots").glob("*.png")) if (out / "plots").is_dir() else []
    env = _environment()
    common = {"study_name": out.name, "study_path": study, "has_fronts": bool(fronts),
              "has_thesis": bool(thesis_rows), "commands": commands}
    tmp = new_staging(out)
    try:

        def render(name: str, template: str, **context) -> None:
            root = "../" * name.count("/")
            (tmp / name).parent.mkdir(parents=True, exist_ok=True)
            write_text(tmp / name, env.get_template(template).render(root=root, **common,
                                                                     **context))

        for v in verdicts:
            v["agent_page"] = pair_page(v["agent"], _first_extractor(ok, v["agent"]))
            for choice in v["best"].values():
                if choice:
                    choice["page"] = pair_page(v["agent"], choice["extractor"]) + (
                        f"#seed{choice['cell'].rsplit('seed', 1)[1]}" if choice.get("cell") else "")
        pairs = [{"agent": r.agent, "extractor": r.extractor, "n_seeds": int(r.n_seeds),
                  "page": pair_page(r.agent, r.extractor)} for r in comp.itertuples()]
        flags = [(v["agent"], f) for v in verdicts for f in v["flags"]]
        n_ok = int((summary.status == "ok").sum()) if len(summary) else 0
        render("index.html", "index.html.j2", title=f"Study {out.name}", verdicts=verdicts,
               budgets=RULE_BUDGETS, flags=flags, pairs=pairs, n_cells=len(summary), n_ok=n_ok,
               n_bad=len(summary) - n_ok, preset=config.get("preset", "?"),
               env=json.dumps(config.get("env", {}), sort_keys=True))
        groups, rows = _table_rows(comp, glossary or {})
        render("table.html", "table.html.j2", title="Comparison", groups=groups, rows=rows,
               interval_note=f"a 95% bootstrap interval with at least {MIN_SEEDS_FOR_CI} seeds, "
                             "else the range")
        loaded: dict = {}
        for p in pairs:
            cells = ok[(ok.agent == p["agent"]) & (ok.extractor == p["extractor"])]

            def mean(column, cells=cells):
                return float(cells[column].mean()) if column in cells and len(cells) else math.nan

            replay = _replay(out, cells, loaded) if replays else None
            render(p["page"], "pair.html.j2", title=f"{p['agent']} + {p['extractor']}",
                   replay=replay,
                   agent=p["agent"], extractor=p["extractor"],
                   seeds=_seed_rows(out, cells, study),
                   agent_rescue=mean("agent_rescue_rate"), rules_rescue=mean("rules_rescue_rate"),
                   fidelity_weighted=mean("fidelity_weighted"),
                   front=_front_for(fronts, p["agent"], p["extractor"]))
        if fronts:
            sections = []
            for name, frame in fronts.items():
                cols = [c for c in FRONT_COLUMNS if c in frame.columns]
                image = out / name / "fronts.png"
                sections.append({"heading": name, "text": f"{name}/fronts.csv: mean over seeds at "
                                 "each rule budget (intervals in the CSV).",
                                 "image": f"../{name}/fronts.png" if image.is_file() else None,
                                 "table": {"header": cols, "rows": [
                                     [_number(x) if not isinstance(x, str) else x for x in row]
                                     for row in frame[cols].itertuples(index=False)]}})
            render("fronts.html", "simple.html.j2", title="Size-fidelity fronts", sections=sections)
        if thesis_rows:
            render("thesis.html", "simple.html.j2", title="The thesis, reproduced", sections=[{
                "heading": None, "text": "The thesis's reported figures beside this study's "
                "(qtable + kmeans, thesis rules), means over seeds.", "image": None,
                "table": {"header": ["figure", "thesis", "this study"], "rows": thesis_rows}}])
        render("plots.html", "simple.html.j2", title="Plots", sections=[
            {"heading": p.stem.replace("_", " "), "text": None, "image": f"../plots/{p.name}",
             "table": None} for p in plots] or [{"heading": None, "text": "No plots yet.",
                                                  "image": None, "table": None}])
        for asset in ("site.css", "site.js"):
            shutil.copyfile(TEMPLATES / asset, tmp / asset)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    final = out / SITE
    old = out / f".{SITE}.old"
    shutil.rmtree(old, ignore_errors=True)
    if final.exists():
        final.rename(old)
    tmp.rename(final)
    shutil.rmtree(old, ignore_errors=True)
    try:
        tmp.parent.rmdir()  # the staging folder, when nothing else is being built there
    except OSError:
        pass
    return final / "index.html"


def _first_extractor(ok: pd.DataFrame, agent: str) -> str:
    rows = ok[ok.agent == agent]
    return str(sorted(rows.extractor.unique())[0]) if len(rows) else ""
