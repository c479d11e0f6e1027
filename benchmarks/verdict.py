"""The study's verdict: per agent, its rescue against the floor (random play), the nearest-first
baseline and the ceiling, with flags for what looks wrong; the best rule set within 16 and 64
rules; which differences the seeds can tell apart.

Differences are paired by seed (the same held-out layouts) and judged by a seeded 95%
percentile-bootstrap interval of the mean paired difference: with 5 seeds a two-sided
Wilcoxon test cannot go below p = 0.0625, so it could never call anything significant at 0.05.
With fewer than ``MIN_SEEDS_FOR_CI`` seeds the verdict says "too few seeds to tell".
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import pandas as pd

from benchmarks.folder import cell_relpath
from benchmarks.stats import MIN_SEEDS_FOR_CI, bootstrap_ci

RULE_BUDGETS = (16, 64)
FLOOR, BASELINE = "random", "nearest"
CEILINGS = ("oracle", "planner")  # the first a study has is its ceiling


@dataclass(frozen=True)
class Difference:
    """``a - b``, paired by seed: mean and 95% bootstrap interval (NaN with too few seeds)."""

    mean: float
    low: float
    high: float
    n_seeds: int

    @property
    def known(self) -> bool:
        return self.n_seeds >= MIN_SEEDS_FOR_CI and not math.isnan(self.low)

    @property
    def significant(self) -> bool:
        return self.known and (self.low > 0 or self.high < 0)

    def text(self) -> str:
        if math.isnan(self.mean):
            return "no shared seeds"
        if not self.known:
            return f"{self.mean:+.3f} (too few seeds to tell: {self.n_seeds})"
        word = "differs" if self.significant else "cannot be told apart"
        return f"{self.mean:+.3f} [{self.low:+.3f}, {self.high:+.3f}], {word}"


def paired_differences(a: pd.Series, b: pd.Series) -> np.ndarray:
    """``a - b`` seed by seed, over the seeds both have (Series indexed by seed)."""
    both = pd.concat([a, b], axis=1, join="inner").dropna()
    return (both.iloc[:, 0] - both.iloc[:, 1]).to_numpy(dtype=float)


def paired_difference(a: pd.Series, b: pd.Series, seed: int = 0) -> Difference:
    """``a - b`` over the seeds both have (Series indexed by seed)."""
    diff = paired_differences(a, b)
    if len(diff) == 0:
        return Difference(math.nan, math.nan, math.nan, 0)
    mean, low, high = bootstrap_ci(diff, seed=seed)
    if len(diff) < MIN_SEEDS_FOR_CI:
        low = high = math.nan
    return Difference(float(mean), float(low), float(high), len(diff))


@dataclass
class RuleChoice:
    """The best rule set of an agent within a rule budget (highest weighted fidelity)."""

    budget: int
    extractor: str
    source: str          # "cells" (the study's own) or the fronts folder it came from
    n_rules: float
    fidelity_weighted: float
    valid_pct: float
    valid_pct_reachable: float
    rules_rescue_rate: float
    planned: tuple[str, ...] = ()  # planned features its rules read (dzenv.features)
    cell: str | None = None        # a cell folder holding such a rule set, when there is one
    vocabulary: str | None = None  # the vocabulary its rules are written in, where known
    # The most weighted fidelity any rule set in that language could reach on the same states
    # (extractors.validator.fidelity_ceiling); NaN for records scored before it existed.
    ceiling: float = math.nan


@dataclass
class AgentVerdict:
    agent: str
    rescue: float
    low: float
    high: float
    n_seeds: int
    floor: float | None
    baseline: float | None
    ceiling: float | None
    ceiling_agent: str | None
    vs_floor: Difference | None = None
    vs_baseline: Difference | None = None
    flags: list[str] = field(default_factory=list)
    best: dict[int, RuleChoice | None] = field(default_factory=dict)

    @property
    def gap_closed(self) -> float | None:
        """(agent - nearest) / (ceiling - nearest), where the ceiling tops nearest by 0.02."""
        if self.baseline is None or self.ceiling is None or self.ceiling - self.baseline < 0.02:
            return None
        return (self.rescue - self.baseline) / (self.ceiling - self.baseline)


def _per_seed(ok: pd.DataFrame, agent: str, column: str) -> pd.Series:
    rows = ok[ok.agent == agent]
    return rows.groupby("seed")[column].first() if column in rows else pd.Series(dtype=float)


def _rules_doc(rules_json: Path) -> dict | None:
    if not rules_json.is_file() or rules_json.stat().st_size > 50 * 2**20:
        return None
    try:
        doc = json.loads(rules_json.read_text())
    except ValueError:
        return None
    return doc if isinstance(doc, dict) else None


def planned_features(rules_json: Path) -> tuple[str, ...]:
    """The planned features (``Feature.planned``) a cell's rules read; () when unknown."""
    return _rule_words(rules_json)[0]


