"""The Ray executor on a local two-CPU cluster: same files, failures and resume as local."""

from __future__ import annotations

import json

import pytest
from harness_support import timing_free

from benchmarks.config import resolve
from benchmarks.executors import LocalExecutor, RayExecutor
from benchmarks.report import load_summary
from benchmarks.study import run_study

ray = pytest.importorskip("ray")


@pytest.fixture(scope="session")
def ray_cluster(plugin):
    # Started once per session (local_mode is gone in Ray 2.6x); the plugin reaches the
    # workers through PYTHONPATH.
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False,
             runtime_env={"env_vars": {"PYTHONPATH": str(plugin)}})
    yield
    ray.shutdown()


def test_ray_executor(ray_cluster, tmp_path):
    config = resolve("tiny", [], ["random"], ["lookup", "failing"])
    cells = run_study(config, [0, 1], tmp_path, RayExecutor(), ["test"], quiet=True).cells
    summary = load_summary(tmp_path, cells).set_index(["extractor", "seed"])
    assert summary.loc[("lookup", 0), "status"] == "ok"
    assert summary.loc[("failing", 1), "status"] == "failed"
    assert "deliberate" in summary.loc[("failing", 0), "error"]
    for seed in (0, 1):
        cell = tmp_path / f"cells/tiny/random/lookup/seed{seed}"
        for name in ("config.json", "metrics.json", "curve.csv", "rules.txt", "rules.json",
                     "rules_readable.txt"):
            assert (cell / name).is_file(), name
        assert (cell / "agent" / "agent.json").is_file()
        assert (tmp_path / f"agents/tiny/random/seed{seed}/training.json").is_file()
    # Same numbers as the local executor.
    local = tmp_path / "local"
    run_study(resolve("tiny", [], ["random"], ["lookup"]), [0], local, LocalExecutor(1),
              ["test"], quiet=True)
    rel = "cells/tiny/random/lookup/seed0/metrics.json"
    assert timing_free(json.loads((tmp_path / rel).read_text())) == timing_free(
        json.loads((local / rel).read_text()))
    # Resume: finished cells stay, failed ones run again (on the shipped, trained agent).
    mtime = (tmp_path / rel).stat().st_mtime_ns
    trained = (tmp_path / "agents/tiny/random/seed0/training.json").stat().st_mtime_ns
    run_study(config, [0, 1], tmp_path, RayExecutor(), ["test"], quiet=True)
    assert (tmp_path / rel).stat().st_mtime_ns == mtime
    assert (tmp_path / "agents/tiny/random/seed0/training.json").stat().st_mtime_ns == trained
    assert (tmp_path / "cells/tiny/random/failing/seed0/failed.json").is_file()
