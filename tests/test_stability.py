"""The stability script: agreement between rule sets of different seeds, and of two experience
samples of one agent, on one fixed set of held-out states."""

from __future__ import annotations

import math

import numpy as np
import pytest

from benchmarks.scripts.stability import agreement, main, measure, pairwise


def test_agreement_plain_and_weighted():
    a, b = np.array([0, 1, 2, 3]), np.array([0, 1, 0, 0])
    assert agreement(a, b) == 0.5
    assert agreement(a, b, np.array([3.0, 1.0, 0.0, 0.0])) == 1.0
    assert agreement(a, b, np.array([0.0, 0.0, 1.0, 3.0])) == 0.0
    assert math.isnan(agreement(a, b, np.zeros(4)))


def test_pairwise_takes_every_pair_once():
    acts = {0: np.array([0, 0, 0, 0]), 1: np.array([0, 0, 1, 1]), 2: np.array([1, 1, 1, 1])}
    got = pairwise(acts, np.ones(4))
    assert got["pairs"] == 3
    assert got["plain"] == pytest.approx((0.5 + 0.0 + 0.5) / 3)
    assert (got["plain_min"], got["plain_max"]) == (0.0, 0.5)
    assert got["matrix"][1][1] == 1.0 and got["matrix"][0][2] == 0.0


def test_a_tiny_study_s_rules_and_agents(tiny_study, capsys, tmp_path):
    res = measure(tiny_study, "qtable", "tree", resample=True)
    assert res["seeds"] == [0, 1] and res["states"] > 0
    for key in ("rules", "agents"):
        assert res[key]["pairs"] == 1 and 0.0 <= res[key]["plain"] <= 1.0
    assert 0.0 <= res["resample"]["plain"] <= 1.0 and res["resample"]["n_rules"] >= 1
    # Seed 0's rules against its own agent on its own held-out states: the cell's fidelity.
    import json

    metrics = json.loads((tiny_study / "cells/tiny/qtable/tree/seed0/metrics.json").read_text())
    assert res["rules_vs_own_agent"][0] == pytest.approx(metrics["fidelity_weighted"])
    assert main(["--study", str(tiny_study), "--agent", "qtable", "--extractor", "tree",
                 "--plot", str(tmp_path / "s.png")]) == 0
    assert "rule sets of different seeds" in capsys.readouterr().out
    assert (tmp_path / "s.png").stat().st_size > 0


def test_bad_names_are_one_line_errors(tiny_study, capsys):
    assert main(["--study", str(tiny_study), "--agent", "qtable", "--extractor", "nope"]) == 2
    assert "no cells of agent 'qtable' with extractor 'nope'" in capsys.readouterr().err
    assert main(["--study", str(tiny_study), "--agent", "qtable", "--extractor", "tree",
                 "--seeds", "0", "7"]) == 2
    assert "seed(s) [7]" in capsys.readouterr().err
    assert main(["--study", str(tiny_study), "--agent", "qtable", "--extractor", "tree",
                 "--seeds", "0"]) == 2
    assert "two seeds or more" in capsys.readouterr().err


def test_refitting_on_the_study_s_own_sample_gives_the_published_rules(tiny_study, monkeypatch):
    """The resample path is the study's: on the cell's own experience seed it rebuilds the
    published rule set, so whatever a second sample changes is the sample's doing."""
    import benchmarks.scripts.stability as stability

    monkeypatch.setattr(stability, "RESAMPLE_OFFSET", 0)
    res = measure(tiny_study, "qtable", "tree", seeds=[0], resample=True)
    assert res["resample"]["plain"] == 1.0 and res["resample"]["weighted"] == 1.0


def test_a_front_s_rule_sets_in_place_of_the_cells(tiny_study, tmp_path, capsys):
    """--fronts compares the rule sets a front kept; seed 0's set against its own agent on its
    own held-out states is the front row's weighted fidelity."""
    import json

    from benchmarks import fronts

    out = tmp_path / "fronts"
    assert fronts.main(["--study", str(tiny_study), "--preset", "tiny", "--agents", "qtable",
                        "--extractors", "tree", "--sizes", "3", "--seeds", "0", "1",
                        "--quiet", "--out", str(out)]) == 0
    res = measure(tiny_study, "qtable", "tree", fronts=out, max_rules=3)
    assert res["rules"]["pairs"] == 1 and res["max_rules"] == 3
    row = json.loads((out / "rows/qtable/tree/seed0/rules3.json").read_text())
    assert res["rules_vs_own_agent"][0] == pytest.approx(row["fidelity_weighted"])
    base = ["--study", str(tiny_study), "--agent", "qtable", "--extractor", "tree"]
    assert main([*base, "--fronts", str(out), "--max-rules", "5"]) == 2
    err = capsys.readouterr().err
    assert "no 5-rule set" in err and "sizes kept there: [3]" in err
    assert len(err.strip().splitlines()) == 1
    assert main([*base, "--fronts", str(out)]) == 2
    assert "go together" in capsys.readouterr().err