def _rule_words(rules_json: Path) -> tuple[tuple[str, ...], str | None]:
    """From one reading of a cell's rules.json: the planned features its rules read (() when
    unknown) and the vocabulary they are written in (files without one: ``symbolic``; None
    when unreadable). Where rules.json is not kept (RER's, megabytes, stays local), the
    readable text beside it, which holds every rule, answers instead."""
    from dzenv.vocabularies import ALL_FEATURES, DEFAULT_VOCABULARY

    planned = {name for name, f in ALL_FEATURES.items() if f.planned}
    doc = _rules_doc(rules_json)
    if doc is None:
        return _readable_words(rules_json.with_name("rules_readable.txt"), planned)
    vocabulary = str(doc.get("vocabulary", DEFAULT_VOCABULARY))
    try:
        used = {p["feature"] for r in doc["rules"] for p in (r.get("predicates") or [])}
    except (KeyError, TypeError):
        return (), vocabulary
    return tuple(sorted(used & planned)), vocabulary


def _readable_words(path: Path, planned: set[str]) -> tuple[tuple[str, ...], str | None]:
    from extractors.formats import RuleFormatError, read_rule_file

    if not path.is_file():
        return (), None
    try:
        rules = read_rule_file(path)
    except (RuleFormatError, OSError, ValueError):
        return (), None
    used = {p.feature for r in rules.rules if not r.is_exact for p in r.predicates}
    return tuple(sorted(used & planned)), rules.vocabulary


def _from_cells(comp: pd.DataFrame, summary: pd.DataFrame, agent: str, budget: int,
                out: Path) -> RuleChoice | None:
    if not {"n_rules", "fidelity_weighted"} <= set(comp.columns):
        return None  # an older study without weighted fidelity
    rows = comp[(comp.agent == agent) & (comp.n_rules <= budget) & comp.n_seeds.gt(0)]
    rows = rows.dropna(subset=["fidelity_weighted"])
    if rows.empty:
        return None
    best = rows.sort_values(["fidelity_weighted", "n_rules"], ascending=[False, True]).iloc[0]
    cells = summary[(summary.agent == agent) & (summary.extractor == best.extractor)
                    & (summary.status == "ok")].sort_values("seed")
    cell = (cell_relpath(cells.iloc[0].preset, agent, best.extractor, int(cells.iloc[0].seed))
            if len(cells) else None)
    planned, vocabulary = _rule_words(out / cell / "rules.json") if cell else ((), None)
    return RuleChoice(budget, best.extractor, "cells", float(best.n_rules),
                      float(best.fidelity_weighted), float(best.get("valid_pct", math.nan)),
                      float(best.get("valid_pct_reachable", math.nan)),
                      float(best.get("rules_rescue_rate", math.nan)),
                      planned, cell, vocabulary, float(best.get("fidelity_ceiling", math.nan)))


def _front_planned(out: Path, front: str, agent: str, extractor: str, size: int
                   ) -> tuple[str, ...]:
    """The planned features the lowest seed's kept rule set of a front row reads (() where
    the front kept none: rows written before fronts kept their rule sets)."""
    kept = sorted((out / front / "rows" / agent / extractor).glob(
        f"seed*/rules{size}.ruleset.json"), key=lambda p: int(p.parent.name[4:]))
    return _rule_words(kept[0])[0] if kept else ()


def _from_fronts(fronts: dict[str, pd.DataFrame], agent: str, budget: int,
                 out: Path) -> RuleChoice | None:
    found = []
    for name, frame in fronts.items():
        rows = frame[(frame.agent == agent) & (frame.max_rules <= budget)]
        for r in rows.dropna(subset=["fidelity_weighted"]).itertuples():
            vocab = getattr(r, "vocabulary", "symbolic")  # fronts before vocabularies
            found.append((RuleChoice(budget, r.extractor, name, float(r.n_rules),
                                     float(r.fidelity_weighted), float(r.valid_pct),
                                     float(getattr(r, "valid_pct_reachable", math.nan)),
                                     float(r.rules_rescue_rate),
                                     vocabulary=vocab if isinstance(vocab, str) else None,
                                     ceiling=float(getattr(r, "fidelity_ceiling", math.nan))),
                          int(r.max_rules)))
    if not found:
        return None
    best, size = max(found, key=lambda f: (f[0].fidelity_weighted, -f[0].n_rules))
    return replace(best, planned=_front_planned(out, best.source, agent, best.extractor, size))


