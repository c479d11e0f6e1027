"""Named vocabularies: what each computes, that rules over it stay within it, and round trips."""

import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from agents.base import Agent
from dzenv.concepts import KEY_NAMES, KEY_VOCABULARY, key_vector_batch
from dzenv.config import EnvConfig
from dzenv.features import FEATURE_NAMES, WALL
from dzenv.vocabularies import (
    VOCABULARIES,
    WINDOW_OFFSETS,
    feature,
    time_left_levels,
    vocabulary,
)
from extractors.experience import collect_experience
from extractors.formats import from_json, parse_readable, to_json, to_readable
from extractors.ruleset import Predicate, Rule, RuleSet
from extractors.tree import TreeExtractor
from extractors.validator import fidelity_coverage, heldout_states

CFG = EnvConfig()


class BeaconAgent(Agent):
    """Towards the nearest survivor's beacon; down when none is left (a perceived policy)."""

    name = "beacon-test"

    def learn(self, budget, progress=False):
        raise NotImplementedError

    def action_values(self, states):
        f = states.symbolic(self.env_config.max_battery)
        s = f[:, FEATURE_NAMES.index("survivor")]
        act = np.where(s >= 2, s - 2, 1)
        q = np.tile([-3.0, -2.0, -4.0, -5.0], (len(states), 1))
        q[np.arange(len(states)), act] = 0.0
        return q


@pytest.fixture(scope="module")
def exp():
    return collect_experience(BeaconAgent(CFG), CFG, n_episodes=20, seed=0)


@pytest.fixture(scope="module")
def held():
    return heldout_states(BeaconAgent(CFG), CFG, n_episodes=10, seed=3)


def test_perception_plans_nothing_and_concepts_hold_every_planned_feature():
    assert vocabulary("perception").planned == ()
    assert vocabulary("window").planned == ()
    assert vocabulary("perception-plus").planned == ()
    planned = {f.name for f in KEY_VOCABULARY if f.planned}
    assert set(vocabulary("concepts").planned) == planned
    assert set(vocabulary("symbolic").planned) == {"survivor_path", "charger_path"}
    with pytest.raises(ValueError, match="unknown vocabulary 'perceptoin'; known: symbolic"):
        vocabulary("perceptoin")
    with pytest.raises(ValueError, match="unknown feature 'survivr'"):
        feature("survivr")


def test_each_vocabulary_computes_what_the_reference_features_say(held):
    full = key_vector_batch(held.grids, held.rows, held.cols, held.known_batteries(20), 20,
                            held.known_steps(), CFG.step_limit, held.deadline_cells())
    assert np.array_equal(vocabulary("symbolic").compute(held, 20, CFG.step_limit),
                          held.symbolic(20))
    for name in ("perception", "concepts"):
        v = vocabulary(name)
        want = full[:, [KEY_NAMES.index(n) for n in v.names]]
        assert np.array_equal(v.compute(held, 20, CFG.step_limit), want), name
    # Rollouts know their steps: the time left takes more than one level on the thesis world.
    assert len(np.unique(full[:, KEY_NAMES.index("time_left")])) > 1


@given(st.lists(st.integers(-5, 130), min_size=1, max_size=50), st.integers(0, 120))
@settings(max_examples=60, deadline=None)
def test_time_left_levels_match_the_concept(steps, limit):
    from dzenv.concepts import concept_features
    from dzenv.episode import NO_DEADLINES

    grid = np.zeros((4, 4), dtype=np.int8)
    want = [concept_features(grid, 0, 0, 5, 20, max(s, 0), limit, NO_DEADLINES)[4]
            for s in steps]
    assert time_left_levels(np.maximum(steps, 0), limit).tolist() == want


