"""The study driver: plan the work a study folder still needs, run it through an executor,
show progress and say what failed.

The study's other jobs live beside it: ``benchmarks.folder`` (the folder's layout, manifests,
atomic folders), ``benchmarks.plan`` (what to run, skip or redo, as ``WorkUnit``s),
``benchmarks.worker`` (one unit's training, extraction and validation) and
``benchmarks.executors`` (where the units run).
"""

from __future__ import annotations

import shutil
import sys
from pathlib import Path

from benchmarks.config import StudyConfig
from benchmarks.folder import STAGING, STUDY_FILE, Cell, StudyLock, prepare_out
from benchmarks.plan import claim_study, plan_units
from dzenv.plumbing.files import write_json

_PACKAGES = ("dzrules", "numpy", "numba", "pandas", "scikit-learn", "gymnasium",
             "stable-baselines3", "torch", "ray")


def provenance(command: list[str]) -> dict:
    """What a reader needs to rerun a cell: the command, package versions, the git commit."""
    import platform
    import subprocess
    from importlib import metadata

    versions = {"python": platform.python_version()}
    for name in _PACKAGES:
        try:
            versions[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            versions[name] = None
    repo = Path(__file__).resolve().parent.parent
    git = {"commit": None, "dirty": None}
    try:
        run = lambda *a: subprocess.run(["git", *a], cwd=repo, capture_output=True,  # noqa: E731
                                        text=True, timeout=10, check=True).stdout.strip()
        git = {"commit": run("rev-parse", "HEAD"), "dirty": bool(run("status", "--porcelain"))}
    except (OSError, subprocess.SubprocessError):
        pass
    return {"command": command, "versions": versions, "git": git}


def _stderr(msg: str) -> None:
    print(msg, file=sys.stderr)


def run_study(config: StudyConfig, seeds: list[int], out: Path, executor, command: list[str],
              quiet: bool = False, train_progress: bool = False, log=print,
              warn=_stderr) -> list[Cell]:
    """Run every unfinished cell of the study; return this run's cells (finished before or
    now). ``warn`` gets what a user must see even with ``quiet`` (damaged folders)."""
    from tqdm.auto import tqdm

    out = Path(out)
    prepare_out(out)
    with StudyLock(out):
        record = claim_study(out, config, command, log=warn)
        # Leftovers of an interrupted run: never moved into place, so never trusted.
        shutil.rmtree(out / STAGING, ignore_errors=True)
        meta = provenance(command)
        units, cells = plan_units(config, seeds, out, meta, train_progress, log=warn)
        write_json(out / STUDY_FILE, record)
        pending = sum(len(u.cells) for u in units)
        if not quiet:
            log(f"{len(cells)} cells, {len(cells) - pending} already finished, "
                f"{pending} to run -> {out}")
        failed = 0
        # No ETA on this bar: cells differ in cost by orders of magnitude (a trained agent
        # is shared by its extractors); each worker's training bar shows its own rate and ETA.
        with tqdm(total=pending, desc="cells", unit="cell", disable=quiet or not pending,
                  bar_format="{desc}: {n_fmt}/{total_fmt} done [{elapsed}]{postfix}") as bar:
            for _unit, result in executor.run(units, out):
                for outcome in result.cells:
                    if not outcome.ok:
                        failed += 1
                        bar.write(f"failed: {outcome.folder}: {outcome.error}", file=sys.stderr)
                    bar.update(1)
        shutil.rmtree(out / STAGING, ignore_errors=True)
    if failed and not quiet:
        log(f"{failed} cell(s) failed; see traceback.txt in their folders; "
            "a rerun retries them")
    return cells
