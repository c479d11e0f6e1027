"""The rule workbench (``benchmarks.play``) and ``benchmarks.validate`` on every rule file a
study writes: an unedited file gives its cell's figures, an edited one its own."""

from __future__ import annotations

import json

import pytest

from benchmarks.play import main as play
from benchmarks.validate import main as validate

SAME = ("rules_rescue_rate", "rules_mean_return", "fidelity", "fidelity_weighted", "coverage",
        "valid_pct", "obstacle_pct", "static_pct", "n_rules")


@pytest.fixture(scope="module")
def study(tiny_study):
    return tiny_study


def _cell(study, extractor):
    return study / f"cells/tiny/qtable/{extractor}/seed0"


def _play(study, rules, tmp_path, *extra):
    out = tmp_path / "record.json"
    code = play([str(rules), "--study", str(study), "--agent", "qtable", "--seed", "0",
                 "--json", str(out), *extra])
    return code, (json.loads(out.read_text())["record"] if code == 0 else None)


@pytest.mark.parametrize("extractor, name", [("tree", "rules_readable.txt"),
                                             ("tree", "rules.json"),
                                             ("kmeans", "rules_readable.txt"),
                                             ("kmeans", "rules.txt")])
def test_an_unedited_file_gives_its_cells_figures(study, tmp_path, extractor, name):
    cell = _cell(study, extractor)
    code, record = _play(study, cell / name, tmp_path)
    assert code == 0
    metrics = json.loads((cell / "metrics.json").read_text())
    if name == "rules.txt":  # the thesis text leaves the default rule out: one rule fewer
        assert record["n_rules"] == metrics["n_rules"] - 1
        return
    for key in SAME:
        assert record[key] == pytest.approx(metrics[key], nan_ok=True), key
    assert record["agent_rescue_rate"] == metrics["agent_rescue_rate"]


def test_an_edited_file_is_scored_as_written(study, tmp_path, capsys):
    cell = _cell(study, "tree")
    lines = (cell / "rules_readable.txt").read_text().splitlines()
    edited = tmp_path / "edited.txt"
    # Every rule now says Up: fidelity falls to the agent's share of Up, validity changes.
    edited.write_text("\n".join(line.replace(" THEN Down", " THEN Up")
                                .replace(" THEN Left", " THEN Up")
                                .replace(" THEN Right", " THEN Up") for line in lines) + "\n")
    capsys.readouterr()
    code, record = _play(study, edited, tmp_path, "--extractor", "tree")
    assert code == 0
    metrics = json.loads((cell / "metrics.json").read_text())
    assert record["n_rules"] == metrics["n_rules"]
    assert record["fidelity"] < metrics["fidelity"]
    printed = capsys.readouterr().out
    assert "these rules" in printed and "extracted" in printed and "scored in" in printed


@pytest.mark.parametrize("args, fragment", [
    (["--agent", "qtabel"], "agent 'qtabel' is not in"),
    (["--agent", "qtable", "--seed", "7"], "no finished cell of qtable seed 7"),
    (["--agent", "qtable", "--extractor", "tre"], "did you mean 'tree'?"),
])
def test_bad_choices_exit_2_with_one_line(study, capsys, args, fragment):
    rules = _cell(study, "tree") / "rules_readable.txt"
    assert play([str(rules), "--study", str(study), *args]) == 2
    err = capsys.readouterr().err
    assert fragment in err and err.count("\n") == 1


def test_a_malformed_rule_names_its_line(study, tmp_path, capsys):
    bad = tmp_path / "bad.txt"
    bad.write_text("# dzrules rules: 3x3 grid, battery 8\nIF survivor = up THEN Up\n"
                   "IF battery = full THEN Down\n")
    assert play([str(bad), "--study", str(study), "--agent", "qtable"]) == 2
    err = capsys.readouterr().err
    assert "line 3: feature 'battery' has no value 'full'; allowed: critical, low" in err


def test_a_study_without_its_agents_says_how_to_get_them(study, tmp_path, capsys):
    import shutil

    bare = tmp_path / "bare"
    shutil.copytree(study, bare, symlinks=True, ignore=shutil.ignore_patterns("agent"))
    rules = bare / "cells/tiny/qtable/tree/seed0/rules_readable.txt"
    assert play([str(rules), "--study", str(bare), "--agent", "qtable"]) == 2
    err = capsys.readouterr().err
    assert "the trained agent is not in this study folder" in err and "benchmarks.run" in err


@pytest.mark.parametrize("name", ["rules.json", "rules_readable.txt", "rules.txt"])
def test_validate_reads_every_rule_file_of_a_cell(study, capsys, name):
    assert validate([str(_cell(study, "kmeans") / name)]) == 0
    out = capsys.readouterr().out
    assert "valid: " in out and "obstacle violations: " in out


def test_a_damaged_cell_or_an_unwritable_record_exits_2(study, tmp_path, capsys):
    import shutil

    broken = tmp_path / "broken"
    shutil.copytree(study, broken, symlinks=True)
    for config in broken.glob("cells/tiny/qtable/*/seed0/config.json"):
        config.write_text("{}")
    rules = broken / "cells/tiny/qtable/tree/seed0/rules_readable.txt"
    assert play([str(rules), "--study", str(broken), "--agent", "qtable"]) == 2
    assert "damaged study folder" in capsys.readouterr().err
    (tmp_path / "a-file").write_text("not a folder")
    rules = _cell(study, "tree") / "rules_readable.txt"
    assert play([str(rules), "--study", str(study), "--agent", "qtable", "--json",
                 str(tmp_path / "a-file" / "x.json")]) == 2
    assert "cannot write" in capsys.readouterr().err
