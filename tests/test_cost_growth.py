"""The cost table's study columns (benchmarks.scripts.cost_growth.study_costs) from a
hand-made summary."""

import pandas as pd
import pytest

from benchmarks.scripts.cost_growth import study_costs, table


def test_study_costs_count_each_training_once_and_name_each_learner(tmp_path):
    rows = []
    for agent, seconds in (("random", [1.0, 1.0]), ("nearest", [2.0, 2.0]),
                           ("planner", [3.0, 3.0]), ("qtable", [10.0, 30.0]),
                           ("ppo", [100.0, 200.0])):
        for seed, t in enumerate(seconds):
            for extractor in ("tree", "viper"):  # two cells share one training
                rows.append({"agent": agent, "extractor": extractor, "seed": seed,
                             "training_seconds": t, "experience_seconds": 0.5,
                             "extraction_seconds": 0.25, "validation_seconds": 0.25})
    pd.DataFrame(rows).to_csv(tmp_path / "summary.csv", index=False)
    costs = study_costs(tmp_path)
    assert costs["cells"] == 20
    assert costs["learners"] == {"ppo": (150.0, 2), "qtable": (20.0, 2)}
    assert costs["total_s"] == pytest.approx(2 * (1 + 2 + 3) + 40 + 300 + 20 * 1.0)
    line = table([{"world": "w", "cells": 4, "gym": 1.0, "vector": 1.0, "qtable_s": 1.0,
                   "oracle_s": None, "plan_mib": 0.0, "planner_s": 0.1, "study": costs}])
    assert line.splitlines()[-1].endswith("| ppo 150 (2), qtable 20 (2) |")
    assert study_costs(tmp_path / "missing") is None
