"""The harness's command lines: several values per --set, integers written 1e6, "did you
mean" on a near miss, and progress that reads well on a terminal and in a log file."""

from __future__ import annotations

import pytest

from benchmarks import fronts
from benchmarks.config import HarnessError, parse_value, resolve
from benchmarks.run import build_parser, main
from benchmarks.study import StudyRun, run_study
from benchmarks.worker import CellOutcome, UnitResult
from dzenv.config import EnvConfig

BASE = ["--preset", "tiny", "--agent", "random", "--extractor", "kmeans", "--quiet"]
TINY = EnvConfig(size=3, n_obstacles=1, n_survivors=2, n_chargers=1, max_battery=10,
                 max_steps=30)


def _error(capsys) -> str:
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err, err
    return err


# --- --set a=1 b=2 ---------------------------------------------------------------------------
def test_set_takes_several_values_in_one_flag_and_repeated():
    args = build_parser().parse_args(["--set", "env.size=4", "env.n_survivors=2",
                                      "--set", "agents.qtable.alpha=0.2", "--agent", "qtable"])
    assert args.overrides == ["env.size=4", "env.n_survivors=2", "agents.qtable.alpha=0.2"]
    assert args.agent == ["qtable"]


def test_every_value_of_one_set_is_checked(tmp_path, capsys):
    out = tmp_path / "o"
    assert main([*BASE, "--out", str(out), "--set", "env.size=3", "env.sise=4"]) == 2
    assert "'sise'" in _error(capsys) and not out.exists()


def test_fronts_takes_several_values_in_one_set(tmp_path, capsys):
    code = fronts.main(["--study", str(tmp_path), "--preset", "tiny", "--agents", "random",
                        "--extractors", "kmeans", "--quiet",
                        "--set", "env.size=3", "env.sise=4"])
    assert code == 2 and "'sise'" in _error(capsys)


# --- 1e6 where an integer is expected --------------------------------------------------------
@pytest.mark.parametrize("text, value", [
    ("1e6", 1_000_000), ("2.5e3", 2500), ("1E+2", 100), ("-2e2", -200), ("1_000e3", 1_000_000),
    ("1e30", 10**30), ("[1e3, 64]", [1000, 64]),
    ("1.5e0", 1.5), ("1e-3", 0.001), ("3.0", 3.0), ("1.5", 1.5),
])
def test_whole_numbers_in_exponent_form_are_integers(text, value):
    assert parse_value(text) == value
    assert type(parse_value(text)) is type(value)
    if isinstance(value, list):
        assert [type(v) for v in parse_value(text)] == [int, int]


def test_budget_written_1e6_is_accepted():
    config = resolve("tiny", ["agents.qtable.budget=1e6", "validator.n_heldout_episodes=2.5e1"],
                     ["qtable"], ["kmeans"])
    assert config.agents["qtable"]["budget"] == 1_000_000
    assert config.validator["n_heldout_episodes"] == 25


@pytest.mark.parametrize("setting, words", [
    ("agents.random.budget=1.5", ["agents.random.budget", "expected int", "float 1.5"]),
    ("env.size=3.5e0", ["env.size", "expected int", "float 3.5"]),
])
def test_a_fraction_where_an_integer_is_expected_is_refused(tmp_path, capsys, setting, words):
    assert main([*BASE, "--out", str(tmp_path / "o"), "--set", setting]) == 2
    err = _error(capsys)
    assert all(word in err for word in words), err


def test_presets_read_1e6_as_an_integer(tmp_path):
    presets = tmp_path / "presets.toml"
    presets.write_text('[p]\n[p.agents.qtable]\nbudget = 1e6\n'
                       '[p.validator]\nn_heldout_episodes = 2.5e1\n'
                       '[bad]\n[bad.agents.qtable]\nbudget = 1.5e3\nalpha = 1.5e-1\n'
                       '[worse]\n[worse.agents.qtable]\nbudget = 1500.5\n')
    config = resolve("p", [], ["qtable"], ["kmeans"], presets_path=presets)
    assert config.agents["qtable"]["budget"] == 1_000_000
    assert config.validator["n_heldout_episodes"] == 25
    bad = resolve("bad", [], ["qtable"], ["kmeans"], presets_path=presets)
    assert bad.agents["qtable"]["budget"] == 1500
    assert bad.agents["qtable"]["params"]["alpha"] == pytest.approx(0.15)
    with pytest.raises(HarnessError, match="budget: expected int like 1, got float 1500.5"):
        resolve("worse", [], ["qtable"], ["kmeans"], presets_path=presets)


def test_library_constructors_stay_strict():
    from agents import make_agent

    with pytest.raises(ValueError, match="buffer_size must be an integer"):
        make_agent("dqn", TINY, buffer_size=1e6)


# --- did you mean ----------------------------------------------------------------------------
@pytest.mark.parametrize("args, hint", [
    (["--agent", "qtabel"], "did you mean 'qtable'?"),
    (["--agent", "two_level"], "did you mean 'two-level'?"),
    (["--extractor", "kmean"], "did you mean 'kmeans'?"),
    (["--preset", "tinny"], "did you mean 'tiny'?"),
    (["--set", "env.sise=3"], "did you mean 'size'?"),
    (["--set", "agents.qtable.alpah=0.1"], "did you mean 'alpha'?"),
    (["--set", "agents.qtable.budgt=10"], "did you mean 'budget'?"),
    (["--set", "envv.size=3"], "did you mean 'env'?"),
    (["--set", "extractors.kmaens.n_clusters=3"], "did you mean 'kmeans'?"),
    (["--set", "validator.n_heldout_episode=3"], "did you mean 'n_heldout_episodes'?"),
])
def test_a_near_miss_gets_a_suggestion(tmp_path, capsys, args, hint):
    out = tmp_path / "o"
    assert main([*BASE, "--out", str(out), *args]) == 2
    err = _error(capsys)
    assert err.startswith("error: ") and "allowed:" in err and err.endswith(hint), err
    assert not out.exists()