def read_fronts(out: Path) -> dict[str, pd.DataFrame]:
    """Every ``fronts*/fronts.csv`` of a study (``benchmarks.fronts``), by folder name."""
    found = {}
    for path in sorted(Path(out).glob("fronts*/fronts.csv")):
        frame = pd.read_csv(path)
        if {"agent", "extractor", "max_rules", "fidelity_weighted"} <= set(frame.columns):
            found[path.parent.name] = frame
    return found


def study_verdict(summary: pd.DataFrame, comp: pd.DataFrame, out: Path,
                  seed: int = 0) -> list[AgentVerdict]:
    """One ``AgentVerdict`` per agent of the study (its ceiling and baselines included)."""
    ok = summary[summary.status == "ok"] if len(summary) else summary
    if ok.empty or "agent_rescue_rate" not in ok:
        return []
    fronts = read_fronts(out)
    mean_of = {a: float(_per_seed(ok, a, "agent_rescue_rate").mean()) for a in ok.agent.unique()}
    floor = mean_of.get(FLOOR)
    baseline = mean_of.get(BASELINE)
    ceiling_agent = next((a for a in CEILINGS if a in mean_of), None)
    ceiling = mean_of.get(ceiling_agent) if ceiling_agent else None
    verdicts = []
    for agent in sorted(mean_of, key=lambda a: -mean_of[a]):
        rates = _per_seed(ok, agent, "agent_rescue_rate")
        point, low, high = bootstrap_ci(rates.to_numpy(dtype=float), seed=seed)
        v = AgentVerdict(agent, float(point), float(low), float(high), len(rates), floor,
                         baseline, ceiling, ceiling_agent)
        if agent != FLOOR and floor is not None:
            v.vs_floor = paired_difference(rates, _per_seed(ok, FLOOR, "agent_rescue_rate"),
                                           seed)
            if v.rescue < floor:
                v.flags.append(f"rescues less than random play ({v.rescue:.3f} < {floor:.3f}, "
                               f"{v.vs_floor.text()}): a learner below the floor is a bug or "
                               "an unlearnt budget")
        if agent not in (BASELINE, FLOOR) and baseline is not None:
            v.vs_baseline = paired_difference(rates, _per_seed(ok, BASELINE,
                                                               "agent_rescue_rate"), seed)
        if ceiling is not None and agent != ceiling_agent and v.rescue > ceiling + 1e-9:
            v.flags.append(f"rescues more than the ceiling ({ceiling_agent} {ceiling:.3f}): "
                           "a bug")
        v.flags += _rules_beating(ok, agent, out, seed)
        for budget in RULE_BUDGETS:
            choices = [c for c in (_from_cells(comp, summary, agent, budget, out),
                                   _from_fronts(fronts, agent, budget, out)) if c is not None]
            v.best[budget] = max(choices, key=lambda c: (c.fidelity_weighted, -c.n_rules)) \
                if choices else None
        verdicts.append(v)
    return verdicts


def _rules_beating(ok: pd.DataFrame, agent: str, out: Path, seed: int) -> list[str]:
    """Extractors whose rules alone rescue more than their agent on the same episodes."""
    if "rules_rescue_rate" not in ok:
        return []
    flags = []
    for extractor, rows in ok[ok.agent == agent].groupby("extractor"):
        by_seed = rows.set_index("seed")
        diff = paired_difference(by_seed["rules_rescue_rate"], by_seed["agent_rescue_rate"],
                                 seed)
        if not diff.mean > 0.005:
            continue
        if diff.known and not diff.significant:
            continue
        first = rows.sort_values("seed").iloc[0]
        planned = planned_features(out / cell_relpath(first.preset, agent, extractor,
                                                      int(first.seed)) / "rules.json")
        why = (f"its rules read planned features ({', '.join(planned)}), which follow a "
               "planner where the agent errs" if planned else "reason not known")
        flags.append(f"{extractor} rules rescue more than their agent ({diff.text()}): {why}")
    return flags


# --- writing it ------------------------------------------------------------------------------
def _rate(x: float | None) -> str:
    return "—" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{x:.3f}"


