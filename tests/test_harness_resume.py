"""A study killed with SIGKILL loses only unfinished cells; parallel local workers."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from harness_support import plugin_env, timing_free

from benchmarks.run import main

REPO = Path(__file__).parent.parent


@pytest.mark.slow
def test_resume_after_kill_9(plugin, tmp_path):
    # Each lookup fit sleeps, so the kill lands while later cells are still to run.
    args = [sys.executable, "-m", "benchmarks.run", "--preset", "tiny", "--agent", "random",
            "--extractor", "lookup", "--seeds", "0", "1", "2", "3", "--quiet",
            "--set", "extractors.lookup.delay=2.0", "--out", str(tmp_path)]
    proc = subprocess.Popen(args, env=plugin_env(plugin), cwd=REPO, start_new_session=True,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 90
    try:
        while not list(tmp_path.glob("cells/**/metrics.json")):
            assert proc.poll() is None, "the study ended before it could be killed"
            assert time.monotonic() < deadline
            time.sleep(0.05)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
    finished = sorted(tmp_path.glob("cells/**/metrics.json"))
    assert 1 <= len(finished) < 4
    before = {p: (p.stat().st_mtime_ns, p.read_bytes()) for p in finished}
    result = subprocess.run(args, env=plugin_env(plugin), cwd=REPO, capture_output=True,
                            text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    for path, (mtime, data) in before.items():
        assert path.stat().st_mtime_ns == mtime and path.read_bytes() == data
    assert len(list(tmp_path.glob("cells/**/metrics.json"))) == 4
    assert not (tmp_path / ".staging").exists()


@pytest.mark.slow
def test_jobs_2_matches_jobs_1(plugin, tmp_path):
    base = ["--preset", "tiny", "--agent", "random", "qtable", "--extractor", "lookup",
            "--quiet"]
    assert main([*base, "--out", str(tmp_path / "one")]) == 0
    assert main([*base, "--jobs", "2", "--out", str(tmp_path / "two")]) == 0
    for agent in ("random", "qtable"):
        rel = f"cells/tiny/{agent}/lookup/seed0/metrics.json"
        one = json.loads((tmp_path / "one" / rel).read_text())
        two = json.loads((tmp_path / "two" / rel).read_text())
        assert timing_free(one) == timing_free(two)


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (FileNotFoundError, ProcessLookupError):
        return False
    return state != "Z"  # an orphan's zombie waits for init; it no longer runs


@pytest.mark.slow
def test_workers_die_with_a_killed_driver(plugin, tmp_path):
    # kill -9 of the driver alone (not its group): the pool workers must not go on writing.
    args = [sys.executable, "-m", "benchmarks.run", "--preset", "tiny", "--agent", "random",
            "--extractor", "lookup", "--seeds", "0", "1", "2", "3", "--jobs", "2", "--quiet",
            "--set", "extractors.lookup.delay=3.0", "--out", str(tmp_path)]
    proc = subprocess.Popen(args, env=plugin_env(plugin), cwd=REPO, start_new_session=True,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    workers: list[int] = []
    try:
        deadline = time.monotonic() + 60
        while len(workers) < 2:
            assert time.monotonic() < deadline, "no pool workers appeared"
            children = Path(f"/proc/{proc.pid}/task/{proc.pid}/children")
            workers = [int(p) for p in children.read_text().split()] if children.exists() else []
            time.sleep(0.1)
        time.sleep(1.0)  # let them import and start their groups
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
        deadline = time.monotonic() + 10
        while any(_alive(w) for w in workers) and time.monotonic() < deadline:
            time.sleep(0.2)
        assert not any(_alive(w) for w in workers), "pool workers outlived the driver"
    finally:
        os.killpg(proc.pid, signal.SIGKILL)
