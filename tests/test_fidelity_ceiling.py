"""The fidelity-ceiling script: its held-out models and its split by reachability, on a tiny
study."""

from __future__ import annotations

import math

import numpy as np
import pytest

from benchmarks.scripts.fidelity_ceiling import _share, main, measure


def test_a_policy_of_the_features_meets_every_ceiling(tiny_study):
    # nearest-first follows survivor_path, else Up: a function of the symbolic features that a
    # tree of six leaves (one per survivor_path value) writes down exactly.
    (row,) = measure(tiny_study, "nearest", 0, ["symbolic"], None, "gap-visits", leaves=8)
    assert row["in_sample_bound"] == 1.0
    assert row["tree_8"] == pytest.approx(1.0)
    assert row["held_out_boosted"] == pytest.approx(1.0)
    assert row["tree_8_reachable"] == pytest.approx(1.0)


def test_a_split_figure_is_its_parts_weighed_by_their_shares():
    actions = np.array([0, 1, 2, 3, 0])
    predicted = np.array([0, 2, 2, 3, 1])  # agrees on states 0, 2 and 3
    w = np.array([1.0, 2.0, 3.0, 0.5, 1.5])
    mask = np.array([True, True, False, False, True])
    share = w[~mask].sum() / w.sum()
    assert _share(predicted, actions, w) == pytest.approx(
        share * _share(predicted, actions, w, ~mask)
        + (1 - share) * _share(predicted, actions, w, mask))
    assert _share(predicted, actions, w, mask) == pytest.approx(1.0 / 4.5)
    assert math.isnan(_share(predicted, actions, w, np.zeros(5, dtype=bool)))


def test_the_bounded_tree_splits_by_reachability(tiny_study):
    rows = measure(tiny_study, "qtable", 0, ["symbolic", "perception"], None, "gap-visits",
                   leaves=4, boosted=False)
    for row in rows:
        # The tiny preset's one obstacle cannot wall a survivor off: every held-out state is
        # one where a survivor is reachable, so the reachable figure is the whole figure.
        assert row["unreachable_weight"] == 0.0
        assert math.isnan(row["tree_4_unreachable"])
        assert row["tree_4_reachable"] == row["tree_4"] <= row["in_sample_bound"] + 1e-12
        assert math.isnan(row["held_out_boosted"])  # skipped


def test_bad_arguments_are_one_line_errors(tiny_study, capsys):
    with pytest.raises(SystemExit) as exc:
        main([str(tiny_study), "--agents", "qtable", "--leaves", "1"])
    assert exc.value.code == 2
    assert "--leaves must be at least 2, got 1" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exc:
        main([str(tiny_study / "nope"), "--agents", "qtable"])
    assert exc.value.code == 2 and "does not exist" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exc:
        main([str(tiny_study), "--agents", "qtable", "ppo", "--seeds", "0", "9"])
    assert exc.value.code == 2
    assert "has no cell of qtable seed 9, ppo seed 0, ppo seed 9" in capsys.readouterr().err
