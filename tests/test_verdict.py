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
