"""The study harness end to end on the tiny preset, resume, failure isolation, bad input."""

from __future__ import annotations

import json

import pandas as pd
import pytest
from harness_support import run_cli, timing_free

from benchmarks.run import main

AGENTS = ["random", "qtable"]
EXTRACTORS = ["kmeans", "majority"]  # a real extractor and a plugin
BASE = ["--preset", "tiny", "--agent", *AGENTS, "--extractor", *EXTRACTORS, "--seeds", "0", "1",
        "--quiet"]


@pytest.fixture(scope="module")
def study(plugin, tmp_path_factory):
    out = tmp_path_factory.mktemp("study")
    assert main([*BASE, "--out", str(out)]) == 0
    return out


def _cells(out):
    return [(a, e, s) for a in AGENTS for e in EXTRACTORS for s in (0, 1)]


def test_tiny_study_writes_every_file(study):
    for agent in AGENTS:
        for seed in (0, 1):
            folder = study / f"agents/tiny/{agent}/seed{seed}"
            assert (folder / "agent/agent.json").is_file()
            training = json.loads((folder / "training.json").read_text())
            assert training["training_seconds"] >= 0 and training["budget"] > 0
    for agent, extractor, seed in _cells(study):
        cell = study / f"cells/tiny/{agent}/{extractor}/seed{seed}"
        config = json.loads((cell / "config.json").read_text())
        assert config["cell"] == {"preset": "tiny", "agent": agent, "extractor": extractor,
                                  "seed": seed}
        assert config["settings"]["env"]["size"] == 3
        assert config["versions"]["numpy"] and "commit" in config["git"]
        assert config["command"][1:3] == ["-m", "benchmarks.run"]
        metrics = json.loads((cell / "metrics.json").read_text())
        assert metrics["status"] == "ok"
        for key in ("training_seconds", "extraction_seconds", "agent_eval_rescue_rate",
                    "valid_pct", "n_rules"):
            assert key in metrics, key
        curve = pd.read_csv(cell / "curve.csv")
        assert list(curve.columns[:2]) == ["episode", "return"] and len(curve) > 0
        assert json.loads((cell / "rules.json").read_text())
        assert (cell / "rules_readable.txt").read_text().strip()
        # Thesis text only where every rule is a set of exact states.
        assert (cell / "rules.txt").is_file() == (extractor == "kmeans")
        assert (cell / "agent" / "agent.json").is_file()  # the link to the shared agent
    summary = pd.read_csv(study / "summary.csv")
    assert len(summary) == 8 and set(summary.status) == {"ok"}
    comparison = pd.read_csv(study / "comparison.csv")
    assert len(comparison) == 4
    assert {"valid_pct", "valid_pct_low", "valid_pct_high", "n_seeds"} <= set(comparison)
    assert (comparison.valid_pct_low <= comparison.valid_pct + 1e-9).all()
    assert (comparison.valid_pct <= comparison.valid_pct_high + 1e-9).all()
    assert "| qtable | kmeans |" in (study / "comparison.md").read_text()
    report = (study / "report.md").read_text()
    assert "benchmarks.run" in report and "## Comparison" in report
    for png in ("learning_curves", "validity", "heatmap_valid", "heatmap_fidelity",
                "rules_vs_fidelity"):
        path = study / "plots" / f"{png}.png"
        assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", png
        assert f"plots/{png}.png" in report
    assert not (study / ".staging").exists()


def test_same_seed_same_numbers(study, tmp_path):
    assert main([*BASE, "--out", str(tmp_path)]) == 0
    for agent, extractor, seed in _cells(study):
        rel = f"cells/tiny/{agent}/{extractor}/seed{seed}"
        a = json.loads((study / rel / "metrics.json").read_text())
        b = json.loads((tmp_path / rel / "metrics.json").read_text())
        assert timing_free(a) == timing_free(b), rel
        rules_a, rules_b = (json.loads((root / rel / "rules.json").read_text())
                            for root in (study, tmp_path))
        assert timing_free(rules_a) == timing_free(rules_b), rel


def test_rerun_skips_finished_cells(study):
    before = {p: p.stat().st_mtime_ns for p in study.glob("cells/**/metrics.json")}
    trained = {p: p.stat().st_mtime_ns for p in study.glob("agents/**/training.json")}
    assert main([*BASE, "--out", str(study)]) == 0
    assert {p: p.stat().st_mtime_ns for p in study.glob("cells/**/metrics.json")} == before
    assert {p: p.stat().st_mtime_ns for p in study.glob("agents/**/training.json")} == trained


