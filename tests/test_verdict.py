"""The study's verdict on hand-made summaries: floor, baseline and ceiling, the flags, the
paired differences and the best rule set within a budget."""

from __future__ import annotations

import pandas as pd

from benchmarks.report import comparison
from benchmarks.verdict import paired_difference, study_verdict, verdict_markdown


def _summary(seeds=range(5)):
    rows = []
    rescue = {"random": 0.50, "nearest": 0.70, "oracle": 0.90, "learner": 0.45, "good": 0.80}
    for agent, rate in rescue.items():
        for s in seeds:
            for ext, n_rules, fid, rules_rescue in (("tree", 32, 0.9, rate + 0.05),
                                                    ("small", 8, 0.7, rate)):
                rows.append({"preset": "p", "agent": agent, "extractor": ext, "seed": s,
                             "status": "ok", "agent_rescue_rate": rate + 0.001 * s,
                             "rules_rescue_rate": rules_rescue + 0.001 * s,
                             "fidelity_weighted": fid, "n_rules": n_rules, "valid_pct": 90.0,
                             "valid_pct_reachable": 95.0})
    return pd.DataFrame(rows)


def test_flags_floor_and_rules_beating_their_agent(tmp_path):
    summary = _summary()
    verdicts = {v.agent: v for v in study_verdict(summary, comparison(summary), tmp_path)}
    learner = verdicts["learner"]
    assert (learner.floor, learner.baseline, learner.ceiling_agent) == (0.502, 0.702, "oracle")
    assert any("less than random play" in f for f in learner.flags)
    assert any(f.startswith("tree rules rescue more than their agent") for f in learner.flags)
    good = verdicts["good"]
    assert round(good.gap_closed, 3) == 0.5 and good.vs_baseline.significant
    assert not any("random play" in f for f in good.flags)
    assert good.best[16].extractor == "small" and good.best[64].extractor == "tree"
    text = verdict_markdown(list(verdicts.values()))
    assert "| **good** |" in text and "Flags:" in text


def test_too_few_seeds_to_tell(tmp_path):
    diff = paired_difference(pd.Series([0.6, 0.7]), pd.Series([0.5, 0.5]))
    assert not diff.known and "too few seeds to tell" in diff.text()
    summary = _summary(seeds=range(3))
    verdicts = {v.agent: v for v in study_verdict(summary, comparison(summary), tmp_path)}
    assert "too few seeds" in verdicts["good"].vs_baseline.text()


def test_planned_features_from_the_readable_text_and_from_a_front_s_kept_rules(tiny_study,
                                                                               tmp_path):
    """Where a cell's rules.json is left local (RER's), its readable text names the planned
    features its rules read; a front's best row names those of the rule set it kept."""
    import shutil

    from benchmarks.fronts import ruleset_path
    from benchmarks.verdict import _from_fronts, planned_features

    cell = tmp_path / "cell"
    shutil.copytree(tiny_study / "cells/tiny/qtable/tree/seed0", cell)
    planned = planned_features(cell / "rules.json")
    assert planned and set(planned) <= {"survivor_path", "charger_path"}
    (cell / "rules.json").unlink()
    assert planned_features(cell / "rules.json") == planned
    (cell / "rules_readable.txt").unlink()
    assert planned_features(cell / "rules.json") == ()
    # A front whose row kept its rule set, and one written before fronts kept them.
    kept = ruleset_path(tmp_path / "fronts-a", "qtable", "tree", 0, 8)
    kept.parent.mkdir(parents=True)
    shutil.copy(tiny_study / "cells/tiny/qtable/tree/seed0/rules.json", kept)
    row = {"agent": "qtable", "extractor": "tree", "max_rules": 8, "n_rules": 8.0,
           "fidelity_weighted": 0.9, "valid_pct": 90.0, "rules_rescue_rate": 0.5}
    for folder, want in (("fronts-a", planned), ("fronts-b", ())):
        best = _from_fronts({folder: pd.DataFrame([row])}, "qtable", 16, tmp_path)
        assert best.source == folder and best.planned == want