def test_the_window_reads_the_cells_around_the_agent(held):
    v = vocabulary("window")
    rows = v.compute(held, 20, CFG.step_limit)
    assert rows.shape == (len(held), len(WINDOW_OFFSETS) + 2)
    for i in range(0, len(held), 7):
        for k, (dr, dc) in enumerate(WINDOW_OFFSETS):
            r, c = held.rows[i] + dr, held.cols[i] + dc
            inside = 0 <= r < 4 and 0 <= c < 4
            assert rows[i, k] == (held.grids[i, r, c] if inside else WALL)
    sym = held.symbolic(20)
    for name in ("up", "down", "left", "right", "here", "battery"):
        assert np.array_equal(rows[:, v.index(name)], sym[:, FEATURE_NAMES.index(name)])


def test_perception_plus_counts_and_looks_along_lines():
    from dzenv.batch import StateBatch

    # The agent at row 1, column 1 (on an empty cell) of:
    #   S . X .
    #   . . . S
    #   C . S .
    #   . S . S
    grid = np.array([[2, 0, 1, 0], [0, 0, 0, 2], [3, 0, 2, 0], [0, 2, 0, 2]], dtype=np.int8)
    states = StateBatch(grid[None], np.array([1]), np.array([1]), np.array([11]),
                        np.array([5]))
    v = vocabulary("perception-plus")
    row = dict(zip(v.names, v.compute(states, 20, 100)[0], strict=True))
    label = {name: v.features[v.index(name)].values[row[name]] for name in v.names}
    assert row["survivors_up"] == 1 and row["survivors_down"] == 3  # counts, capped at 3+
    assert label["survivors_down"] == "3+" and row["survivors_left"] == 1
    assert row["survivors_right"] == 3
    # Quarters: (2,2) is as far down as right, so it counts for both; (0,0) for up and left.
    assert (row["survivors_cone_up"], row["survivors_cone_down"]) == (1, 3)
    assert (row["survivors_cone_left"], row["survivors_cone_right"]) == (1, 3)
    assert (row["chargers_left"], row["chargers_down"], row["chargers_up"]) == (1, 1, 0)
    # Lines: up and left one free cell then the border; right and down one, then a survivor.
    assert (label["run_up"], label["sight_up"]) == ("1", "wall")
    assert (label["run_right"], label["sight_right"]) == ("1", "survivor")
    assert (label["run_down"], label["sight_down"]) == ("1", "survivor")
    assert (label["run_left"], label["sight_left"]) == ("1", "wall")
    assert label["battery_eighths"] == "4/8"  # 8 * 11 // 20


def test_ordinal_columns_read_at_least_and_rules_keep_the_threshold():
    v = vocabulary("perception-plus")
    j = v.index("survivors_up")
    cols = [(k, c) for k, c in enumerate(v.columns()) if c[0] == j]
    assert [c[1] for _, c in cols] == [1, 2, 3] and all(c[2] for _, c in cols)
    x = np.zeros((4, len(v.features)), dtype=np.int64)
    x[:, j] = [0, 1, 2, 3]
    hot = v.one_hot(x)[:, [k for k, _ in cols]]
    assert hot.tolist() == [[0, 0, 0], [1, 0, 0], [1, 1, 0], [1, 1, 1]]


def test_unique_rows_groups_alike_by_codes_and_by_rows():
    rng = np.random.default_rng(0)
    v = vocabulary("symbolic")
    feats = np.stack([rng.integers(0, s, 300) for s in v.sizes], axis=1)
    feats = np.concatenate([feats, feats[:100]])
    labels = rng.integers(0, 4, len(feats))
    rows, lab, inv = v.unique_rows(feats, labels)
    assert np.array_equal(rows[inv], feats) and np.array_equal(lab[inv], labels)
    w = vocabulary("window")
    wf = np.stack([rng.integers(0, s, 200) for s in w.sizes], axis=1)
    wf = np.concatenate([wf, wf[:50]])
    rows, none, inv = w.unique_rows(wf)
    assert none is None and len(rows) == 200 and np.array_equal(rows[inv], wf)