def test_other_settings_in_same_folder_refused(study, capsys):
    assert main([*BASE, "--out", str(study), "--set", "agents.qtable.budget=7"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "agent" in err and "budget" in err


def test_failing_extractor_is_isolated_and_retried(plugin, tmp_path, capsys):
    args = ["--preset", "tiny", "--agent", "random", "--extractor", "lookup", "failing",
            "--quiet", "--out", str(tmp_path)]
    assert main(args) == 1  # some cells failed
    bad = tmp_path / "cells/tiny/random/failing/seed0"
    good = tmp_path / "cells/tiny/random/lookup/seed0"
    record = json.loads((bad / "failed.json").read_text())
    assert record["status"] == "failed" and "deliberate failure" in record["error"]
    assert "RuntimeError" in (bad / "traceback.txt").read_text()
    assert not (bad / "metrics.json").exists()
    assert json.loads((good / "metrics.json").read_text())["status"] == "ok"
    summary = pd.read_csv(tmp_path / "summary.csv").set_index("extractor")
    assert summary.loc["failing", "status"] == "failed"
    assert "deliberate" in summary.loc["failing", "error"]
    assert "## Failed cells" in (tmp_path / "report.md").read_text()
    good_mtime = (good / "metrics.json").stat().st_mtime_ns
    first_failure = (bad / "failed.json").stat().st_mtime_ns
    assert main(args) == 1
    assert (good / "metrics.json").stat().st_mtime_ns == good_mtime
    assert (bad / "failed.json").stat().st_mtime_ns != first_failure  # retried


@pytest.mark.parametrize("args, words", [
    (["--agent", "nosuch"], ["nosuch", "allowed", "random"]),
    (["--extractor", "nosuch"], ["nosuch", "allowed", "lookup"]),
    (["--preset", "nosuch"], ["nosuch", "tiny", "thesis"]),
    (["--set", "agents.random.nosuch=1"], ["nosuch", "allowed"]),
    (["--set", "agents.qtable.alpha=fast"], ["alpha", "number", "fast"]),
    (["--set", "env.size=3.5"], ["env.size", "int"]),
    (["--set", "env.rules=v9"], ["rules", "thesis"]),
    (["--set", "nosection.x=1"], ["nosection", "allowed", "env"]),
    (["--set", "env.size"], ["KEY=VALUE"]),
    (["--set", "validator.nosuch=3"], ["nosuch", "n_policy_episodes"]),
    (["--n-seeds", "0"], ["--n-seeds"]),
])
def test_bad_input_exits_2_with_one_line(plugin, tmp_path, capsys, args, words):
    code = main(["--agent", "random", "--extractor", "lookup", "--quiet",
                 "--out", str(tmp_path / "o"), *args])
    err = capsys.readouterr().err.strip()
    assert code == 2
    assert len(err.splitlines()) == 1, err
    for word in words:
        assert word in err, (word, err)
    assert not (tmp_path / "o").exists()  # nothing written before the input is checked


def test_unwritable_output_folder(plugin, tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("")
    code = main(["--agent", "random", "--extractor", "lookup", "--quiet",
                 "--out", str(blocker / "sub")])
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1 and "cannot write" in err


def test_ray_missing_says_how_to_install(plugin, tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(__import__("sys").modules, "ray", None)  # import ray -> ImportError
    code = main(["--agent", "random", "--extractor", "lookup", "--executor", "ray",
                 "--out", str(tmp_path)])
    err = capsys.readouterr().err.strip()
    assert code == 2 and "pip install" in err and len(err.splitlines()) == 1


def test_cli_subprocess_bad_input_has_no_traceback(plugin, tmp_path):
    result = run_cli(["--agent", "nosuch", "--out", str(tmp_path)], plugin)
    assert result.returncode == 2
    assert "Traceback" not in result.stderr
    assert result.stderr.strip().splitlines() == [result.stderr.strip()]


def test_list_and_help(plugin, capsys):
    assert main(["--list"]) == 0
    text = capsys.readouterr().out
    for word in ("random", "qtable", "lookup", "dzfake_plugin", "tiny", "small", "thesis"):
        assert word in text
    with pytest.raises(SystemExit) as exc:
        main(["--help"])
    assert exc.value.code == 0
    text = capsys.readouterr().out
    for word in ("--preset", "--set", "--jobs", "--executor", "--ray-address", "examples:"):
        assert word in text


def test_every_preset_resolves_for_every_agent(plugin):
    from agents import agent_class, available_agents
    from benchmarks.config import HarnessError, load_presets, resolve

    for name in load_presets():
        for agent in available_agents():
            if agent_class(agent).missing():  # an optional extra: tests/test_agents_rllib.py
                continue
            try:
                config = resolve(name, [], [agent], ["lookup"])
            except HarnessError as exc:  # a preset made for some agents only says so
                assert name not in ("tiny", "small", "thesis") and agent != "qtable", exc
                assert len(str(exc).splitlines()) == 1
                continue
            assert config.agents[agent]["budget"] >= 1
    thesis = resolve("thesis", ["env.rules=thesis"], ["qtable"], ["lookup"])
    assert thesis.env["rules"] == "thesis" and thesis.agents["qtable"]["budget"] == 1_000_500


def test_thesis_figures_sit_next_to_ours(tmp_path):
    from benchmarks.report import THESIS, thesis_rows

    summary = pd.DataFrame([{"preset": "thesis", "agent": "qtable", "extractor": "kmeans",
                             "seed": s, "status": "ok", "valid_pct": v, "obstacle_pct": 10.0,
                             "static_pct": 90.0 - v, "training_seconds": 120.0,
                             "extraction_seconds": 60.0, "text_lines": 1000}
                            for s, v in ((0, 30.0), (1, 34.0))])
    config = {"preset": "thesis", "env": {"rules": "thesis"}}
    rows = {r[0]: r[1:] for r in thesis_rows(summary, config, tmp_path)}
    assert rows["valid rules (%)"] == [f"{THESIS['valid_pct']:.2f}", "32"]
    assert rows["training (minutes)"] == ["18", "2"]
    assert rows["lines of rules"] == ["30,000,000", "1,000"]
    assert thesis_rows(summary, {"preset": "thesis", "env": {"rules": "v1"}}, tmp_path) is None


def test_a_preset_with_a_base_overlays_it_and_bad_bases_are_one_line(tmp_path):
    from benchmarks.config import HarnessError, load_presets

    path = tmp_path / "presets.toml"
    path.write_text('[a]\ndescription = "A"\n[a.env]\nsize = 4\nn_survivors = 2\n'
                    '[a.agents.qtable]\nbudget = 10\nalpha = 0.1\n'
                    '[b]\nbase = "a"\n[b.env]\nsize = 5\n[b.agents.qtable]\nalpha = 0.2\n')
    b = load_presets(path)["b"]
    assert b == {"description": "A", "env": {"size": 5, "n_survivors": 2},
                 "agents": {"qtable": {"budget": 10, "alpha": 0.2}}}
    path.write_text('[b]\nbase = "nope"\n')
    with pytest.raises(HarnessError, match="unknown base 'nope'"):
        load_presets(path)
    path.write_text('[a]\nbase = "b"\n[b]\nbase = "a"\n')
    with pytest.raises(HarnessError, match="cycle"):
        load_presets(path)


def test_a_folder_refuses_other_settings_but_reads_a_missing_new_setting_as_its_default(
        tmp_path, capsys):
    import json

    from benchmarks.config import digest
    from benchmarks.folder import write_manifest
    from benchmarks.run import main

    def rewrite(path, record):  # as a run of the time wrote it: hash, manifest and all
        key = next(k for k in ("study_hash", "agent_hash", "config_hash") if k in record)
        record[key] = digest(record["settings"])
        path.write_text(json.dumps(record))
        if path.name != "study.json":
            write_manifest(path.parent)

    out = tmp_path / "study"
    base = ["--preset", "battery8-tiny", "--extractor", "tree", "--seeds", "0", "--quiet", "--out",
            str(out)]
    assert main([*base, "--agent", "random"]) == 0
    assert main([*base, "--agent", "random", "--set", "env.max_battery=9"]) == 2
    assert "holds another study (differ: env.max_battery)" in capsys.readouterr().err
    # Records written before the deadlines existed lack them (a world's preset records every
    # setting); they read as 0, no deadlines, so the folder still takes new cells and keeps
    # its finished ones.
    records = [out / "study.json", out / "agents/battery8-tiny/random/seed0/training.json",
               out / "cells/battery8-tiny/random/tree/seed0/config.json"]
    for path in records:
        record = json.loads(path.read_text())
        for key in ("deadline_min", "deadline_max"):
            del record["settings"]["env"][key]
        rewrite(path, record)
    metrics = (out / "cells/battery8-tiny/random/tree/seed0/metrics.json").read_text()
    capsys.readouterr()
    assert main([*base, "--agent", "random", "nearest"]) == 0
    assert (out / "cells/battery8-tiny/random/tree/seed0/metrics.json").read_text() == metrics
    assert (out / "cells/battery8-tiny/nearest/tree/seed0/metrics.json").is_file()
    for path in records[1:]:  # a changed setting is still refused in a cell's own record
        record = json.loads(path.read_text())
        record["settings"]["env"]["max_steps"] = 7
        rewrite(path, record)
        assert main([*base, "--agent", "random"]) == 2
        assert "made with other settings (differ: env.max_steps)" in capsys.readouterr().err
        del record["settings"]["env"]["max_steps"]
        rewrite(path, record)
