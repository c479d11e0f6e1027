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
import time
from dataclasses import dataclass
from pathlib import Path

from benchmarks.config import StudyConfig
from benchmarks.folder import STAGING, STUDY_FILE, Cell, StudyLock, prepare_out
from benchmarks.plan import claim_study, plan_units
from dzenv.plumbing.files import write_json

_PACKAGES = ("dzrules", "numpy", "numba", "pandas", "scikit-learn", "gymnasium",
             "stable-baselines3", "torch", "torchrl", "tensordict", "ray")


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


def on_terminal(stream) -> bool:
    """Whether ``stream`` is a terminal, where a bar redrawn in place reads well."""
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError):  # a replaced or closed stream
        return False


# Drawn with smoothing=0, so that the time left rests on the mean time per cell so far: cells
# finish in bursts (a unit's extractors share one training), which a moving rate would chase.
CELL_BAR = "{desc}: {n_fmt}/{total_fmt} done [{elapsed}, ~{remaining} left]{postfix}"


def duration(seconds: float) -> str:
    """``"4.2 s"``, ``"3 min 07 s"``, ``"2 h 05 min"``."""
    if seconds < 60:
        return f"{seconds:.1f} s"
    minutes, secs = divmod(int(round(seconds)), 60)
    if minutes < 60:
        return f"{minutes} min {secs:02d} s"
    return f"{minutes // 60} h {minutes % 60:02d} min"


def progress_line(finished: int, total: int, failed: int, elapsed: float) -> str:
    """The cell bar as one plain line, for a log file or a pipe."""
    from tqdm import tqdm

    left = elapsed / finished * (total - finished) if finished else None
    eta = tqdm.format_interval(left) if left is not None else "?"
    return (f"cells: {finished}/{total} done, {failed} failed "
            f"[{tqdm.format_interval(elapsed)}, ~{eta} left]")


@dataclass(frozen=True)
class StudyRun:
    """One run of a study: its cells (finished before or now) and what became of them."""

    cells: list[Cell]
    done: int      # finished in this run
    skipped: int   # finished before it
    failed: int

    def summary(self, seconds: float, report) -> str:
        return (f"finished in {duration(seconds)}: {self.done} cells done, {self.skipped} "
                f"skipped (finished before), {self.failed} failed; report: {report}")


def run_study(config: StudyConfig, seeds: list[int], out: Path, executor, command: list[str],
              quiet: bool = False, train_progress: bool = False, log=print,
              warn=_stderr, interactive: bool | None = None) -> StudyRun:
    """Run every unfinished cell of the study. ``warn`` gets what a user must see even with
    ``quiet`` (damaged folders, failed cells). Progress is a bar where stderr is a terminal
    (``interactive``, found out when None) and otherwise a plain ``log`` line per finished
    unit."""
    from tqdm.auto import tqdm

    if interactive is None:
        interactive = on_terminal(sys.stderr)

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
        done = failed = 0
        plain = not quiet and not interactive and pending > 0
        started = time.monotonic()
        with tqdm(total=pending, desc="cells", unit="cell", smoothing=0, bar_format=CELL_BAR,
                  disable=quiet or not interactive or not pending) as bar:
            for _unit, result in executor.run(units, out):
                for outcome in result.cells:
                    if outcome.ok:
                        done += 1
                    else:
                        failed += 1
                        note = f"failed: {outcome.folder}: {outcome.error}"
                        if bar.disable:
                            warn(note)
                        else:
                            bar.write(note, file=sys.stderr)
                    bar.update(1)
                if plain:
                    log(progress_line(done + failed, pending, failed,
                                      time.monotonic() - started))
        shutil.rmtree(out / STAGING, ignore_errors=True)
    if failed and not quiet:
        log(f"{failed} cell(s) failed; see traceback.txt in their folders; "
            "a rerun retries them")
    return StudyRun(cells, done, len(cells) - pending, failed)