def test_a_rule_set_refuses_a_feature_its_vocabulary_lacks():
    rule = Rule(0, predicates=(Predicate("survivor_path", ("up",)),))
    with pytest.raises(ValueError, match="reads 'survivor_path', which vocabulary "
                                         "'perception' does not have"):
        RuleSet([rule], 4, 4, 20, vocabulary="perception")
    with pytest.raises(ValueError, match="unknown vocabulary 'seen'"):
        RuleSet([], 4, 4, 20, vocabulary="seen")


@pytest.mark.parametrize("name", ["perception", "concepts", "window", "perception-plus"])
def test_tree_rules_stay_in_their_vocabulary_and_decide_as_the_tree(exp, held, name):
    est = TreeExtractor(vocabulary=name, max_rules=16).fit(exp)
    rs = est.rules_
    v = vocabulary(name)
    assert rs.vocabulary == name and rs.step_limit == CFG.step_limit
    assert {p.feature for r in rs.rules for p in r.predicates} <= set(v.names)
    tree_says = est.tree_.predict(v.one_hot(v.compute(held, 20, CFG.step_limit)))
    assert np.array_equal(rs.predict(held), tree_says)
    # The beacon policy reads perceived features only: the perception tree copies it.
    if name == "perception":
        fc = fidelity_coverage(rs, held, BeaconAgent(CFG).predict(held))
        assert fc["fidelity"] == 1.0
    again = from_json(to_json(rs))
    assert again.vocabulary == name and np.array_equal(again.predict(held), rs.predict(held))
    text = to_readable(rs)
    assert f"vocabulary {name}, step limit {CFG.step_limit}" in text.splitlines()[0]
    back = parse_readable(text)
    assert back.vocabulary == name and np.array_equal(back.predict(held), rs.predict(held))


def test_files_without_a_vocabulary_read_the_symbolic_one(exp):
    rs = TreeExtractor(max_rules=4).fit(exp).rules_
    doc = json.loads(to_json(rs))
    assert doc["vocabulary"] == "symbolic"
    del doc["vocabulary"], doc["step_limit"]
    old = from_json(json.dumps(doc))
    assert old.vocabulary == "symbolic" and old.step_limit == 0
    # The symbolic header is the one written before vocabularies had names.
    assert "vocabulary" not in to_readable(rs).splitlines()[0]


def test_every_vocabulary_is_known_to_the_tree():
    assert set(VOCABULARIES) == {"symbolic", "perception", "concepts", "window",
                                 "perception-plus"}
    with pytest.raises(ValueError, match="vocabulary"):
        TreeExtractor(vocabulary="windows")


def test_the_vocabulary_table_reads_every_fronts_folder(tmp_path, capsys):
    import pandas as pd

    from benchmarks.scripts.vocabulary_table import main as table_main

    assert table_main([str(tmp_path)]) == 2
    assert "holds no fronts-*/fronts.csv" in capsys.readouterr().err
    row = {"agent": "ppo", "extractor": "tree", "max_rules": 64, "n_seeds": 5,
           "fidelity_weighted": 0.75, "fidelity_weighted_lo": 0.72,
           "fidelity_weighted_hi": 0.78, "rescue_share": 0.8, "valid_pct_reachable": 94.5,
           "agent_valid_pct_reachable": 97.5}
    for name in ("perception", "symbolic"):
        (tmp_path / f"fronts-{name}").mkdir()
        pd.DataFrame([{**row, "vocabulary": name}, {**row, "vocabulary": name,
                                                    "max_rules": 32}]).to_csv(
            tmp_path / f"fronts-{name}" / "fronts.csv", index=False)
    assert table_main([str(tmp_path), "--sizes", "64", "--out", str(tmp_path / "v.md")]) == 0
    out = capsys.readouterr().out
    assert "| ppo | tree | perception (none) | 64 | 0.7500 [0.7200, 0.7800] | 0.8000 | " \
           "94.50 / 97.50 | 5 | fronts-perception |" in out
    assert "symbolic (survivor_path, charger_path)" in out and "| 32 |" not in out
    assert (tmp_path / "v.md").read_text().count("| ppo |") == 2