def test_a_far_miss_gets_none(tmp_path, capsys):
    assert main([*BASE, "--out", str(tmp_path / "o"), "--agent", "zzzzzz"]) == 2
    err = _error(capsys)
    assert "zzzzzz" in err and "allowed:" in err and "did you mean" not in err


# --- progress --------------------------------------------------------------------------------
class InstantExecutor:
    """Finishes every unit at once, failing the cells of ``fail``, without writing them."""

    def __init__(self, fail=()):
        self.fail = set(fail)

    def run(self, units, out):
        for unit in units:
            yield unit, UnitResult(tuple(
                CellOutcome(unit.cell(p.extractor),
                            "boom" if p.extractor in self.fail else None)
                for p in unit.cells), trained=False)


def test_plain_lines_off_a_terminal(tmp_path):
    config = resolve("tiny", [], ["random"], ["kmeans", "tree"])
    lines, warnings = [], []
    run = run_study(config, [0, 1], tmp_path, InstantExecutor(fail={"tree"}), ["test"],
                    log=lines.append, warn=warnings.append, interactive=False)
    assert isinstance(run, StudyRun) and len(run.cells) == 4
    assert (run.done, run.skipped, run.failed) == (2, 0, 2)
    progress = [line for line in lines if line.startswith("cells: ")]
    assert [line.split(" [")[0] for line in progress] == ["cells: 2/4 done, 1 failed",
                                                          "cells: 4/4 done, 2 failed"]
    assert progress[-1].endswith(", ~00:00 left]")
    assert sorted(w.split(":")[0] for w in warnings) == ["failed", "failed"]
    summary = run.summary(83.4, tmp_path / "report.md")
    assert summary == (f"finished in 1 min 23 s: 2 cells done, 0 skipped (finished before), "
                       f"2 failed; report: {tmp_path / 'report.md'}")


def test_the_cell_bar_on_a_terminal_estimates_time_left(tmp_path, capsys):
    config = resolve("tiny", [], ["random"], ["kmeans", "tree"])
    lines = []
    run_study(config, [0, 1], tmp_path, InstantExecutor(), ["test"], log=lines.append,
              interactive=True)
    err = capsys.readouterr().err
    assert "\r" in err and "cells: 4/4 done [" in err and "00:00 left]" in err
    assert not any(line.startswith("cells: ") for line in lines)  # the bar, not lines too


def test_a_run_into_a_log_file_has_plain_lines_and_a_summary(tmp_path, capsys):
    out = tmp_path / "o"
    args = ["--preset", "tiny", "--agent", "random", "qtable", "--extractor", "kmeans",
            "--out", str(out)]
    assert main(args) == 0
    err = capsys.readouterr().err
    assert "\r" not in err and "\x1b" not in err, err  # no bar redrawn, training's neither
    lines = err.strip().splitlines()
    assert lines[0] == f"2 cells, 0 already finished, 2 to run -> {out}"
    assert [line.split(",")[0] for line in lines[1:3]] == ["cells: 1/2 done", "cells: 2/2 done"]
    assert lines[-1].startswith("finished in ") and lines[-1].endswith(
        f": 2 cells done, 0 skipped (finished before), 0 failed; report: {out / 'report.md'}")
    assert main([*args, "--extractor", "kmeans", "tree"]) == 0
    last = capsys.readouterr().err.strip().splitlines()[-1]
    assert ": 2 cells done, 2 skipped (finished before), 0 failed;" in last


def test_sb3_training_bar_stops_at_the_budget(monkeypatch):
    import tqdm.auto

    from agents import make_agent

    bars = []

    class Recorded(tqdm.auto.tqdm):
        def __init__(self, *args, **kwargs):
            super().__init__(*args, **kwargs)
            bars.append(self)

    monkeypatch.setattr(tqdm.auto, "tqdm", Recorded)
    # 8 worlds step 8 at a time: SB3 ends at 104 steps for a budget of 100.
    agent = make_agent("dqn", TINY, seed=0, n_envs=8, learning_starts=1000, buffer_size=1000)
    agent.learn(100, progress=True)
    assert agent.model.num_timesteps == 104
    assert [(bar.desc, bar.n, bar.total) for bar in bars] == [("dqn", 100, 100)]



# --- the figure scripts' --help ---------------------------------------------------------------
def _scripts() -> list[str]:
    from pathlib import Path

    import benchmarks.scripts as scripts

    return sorted(p.stem for p in Path(scripts.__file__).parent.glob("*.py")
                  if p.stem != "__init__")


@pytest.mark.parametrize("name", _scripts())
def test_every_script_s_help_shows_its_docstring_whole(name, capsys):
    """--help shows what the script measures and its example commands, as written: a first
    line alone was often cut mid-sentence."""
    import importlib

    module = importlib.import_module(f"benchmarks.scripts.{name}")
    with pytest.raises(SystemExit) as stop:
        module.main(["--help"])
    assert stop.value.code == 0
    out = capsys.readouterr().out
    doc = module.__doc__.strip()
    assert doc.split("\n\n")[0] in out and doc.splitlines()[-1].strip() in out
