"""benchmarks.fronts on a tiny study: every (extractor, size) row, bounded rule counts, resume,
and a clear exit 2 when the study lacks the agent."""

import json

import pandas as pd

from benchmarks import fronts
from benchmarks.run import main as run_study
from extractors.formats import read_rules_json


def test_fronts_on_a_tiny_study(tmp_path, capsys):
    study = tmp_path / "study"
    assert run_study(["--preset", "tiny", "--agent", "qtable", "--extractor", "tree",
                      "--seeds", "0", "--out", str(study), "--quiet"]) == 0
    args = ["--study", str(study), "--preset", "tiny", "--agents", "qtable", "--extractors",
            "tree", "rer", "--sizes", "2", "4", "--seeds", "0", "--quiet"]
    assert fronts.main(args) == 0
    out = study / "fronts"
    rows = sorted(p for p in (out / "rows").rglob("rules*.json")
                  if not p.name.endswith(".ruleset.json"))
    assert len(rows) == 4
    for path in rows:
        row = json.loads(path.read_text())
        assert 1 <= row["n_rules"] <= row["max_rules"]
        # Each row keeps the rule set it scored.
        kept = read_rules_json(fronts.ruleset_path(out, "qtable", row["extractor"], 0,
                                                   row["max_rules"]))
        assert len(kept) == row["n_rules"]
        assert 0.0 <= row["fidelity_weighted"] <= 1.0 and 0.0 <= row["rules_rescue_rate"] <= 1.0
    summary = pd.read_csv(out / "fronts.csv")
    assert set(summary["max_rules"]) == {2, 4} and (summary["n_seeds"] == 1).all()
    md = (out / "fronts.md").read_text()
    assert "Smallest rule set" in md and "Within the goals' budgets" in md
    # Both extractors have a point within both budgets (sizes 2 and 4 <= 16 <= 64).
    goals = md.split("Within the goals' budgets")[1].split("## Every point")[0]
    assert goals.count("| qtable | ") == 2
    assert {"valid_pct_reachable", "reachable_pairs_pct"} <= set(json.loads(rows[0].read_text()))
    assert (out / "fronts.png").read_bytes()[:4] == b"\x89PNG"
    # A rerun finds every row done and changes none of them.
    before = {p: p.read_text() for p in rows}
    assert fronts.main(args) == 0
    assert {p: p.read_text() for p in rows} == before
    # An agent the study never trained: one line, exit 2, nothing written.
    capsys.readouterr()
    assert fronts.main(["--study", str(study), "--preset", "tiny", "--agents", "random",
                        "--sizes", "2", "--seeds", "0", "--out", str(tmp_path / "f2")]) == 2
    err = capsys.readouterr().err
    assert "holds no trained agent" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "f2" / "fronts.csv").exists()
