"""The library comparison script on a hand-made study folder."""

from __future__ import annotations

import json
import math

import numpy as np
import pandas as pd
import pytest

from benchmarks.scripts.libraries import (
    comparison,
    curve_rescue,
    curve_rescue_at_steps,
    library_of,
    main,
)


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
            rows.append({"preset": "p", "agent": agent, "extractor": "tree", "seed": seed,
                         "status": "ok",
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


def test_the_curve_at_a_time_reads_the_episodes_that_ended_just_before_it():
    # Ten episodes of 10 steps in 100 s: episode i ends at 10 (i + 1) s. The first five rescue
    # nothing, the last five all 4 survivors.
    curve = pd.DataFrame({"episode": range(10), "return": 0.0, "steps": 10,
                          "rescued": [0] * 5 + [4] * 5, "battery_out": False})
    assert curve_rescue(curve, 4, 100.0, at=50.0, window=0.2) == 0.0  # episodes 4 (40 s), 5
    assert curve_rescue(curve, 4, 100.0, at=100.0, window=0.2) == 1.0
    assert curve_rescue(curve, 4, 100.0, at=60.0, window=0.25) == 0.5  # ends at 50 s and 60 s
    assert math.isnan(curve_rescue(curve, 4, 100.0, at=5.0))  # no episode had ended


def test_the_curve_at_a_step_count_reads_the_episodes_that_ended_just_before_it():
    curve = pd.DataFrame({"episode": range(10), "return": 0.0, "steps": 10,
                          "rescued": [0] * 5 + [4] * 5, "battery_out": False})
    assert curve_rescue_at_steps(curve, 4, 50, window=0.2) == 0.0  # episodes ending at 40, 50
    assert curve_rescue_at_steps(curve, 4, 60, window=0.25) == 0.5
    assert curve_rescue_at_steps(curve, 4, 100) == 1.0
    assert curve_rescue_at_steps(curve, 4, 105) == 1.0  # the last episode unfinished
    assert math.isnan(curve_rescue_at_steps(curve, 4, 200))  # the training took far fewer


def test_equal_time_figures_come_from_each_agent_s_curve(tmp_path):
    rows = [{"preset": "p", "agent": agent, "extractor": "tree", "seed": 0, "status": "ok",
             "agent_rescue_rate": 0.5, "agent_explore_rescue_rate": 0.5,
             "agent_mean_return": -100.0, "training_seconds": seconds,
             "fidelity_weighted": 0.5, "rules_rescue_rate": 0.4}
            for agent, seconds in (("ppo", 50.0), ("torchrl-ppo", 100.0))]
    study = _study(tmp_path, rows)
    for agent, seconds in (("ppo", 50.0), ("torchrl-ppo", 100.0)):
        folder = study / "agents" / "p" / agent / "seed0"
        folder.mkdir(parents=True)
        (folder / "training.json").write_text(json.dumps(
            {"training_seconds": seconds, "settings": {"env": {"n_survivors": 4}}}))
        pd.DataFrame({"episode": range(10), "return": 0.0, "steps": 10,
                      "rescued": [0] * 5 + [4] * 5, "battery_out": False}).to_csv(
            folder / "curve.csv", index=False)
    got = comparison(study, None)[0].set_index("agent")
    assert (got["equal_time_s"] == 50.0).all()
    # torchrl-ppo at 50 of its 100 s is still in its first, rescue-less half.
    assert got.loc["torchrl-ppo", "curve_rescue_at_equal_time"] == 0.0
    assert got.loc["torchrl-ppo", "curve_rescue_at_end"] == 1.0
    assert got.loc["ppo", "curve_rescue_at_equal_time"] == 1.0


def test_no_curves_no_equal_time_figure(tmp_path):
    """A published study keeps its curves local: the figure is NaN, not a crash."""
    rows = [{"preset": "p", "agent": "ppo", "extractor": "tree", "seed": 0, "status": "ok",
             "agent_rescue_rate": 0.5, "agent_explore_rescue_rate": 0.5,
             "agent_mean_return": -100.0, "training_seconds": 10.0,
             "fidelity_weighted": 0.5, "rules_rescue_rate": 0.4}]
    study = _study(tmp_path, rows)
    (study / "agents" / "p" / "ppo" / "seed0").mkdir(parents=True)
    got = comparison(study, None)[0]
    assert math.isnan(got.loc[0, "curve_rescue_at_equal_time"])


def test_a_world_without_an_oracle_takes_its_planner_as_the_rescue_ceiling(tmp_path):
    def row(agent, seed, rescue, ret=-100.0):
        return {"preset": "p", "agent": agent, "extractor": "tree", "seed": seed,
                "status": "ok", "agent_rescue_rate": rescue, "agent_explore_rescue_rate": rescue,
                "agent_mean_return": ret, "training_seconds": 10.0, "fidelity_weighted": 0.5,
                "rules_rescue_rate": 0.4}

    study = _study(tmp_path, [row("ppo", s, 0.5) for s in range(3)]
                   + [row("torchrl-ppo", s, 0.4 + 0.01 * s) for s in range(3)])
    base = tmp_path / "base"
    base.mkdir()
    pd.DataFrame([row(a, s, r, -50.0) for s in range(3) for a, r in
                  (("random", 0.1), ("nearest", 0.7), ("planner", 0.95))]).to_csv(
        base / "summary.csv", index=False)
    table, refs = comparison(study, base)
    assert set(refs) == {"random", "nearest", "planner"}
    assert refs["planner"]["rescue"] == pytest.approx(0.95)
    assert table["normalised_return"].isna().all()  # only an oracle's return normalises
    got = table.set_index("agent")
    # Three seeds: Student's t on the paired differences -0.10, -0.09, -0.08 (sd 0.01;
    # t(0.975, 2) = 4.3027 from the tables), half-width 4.3027 * 0.01 / sqrt(3) = 0.0248.
    assert got.loc["torchrl-ppo", "difference_to_best"] == \
        "-0.0900 [-0.1148, -0.0652] vs ppo: excludes 0, t interval over 3 seeds"


def test_t_interval_by_hand_and_with_too_few_values():
    from benchmarks.stats import t_interval

    mean, low, high = t_interval([1.0, 2.0, 3.0, np.nan])
    assert mean == 2.0 and (low, high) == pytest.approx((2 - 2.4841, 2 + 2.4841), abs=1e-4)
    one = t_interval([0.5])
    assert one[0] == 0.5 and math.isnan(one[1]) and math.isnan(one[2])
