"""Study folders a researcher can trust (issue 11): every value checked before training,
damaged cells and agents found and redone, one study per folder, warnings under --quiet,
bounded Ray connects, a killed worker failing only its own cells, honest tables and plots."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from harness_support import plugin_env, timing_free

from benchmarks.run import main

REPO = Path(__file__).parent.parent
BASE = ["--preset", "tiny", "--agent", "random", "qtable", "--extractor", "kmeans", "--quiet"]


# --- every value checked before anything trains ------------------------------------------
@pytest.mark.parametrize("setting, words", [
    ("agents.qtable.alpha=-1", ["agents.qtable", "alpha", "-1"]),
    ("extractors.kmeans.n_clusters=0", ["extractors.kmeans", "n_clusters", "0", ">= 1"]),
    ("extractors.tree.max_depth=abc", ["extractors.tree", "max_depth", "abc", "null"]),
    ("agents.qtable.faithful=maybe", ["agents.qtable", "faithful", "maybe", "auto"]),
    ("experience.n_episodes=0", ["experience", "n_episodes", "0", ">= 1"]),
    ("experience.epsilon=1.5", ["experience", "epsilon", "1.5", "[0.0, 1.0]"]),
    ("experience.max_states=0", ["experience", "max_states", "0", "or null"]),
    ("agents.two-level.p_rules=3", ["agents.two-level", "p_rules", "3", "[0.0, 1.0]"]),
    ("agents.two-level.mode=True", ["agents.two-level", "mode", "True", "stochastic"]),
    ("agents.qtable.top_level=off", ["agents.qtable", "top_level", "allowed", "view"]),
    ("validator.n_heldout_episodes=-1", ["validator", "n_heldout_episodes", "-1", ">= 1"]),
    ("validator.heldout_epsilon=-0.5", ["validator", "heldout_epsilon", "-0.5", "[0.0, 1.0]"]),
    ("validator.max_episode_steps=0", ["validator", "max_episode_steps", "0", "or null"]),
    ("validator.fallback=nobody", ["validator", "fallback", "nobody", "random"]),
    ("extractors.rer.mode=sometimes", ["extractors.rer", "mode", "sometimes", "offline"]),
    ("env.size=1000", ["env", "size", "1000", "32"]),
    ("env.max_battery=100000", ["env", "max_battery", "100000", "10000"]),
])
def test_bad_value_exits_2_before_anything_trains(tmp_path, capsys, setting, words):
    out = tmp_path / "o"
    started = time.monotonic()
    code = main([*BASE, "--extractor", "kmeans", "tree", "--out", str(out), "--set", setting])
    err = capsys.readouterr().err.strip()
    assert code == 2, err
    assert len(err.splitlines()) == 1 and len(err) < 400, err
    for word in words:
        assert word in err, (word, err)
    assert not out.exists()  # nothing trained, nothing written
    assert time.monotonic() - started < 30


def test_rollouts_that_cannot_fit_in_memory_exit_2_up_front(tmp_path, capsys):
    out = tmp_path / "o"
    code = main(["--preset", "tiny", "--agent", "random", "--extractor", "kmeans", "--quiet",
                 "--set", "env.size=32", "--set", "env.max_steps=1000000", "--out", str(out)])
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1, err
    assert "1,000,000 steps" in err and "32x32" in err and "GiB" in err, err
    assert not out.exists()


def test_huge_numbers_in_messages_are_readable():
    from benchmarks.config import readable

    text = readable(f"a 32x32 grid has {4**1024 * 1024} states, more than an int64 holds")
    assert "~" in text and "e619" in text and len(text) < 100, text


def test_empty_out_exits_2(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main([*BASE, "--out", ""]) == 2
    err = capsys.readouterr().err.strip()
    assert "--out" in err and len(err.splitlines()) == 1
    assert list(tmp_path.iterdir()) == []


# --- a cell is finished only if whole ----------------------------------------------------
@pytest.fixture(scope="module")
def study(tmp_path_factory):
    out = tmp_path_factory.mktemp("study")
    assert main([*BASE, "--out", str(out)]) == 0
    return out


def _snapshot(out: Path) -> dict:
    return {str(p.relative_to(out)): timing_free(json.loads(p.read_text()))
            for p in sorted(out.glob("cells/**/metrics.json"))}


def _damage(path: Path, how: str) -> None:
    if how == "delete":
        path.unlink()
    elif how == "truncate":
        data = path.read_bytes()
        path.write_bytes(data[:len(data) // 2])
    else:
        path.write_text(how)


DAMAGE = [  # (file in the study folder, how, what the warning must name)
    ("cells/tiny/random/kmeans/seed0/metrics.json", "{}", "metrics.json"),
    ("cells/tiny/qtable/kmeans/seed0/metrics.json", "[]", "metrics.json"),
    ("cells/tiny/random/kmeans/seed0/rules.json", "delete", "rules.json"),
    ("cells/tiny/qtable/kmeans/seed0/rules.txt", "truncate", "rules.txt"),
    ("cells/tiny/qtable/kmeans/seed0/curve.csv", "truncate", "curve.csv"),
    ("cells/tiny/qtable/kmeans/seed0/config.json", "truncate", "config.json"),
    ("cells/tiny/random/kmeans/seed0/metrics.json", "truncate", "metrics.json"),
    ("agents/tiny/qtable/seed0/agent/q_table.npz", "truncate", "q_table.npz"),
    ("agents/tiny/qtable/seed0/training.json", "truncate", "training.json"),
]


@pytest.mark.parametrize("rel, how, word", DAMAGE)
def test_damaged_file_is_named_and_redone(study, tmp_path, capsys, rel, how, word):
    import shutil

    out = tmp_path / "copy"
    shutil.copytree(study, out, symlinks=True)
    before = _snapshot(out)
    _damage(out / rel, how)
    capsys.readouterr()
    assert main([*BASE, "--out", str(out)]) == 0
    err = capsys.readouterr().err
    assert "warning: damaged" in err and word in err, err
    depth = 4 if rel.startswith("agents/") else 5  # agents/P/A/seedK, cells/P/A/E/seedK
    folder = "/".join(rel.split("/")[:depth])
    assert folder in err or str(out / folder) in err, err
    assert "Traceback" not in err
    from benchmarks.folder import folder_problem

    assert folder_problem(out / folder) is None  # whole again, with a fresh manifest
    assert _snapshot(out) == before  # the same numbers (same seed)
    assert "0 failed or missing" in (out / "report.md").read_text()


def test_a_fresh_clone_s_study_lacks_what_git_leaves_local_and_is_still_whole(study, tmp_path,
                                                                              capsys):
    """.gitignore keeps learning curves and the thesis text out of the repository: a study
    folder without them (as a clone has it) is reused, not redone, and takes new cells."""
    import shutil

    out = tmp_path / "clone"
    shutil.copytree(study, out, symlinks=True)
    before = _snapshot(out)
    gone = [p for name in ("curve.csv", "rules.txt") for p in out.rglob(name)]
    assert gone
    for path in gone:
        path.unlink()
    trained = (out / "agents/tiny/qtable/seed0/training.json").stat().st_mtime_ns
    capsys.readouterr()
    assert main([*BASE, "--out", str(out)]) == 0
    err = capsys.readouterr().err
    assert "damaged" not in err, err
    assert _snapshot(out) == before
    assert (out / "agents/tiny/qtable/seed0/training.json").stat().st_mtime_ns == trained
    # A new extractor's cells on the reused agents, whose curves are not there.
    with_tree = BASE[:BASE.index("kmeans") + 1] + ["tree"] + BASE[BASE.index("kmeans") + 1:]
    assert main([*with_tree, "--out", str(out)]) == 0
    assert "damaged" not in capsys.readouterr().err
    assert (out / "cells/tiny/qtable/tree/seed0/metrics.json").is_file()
    assert (out / "agents/tiny/qtable/seed0/training.json").stat().st_mtime_ns == trained


def test_damaged_agent_is_retrained_even_when_its_cells_are_whole(study, tmp_path, capsys):
    import shutil

    from agents import load_agent

    out = tmp_path / "copy"
    shutil.copytree(study, out, symlinks=True)
    _damage(out / "agents/tiny/qtable/seed0/agent/q_table.npz", "truncate")
    assert main([*BASE, "--out", str(out)]) == 0
    assert "q_table.npz" in capsys.readouterr().err
    assert load_agent(out / "agents/tiny/qtable/seed0/agent").n_states > 0


def test_truncated_record_in_summary_gives_no_traceback(study, tmp_path):
    import shutil

    from benchmarks.folder import cells_on_disk
    from benchmarks.report import load_summary

    out = tmp_path / "copy"
    shutil.copytree(study, out, symlinks=True)
    _damage(out / "cells/tiny/random/kmeans/seed0/metrics.json", "truncate")
    summary = load_summary(out, cells_on_disk(out)).set_index("agent")
    assert summary.loc["random", "status"] == "damaged"


# --- one study per folder ----------------------------------------------------------------
def test_other_preset_or_settings_refused_and_report_kept(study, capsys):
    report = (study / "report.md").read_bytes()
    record = (study / "study.json").read_bytes()
    for extra in (["--preset", "small"], ["--set", "env.max_battery=9"],
                  ["--set", "validator.n_policy_episodes=31"]):
        assert main([*BASE, "--out", str(study), *extra]) == 2, extra
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and "one study" in err, err
    # Other settings for an agent that has cells: refused too, naming the key.
    assert main([*BASE, "--out", str(study), "--set", "agents.qtable.alpha=0.3"]) == 2
    assert "alpha" in capsys.readouterr().err
    assert (study / "report.md").read_bytes() == report
    assert (study / "study.json").read_bytes() == record  # a refused run leaves no trace


def test_subset_rerun_adds_cells_and_report_covers_the_folder(study, tmp_path):
    import shutil

    out = tmp_path / "copy"
    shutil.copytree(study, out, symlinks=True)
    assert main(["--preset", "tiny", "--agent", "random", "--extractor", "kmeans",
                 "--seeds", "1", "--quiet", "--out", str(out)]) == 0
    summary = pd.read_csv(out / "summary.csv")
    assert sorted(zip(summary.agent, summary.seed, strict=True)) == [
        ("qtable", 0), ("random", 0), ("random", 1)]
    assert set(summary.status) == {"ok"}
    report = (out / "report.md").read_text()
    assert "3 cells: 3 finished" in report
    assert report.count("benchmarks.run") >= 2  # every run into the folder is listed


# --- warnings reach stderr under --quiet; the report lists skipped plugins ----------------
def test_broken_plugin_warning_survives_quiet(plugin, tmp_path, capsys, monkeypatch):
    import extractors

    broken = tmp_path / "broken"
    (broken / "dzbroken-0.1.dist-info").mkdir(parents=True)
    (broken / "dzbroken-0.1.dist-info/METADATA").write_text(
        "Metadata-Version: 2.1\nName: dzbroken\nVersion: 0.1\n")
    (broken / "dzbroken-0.1.dist-info/entry_points.txt").write_text(
        "[dzrules.extractors]\nbroken = dz_no_such_module:Nothing\n")
    monkeypatch.syspath_prepend(str(broken))
    # `all` = every entry point; keep it to the fast one and the broken one.
    monkeypatch.setattr(extractors, "available_extractors", lambda: ["lookup", "broken"])
    out = tmp_path / "o"
    assert main(["--preset", "tiny", "--agent", "random", "--extractor", "all", "--quiet",
                 "--out", str(out)]) == 0
    err = capsys.readouterr().err
    assert "warning: skipping" in err and "broken" in err
    report = (out / "report.md").read_text()
    assert "## Skipped plugins" in report and "dz_no_such_module" in report


# --- Ray: a bounded connect ----------------------------------------------------------------
def test_unreachable_ray_address_fails_fast(tmp_path, capsys):
    pytest.importorskip("ray")
    started = time.monotonic()
    code = main(["--preset", "tiny", "--agent", "random", "--extractor", "kmeans", "--quiet",
                 "--executor", "ray", "--ray-address", "127.0.0.1:1", "--ray-timeout", "5",
                 "--out", str(tmp_path)])
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1, err
    assert "127.0.0.1:1" in err and "ray-timeout" in err
    assert time.monotonic() - started < 20


@pytest.mark.parametrize("reply", [b"HTTP/1.0 400 Bad Request\r\n\r\n", b""])
def test_a_port_that_is_not_ray_fails_fast(reply):
    pytest.importorskip("ray")
    import socket
    import threading

    from benchmarks.config import HarnessError
    from benchmarks.executors import RayExecutor

    server = socket.create_server(("127.0.0.1", 0))
    port = server.getsockname()[1]

    def answer():  # a server that is not Ray: a wrong reply, or silence
        conn, _ = server.accept()
        conn.sendall(reply)
        time.sleep(3)
        conn.close()

    threading.Thread(target=answer, daemon=True).start()
    started = time.monotonic()
    with pytest.raises(HarnessError, match="127.0.0.1"):
        RayExecutor(f"127.0.0.1:{port}", timeout=1.0)
    assert time.monotonic() - started < 10
    server.close()


def test_ray_timeout_must_be_positive(tmp_path, capsys):
    pytest.importorskip("ray")
    assert main(["--agent", "random", "--executor", "ray", "--ray-timeout", "0",
                 "--out", str(tmp_path)]) == 2
    assert "--ray-timeout" in capsys.readouterr().err


# --- a killed local worker fails only its own cells ----------------------------------------
def _spawned_children(pid: int) -> list[int]:
    path = Path(f"/proc/{pid}/task/{pid}/children")
    found = []
    for child in (path.read_text().split() if path.exists() else []):
        try:
            cmd = Path(f"/proc/{child}/cmdline").read_bytes()
        except OSError:
            continue
        if b"spawn_main" in cmd:
            found.append(int(child))
    return found


@pytest.mark.slow
def test_kill_9_of_one_worker_fails_only_its_group(plugin, tmp_path):
    args = [sys.executable, "-m", "benchmarks.run", "--preset", "tiny", "--agent", "random",
            "--extractor", "lookup", "--seeds", "0", "1", "2", "3", "--jobs", "2",
            "--set", "extractors.lookup.delay=4.0", "--out", str(tmp_path)]
    proc = subprocess.Popen(args, env=plugin_env(plugin), cwd=REPO, start_new_session=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 90
        while len(_spawned_children(proc.pid)) < 2:
            assert proc.poll() is None and time.monotonic() < deadline
            time.sleep(0.1)
        victim = _spawned_children(proc.pid)[0]
        while not list(tmp_path.glob("agents/tiny/random/seed*/training.json")):
            assert time.monotonic() < deadline  # the victim is in its group's work
            time.sleep(0.1)
        os.kill(victim, signal.SIGKILL)
        _, err = proc.communicate(timeout=180)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode == 1, err
    failed = [json.loads(p.read_text()) for p in tmp_path.glob("cells/**/failed.json")]
    assert len(failed) == 1 and "WorkerDied" in failed[0]["error"], failed
    assert len(list(tmp_path.glob("cells/**/metrics.json"))) == 3
    # Off a terminal (stderr is a pipe here) progress comes as plain lines, never bar redraws.
    assert "\r" not in err and "cells: 4/4 done, 1 failed" in err


# --- benchmarks.validate --------------------------------------------------------------------
def test_validate_a_huge_line_prints_a_short_error(tmp_path):
    path = tmp_path / "rules.txt"
    path.write_text("IF\n" + "x" * 5_000_000 + "\n")
    result = subprocess.run([sys.executable, "-m", "benchmarks.validate", str(path)],
                            capture_output=True, text=True, cwd=REPO, timeout=60)
    assert result.returncode == 2
    assert len(result.stderr) < 500 and "chars" in result.stderr


def test_validate_says_when_text_cannot_match_exact_states(tmp_path, capsys):
    from benchmarks.validate import main as validate
    from dzenv.batch import StateBatch
    from extractors.formats import to_json, write_thesis_text
    from extractors.ruleset import Rule, RuleSet, state_keys

    def validate_one_state(grid) -> str:
        """Write the four one-state rules of the agent at (0, 0) as text and JSON, validate the
        text, and return what was printed."""
        keys = state_keys(StateBatch(grids=grid, rows=np.array([0]), cols=np.array([0]),
                                     batteries=np.array([8])))
        rules = RuleSet([Rule(action=a, states=keys) for a in range(4)], 3, 3, 8)
        write_thesis_text(rules, tmp_path / "rules.txt")
        (tmp_path / "rules.json").write_text(to_json(rules))
        assert validate([str(tmp_path / "rules.txt"), "--rules", "thesis"]) == 0
        return capsys.readouterr().out

    grid = np.zeros((1, 3, 3), np.int8)
    grid[0, 0, 0], grid[0, 2, 2] = 1, 2  # the agent stands on an obstacle (thesis rules)
    out = validate_one_state(grid)
    assert "cannot match" in out and "under the agent" in out, out
    # Without an obstacle under the agent the two agree, and it says so.
    grid[0, 0, 0] = 0
    assert "same figures" in validate_one_state(grid)


# --- timings, tables and plots --------------------------------------------------------------
def test_warmup_is_timed_apart_from_training(study):
    for agent in ("random", "qtable"):
        training = json.loads((study / f"agents/tiny/{agent}/seed0/training.json").read_text())
        assert training["warmup_seconds"] >= 0 and training["training_seconds"] >= 0
        metrics = json.loads((study / f"cells/tiny/{agent}/kmeans/seed0/metrics.json")
                             .read_text())
        assert metrics["warmup_seconds"] == training["warmup_seconds"]


def _summary(n_agents, n_extractors, seeds):
    rng = np.random.default_rng(0)
    return pd.DataFrame([{"preset": "tiny", "agent": f"a{i}", "extractor": f"e{j}", "seed": s,
                          "status": "ok", "error": "", "n_rules": int(rng.integers(1, 99)),
                          "fidelity": float(rng.random()), "valid_pct": float(rng.random()),
                          "agent_rescue_rate": 0.5 + 0.1 * i}
                         for i in range(n_agents) for j in range(n_extractors) for s in seeds])


def test_report_defines_every_column_and_says_what_intervals_rest_on(study):
    from benchmarks.report import GLOSSARY, comparison, comparison_markdown

    report = (study / "report.md").read_text()
    table = report.split("## Comparison")[1].split("\n\n")[1]
    header = [c.strip() for c in table.splitlines()[0].strip("|").split("|")]
    glossary = report.split("## Glossary")[1]
    for column in header[2:]:
        assert f"`{column}`" in glossary, column
        assert column in GLOSSARY
    assert "higher" in glossary and "lower" in glossary
    assert "Ceiling:" in report
    few = comparison(_summary(1, 1, [0, 1]))
    assert few.interval[0].startswith("range over 2 seeds")
    text = comparison_markdown(few, ["fidelity"])
    assert " to " in text and "[" not in text.split("\n\n")[1]  # a range, not a CI
    many = comparison(_summary(1, 1, range(6)))
    assert many.interval[0] == "95% bootstrap CI over 6 seeds"
    assert {"fidelity_iqm", "fidelity_low", "fidelity_high"} <= set(many.columns)


def test_ceiling_line_uses_the_oracle():
    from benchmarks.report import ceiling_line

    summary = _summary(1, 1, [0, 1]).assign(agent="oracle", agent_rescue_rate=0.8)
    assert "oracle" in ceiling_line(summary) and "80.0%" in ceiling_line(summary)


def _inside(fig) -> bool:
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    box = fig.bbox
    texts = [fig._suptitle] + [ax.title for ax in fig.axes if ax.get_visible()]
    for artist in [t for t in texts if t is not None] + fig.legends:
        ext = artist.get_window_extent(renderer)
        if ext.x0 < box.x0 - 1 or ext.x1 > box.x1 + 1 or ext.y1 > box.y1 + 1:
            return False
    return True


def test_plots_fit_and_keep_25_pairs_readable(tmp_path, monkeypatch):
    from benchmarks import plots

    figures = []
    monkeypatch.setattr(plots, "_save", lambda fig, path, layout=True: figures.append(
        (fig, layout)) or path)
    assert plots.rules_vs_fidelity(_summary(5, 5, [0, 1]), tmp_path / "r.png")
    fig, _ = figures.pop()
    legend = fig.legends[0]
    assert len(legend.get_texts()) == 5 and _inside(fig)
    renderer = fig.canvas.get_renderer()
    legend_box = legend.get_window_extent(renderer)
    for ax in fig.axes:  # the legend sits beside the panels, never over them
        assert not legend_box.overlaps(ax.get_window_extent(renderer))
    styles = {(tuple(h.get_color()) if not isinstance(h.get_color(), str) else h.get_color(),
               h.get_marker()) for h in legend.legend_handles}
    assert len(styles) == 5  # distinct colours
    # One agent's learning curve: the title fits the figure.
    curve = tmp_path / "agents/tiny/qtable/seed0"
    curve.mkdir(parents=True)
    pd.DataFrame({"episode": range(50), "return": np.arange(50.0)}).to_csv(
        curve / "curve.csv", index=False)
    from benchmarks.folder import Cell, write_manifest

    write_manifest(curve)  # a finished agent folder: its raw curve is drawn
    plots.learning_curves(tmp_path, [Cell("tiny", "qtable", "kmeans", 0)], tmp_path / "l.png")
    fig, layout = figures.pop()
    if layout:
        fig.tight_layout()
    assert _inside(fig)
    assert "1 seed" in fig.axes[0].get_title()


def test_learning_curves_draw_the_floor_and_the_ceiling():
    import pandas as pd

    from benchmarks.plots import reference_levels

    summary = pd.DataFrame({"agent": ["oracle", "oracle", "random", "qtable"],
                            "status": ["ok", "ok", "ok", "ok"],
                            "agent_mean_return": [-80.0, -90.0, -350.0, -120.0]})
    assert reference_levels(summary) == {"oracle (ceiling)": -85.0, "random (floor)": -350.0}
    failed = summary.assign(status=["ok", "failed", "failed", "ok"])
    assert reference_levels(failed) == {"oracle (ceiling)": -80.0}
    assert reference_levels(None) == {}
    assert reference_levels(summary[summary.agent == "qtable"]) == {}


def test_ceiling_line_falls_back_to_the_planner_and_names_nearest():
    import pandas as pd

    from benchmarks.report import ceiling_line

    summary = pd.DataFrame({"status": "ok", "seed": [0, 0, 1, 1],
                            "agent": ["planner", "nearest"] * 2,
                            "agent_rescue_rate": [0.98, 0.74, 0.96, 0.76]})
    line = ceiling_line(summary)
    assert "the `planner`" in line and "97.0%" in line and "(`nearest`) rescues 75.0%" in line
    assert "no `oracle` or `planner`" in ceiling_line(summary[summary.agent == "nearest"])


def test_learning_curves_survive_a_machine_without_the_raw_curves(tmp_path):
    import numpy as np
    import pandas as pd

    from benchmarks import plots
    from benchmarks.folder import Cell, write_manifest

    raw = tmp_path / "agents/tiny/qtable/seed0"
    raw.mkdir(parents=True)
    pd.DataFrame({"episode": range(500), "return": np.arange(500.0)}).to_csv(
        raw / "curve.csv", index=False)
    write_manifest(raw)
    cells = [Cell("tiny", "qtable", "kmeans", 0)]
    first = plots.smoothed_curve(tmp_path, "tiny", "qtable", 0)
    saved = tmp_path / "plots/curves/tiny_qtable_seed0.csv"
    assert saved.is_file()
    (raw / "curve.csv").unlink()  # the raw curves are not committed
    again = plots.smoothed_curve(tmp_path, "tiny", "qtable", 0)
    assert np.array_equal(first[0], again[0]) and np.allclose(first[1], again[1])
    # Another run's raw curve left behind (git checkout keeps ignored files) is not drawn,
    # and the published smoothed copy is not overwritten with it.
    pd.DataFrame({"episode": range(500), "return": -np.arange(500.0)}).to_csv(
        raw / "curve.csv", index=False)
    stale = plots.smoothed_curve(tmp_path, "tiny", "qtable", 0)
    assert np.allclose(stale[1], first[1])
    assert plots.learning_curves(tmp_path, cells, tmp_path / "l.png") is not None
    assert plots.smoothed_curve(tmp_path, "tiny", "qtable", 1) is None


def test_a_one_value_heatmap_has_no_colour_bar_and_warns_nothing(tmp_path):
    import warnings

    import matplotlib.pyplot as plt
    import pandas as pd

    from benchmarks import plots

    one = pd.DataFrame({"status": ["ok"], "agent": ["qtable"], "extractor": ["tree"],
                        "valid_pct": [42.0]})
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert plots.heatmap(one, "valid_pct", tmp_path / "one.png", "t").is_file()
        assert plots.heatmap(one.assign(valid_pct=float("nan")), "valid_pct",
                             tmp_path / "none.png", "t") is None
    two = pd.concat([one, one.assign(extractor="kmeans", valid_pct=10.0)])
    seen = []
    real = plt.Figure.colorbar
    plt.Figure.colorbar = lambda self, *a, **k: seen.append(1) or real(self, *a, **k)
    try:
        plots.heatmap(two, "valid_pct", tmp_path / "two.png", "t")
        plots.heatmap(one, "valid_pct", tmp_path / "one.png", "t")
    finally:
        plt.Figure.colorbar = real
    assert seen == [1]  # the two-value map only


def test_the_rules_axis_ticks_whole_numbers(tmp_path, monkeypatch):
    import matplotlib.pyplot as plt
    import pandas as pd

    from benchmarks import plots

    rows = pd.DataFrame({"status": "ok", "agent": "qtable", "extractor": ["tree", "kmeans"],
                         "n_rules": [20, 21], "fidelity": [0.8, 0.9]})
    ticks = []
    monkeypatch.setattr(plt, "close", lambda fig: ticks.extend(fig.axes[0].get_xticks()))
    plots.rules_vs_fidelity(rows, tmp_path / "r.png")
    assert ticks and all(float(t).is_integer() for t in ticks)


def test_only_what_git_leaves_local_may_be_absent():
    from benchmarks.folder import left_local

    rer, tree = Path("cells/p/a/rer/seed0"), Path("cells/p/a/tree/seed0")
    assert left_local(rer, "rules.json") and not left_local(tree, "rules.json")
    assert left_local(tree, "curve.csv") and left_local(tree, "rules.txt")
    assert not any(left_local(tree, n) for n in ("metrics.json", "config.json", "rules.png",
                                                 "rules_readable.txt", "agent/q_table.npz"))