def _choice_text(c: RuleChoice | None) -> str:
    if c is None:
        return "none"
    where = "" if c.source == "cells" else f" ({c.source})"
    plans = f"; reads planned {', '.join(c.planned)}" if c.planned else ""
    over = f" over {c.vocabulary}" if c.vocabulary else ""
    ceiling = "" if math.isnan(c.ceiling) else f" (ceiling {c.ceiling:.3f})"
    return (f"{c.extractor}{where}: {c.n_rules:.0f} rules{over}, weighted fidelity "
            f"{c.fidelity_weighted:.3f}{ceiling}, valid {c.valid_pct:.1f}%, rules rescue "
            f"{_rate(c.rules_rescue_rate)}{plans}")


def verdict_markdown(verdicts: list[AgentVerdict]) -> str:
    if not verdicts:
        return "No finished cell with agent figures yet.\n"
    head = ["agent", "rescue [95% CI]", "floor (random)", "nearest", "ceiling", "gap closed",
            "vs nearest (paired)", *[f"best within {b} rules" for b in RULE_BUDGETS]]
    rows = []
    for v in verdicts:
        ci = f" [{v.low:.3f}, {v.high:.3f}]" if v.n_seeds >= MIN_SEEDS_FOR_CI else \
            f" ({v.n_seeds} seed{'s' if v.n_seeds != 1 else ''})"
        ceiling = f"{_rate(v.ceiling)} ({v.ceiling_agent})" if v.ceiling_agent else "—"
        rows.append([f"**{v.agent}**", _rate(v.rescue) + ci, _rate(v.floor), _rate(v.baseline),
                     ceiling, "—" if v.gap_closed is None else f"{v.gap_closed:.2f}",
                     v.vs_baseline.text() if v.vs_baseline else "—",
                     *[_choice_text(v.best.get(b)) for b in RULE_BUDGETS]])
    text = "\n".join(["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
                     + ["| " + " | ".join(row) + " |" for row in rows]) + "\n"
    flags = [f"- **{v.agent}**: {flag}" for v in verdicts for flag in v.flags]
    text += "\n" + ("Flags:\n" + "\n".join(flags) + "\n" if flags else
                    "No flags: no learner below random play, no rules beating their agent.\n")
    text += ("\nDifferences are paired by seed (the same held-out layouts): the mean and a "
             "seeded 95% bootstrap interval of the paired difference; with 5 seeds a two-sided "
             "Wilcoxon test cannot reach p < 0.0625, so it is not used. Fewer than "
             f"{MIN_SEEDS_FOR_CI} seeds: too few to tell. *Best within N rules*: the highest "
             "weighted fidelity among the study's cells and its fronts with at most N rules; "
             "its *ceiling* is the most any rule set in the same vocabulary could reach on the "
             "same held-out states (each distinct feature row given its weighted majority "
             "action; shown where the record has it); "
             "*planned* features are computed by a search around obstacles, so a rule reading "
             "them copies a planner.\n")
    return text


def verdict_records(verdicts: list[AgentVerdict]) -> list[dict]:
    """JSON-ready (``verdict.json``, the site)."""
    def diff(d):
        return None if d is None else {"mean": d.mean, "low": d.low, "high": d.high,
                                       "n_seeds": d.n_seeds, "text": d.text()}

    def clean(x):
        return None if isinstance(x, float) and not np.isfinite(x) else x

    out = []
    for v in verdicts:
        out.append({
            "agent": v.agent, "rescue": v.rescue, "low": clean(v.low), "high": clean(v.high),
            "n_seeds": v.n_seeds, "floor": v.floor, "baseline": v.baseline,
            "ceiling": v.ceiling, "ceiling_agent": v.ceiling_agent, "gap_closed": v.gap_closed,
            "vs_floor": diff(v.vs_floor), "vs_baseline": diff(v.vs_baseline), "flags": v.flags,
            "best": {str(b): None if c is None else {
                **{k: clean(x) if isinstance(x, float) else x for k, x in c.__dict__.items()},
                "text": _choice_text(c)} for b, c in v.best.items()}})
    return out


def read_verdict_lines(path: Path) -> list[str]:
    """The closing summary's lines from a written ``verdict.json``."""
    records = json.loads(Path(path).read_text())
    lines = []
    for r in records:
        ref = ", ".join(f"{name} {_rate(r[key])}" for name, key in
                        (("floor", "floor"), ("nearest", "baseline"),
                         (f"ceiling ({r['ceiling_agent']})", "ceiling")) if r[key] is not None)
        gap = f", gap closed {r['gap_closed']:.2f}" if r["gap_closed"] is not None else ""
        lines.append(f"{r['agent']}: rescue {_rate(r['rescue'])} ({ref}{gap})")
        lines += [f"  ! {flag}" for flag in r["flags"]]
        for budget, c in r["best"].items():
            lines.append(f"  best within {budget} rules: {c['text'] if c else 'none'}")
    return lines
