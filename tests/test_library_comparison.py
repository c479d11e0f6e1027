"""The library comparison script on a hand-made study folder."""

from __future__ import annotations

import json

import pandas as pd

from benchmarks.scripts.libraries import comparison, library_of, main


def test_library_of_reads_the_prefix():
    assert library_of("ppo") == ("ppo", "Stable-Baselines3")
    assert library_of("torchrl-dqn") == ("dqn", "TorchRL")
    assert library_of("rllib-ppo") == ("ppo", "RLlib")


def _study(tmp_path, rows):
    out = tmp_path / "study"
    out.mkdir()
    pd.DataFrame(rows).to_csv(out / "summary.csv", index=False)
    for agent in {r["agent"] for r in rows}:
        cell = out / "cells" / "p" / agent / "tree" / "seed0"
        cell.mkdir(parents=True)
        (cell / "config.json").write_text(json.dumps(
            {"settings": {"agent": {"name": agent, "budget": 1000}}}))
    return out


def test_paired_differences_to_the_best_library(tmp_path, capsys):
    rows = []
    for seed in range(5):
        for agent, rescue in (("ppo", 0.7 + 0.01 * seed), ("torchrl-ppo", 0.6 + 0.01 * seed)):
            rows.append({"agent": agent, "extractor": "tree", "seed": seed, "status": "ok",
                         "agent_rescue_rate": rescue, "agent_explore_rescue_rate": rescue,
                         "agent_mean_return": -100.0, "training_seconds": 10.0,
                         "fidelity_weighted": 0.5, "rules_rescue_rate": 0.4})
    study = _study(tmp_path, rows)
    table, refs = comparison(study, None)
    got = table.set_index("agent")
    assert got.loc["ppo", "difference_to_best"] == "best"
    assert got.loc["torchrl-ppo", "difference_to_best"].startswith("-0.1000")
    assert got.loc["torchrl-ppo", "difference_to_best"].endswith("excludes 0")
    assert got.loc["ppo", "steps_per_s"] == 100.0 and refs == {}
    assert main(["--study", str(study)]) == 0
    assert "| ppo | 0.7000 | 0.7100 |" in capsys.readouterr().out
    assert main(["--study", str(tmp_path / "nothing")]) == 2
