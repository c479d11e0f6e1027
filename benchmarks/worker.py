"""The work of one ``WorkUnit``, wherever it runs: train (or load) the agent, collect its
experience once, then extract, validate and write each pending cell.

Every folder is built under staging and committed whole (``benchmarks.folder``). A failing
extractor fails its own cell; a failing training or evaluation fails every cell of the unit;
either way the study goes on, and a rerun retries what failed.
"""

from __future__ import annotations

import shutil
import sys
import tempfile
import time
import traceback
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import pandas as pd

from benchmarks.folder import CHECKPOINTS, Cell, commit, link_agent, new_staging, pack, unpack
from benchmarks.plan import PendingCell, WorkUnit
from dzenv.plumbing.files import read_json, write_json


@dataclass(frozen=True)
class CellOutcome:
    cell: Cell
    error: str | None = None  # None: the cell finished

    @property
    def ok(self) -> bool:
        return self.error is None

    @property
    def folder(self) -> str:
        return self.cell.relpath


@dataclass(frozen=True)
class UnitResult:
    cells: tuple[CellOutcome, ...]
    trained: bool
    files: dict[str, bytes] | None = None  # a remote worker's finished folders, packed


def run_unit(unit: WorkUnit, out: str | None = None) -> UnitResult:
    """Train (or load) one agent, then run each pending extractor on it.

    With ``out`` (a disk the driver shares), finished folders go straight into place there.
    Without it (a Ray worker elsewhere), the work happens in a temporary folder and the
    finished folders come back packed in the result, for the driver to write
    (``commit_packed``).
    """
    remote = out is None
    root = Path(tempfile.mkdtemp(prefix="dzrules-")) if remote else Path(out)
    try:
        if remote and unit.agent_files:
            unpack(unit.agent_files, root)
        result = _run_unit(unit, root)
        if remote:
            rels = [c.folder for c in result.cells]
            if result.trained:
                rels.append(unit.agent_dir)
            result = replace(result, files=pack(root, rels))
        return result
    finally:
        if remote:
            shutil.rmtree(root, ignore_errors=True)


@dataclass
class _Trained:
    """What every cell of a unit shares: the agent, its experience and its evaluation."""

    agent: Any
    training: dict
    folder: Path
    experience: Any
    experience_seconds: float
    validator: Any
    agent_eval: dict


def _run_unit(unit: WorkUnit, root: Path) -> UnitResult:
    from dzenv.config import EnvConfig

    env_config = EnvConfig(**unit.env)
    agent_folder = root / unit.agent_dir
    trained = False
    try:
        agent, training, trained = _train_or_load(unit, env_config, agent_folder, root)
        if not unit.cells:  # only the agent was damaged: its cells are whole
            return UnitResult((), trained)
        from extractors.experience import collect_experience
        from extractors.validator import RuleValidator

        t0 = time.perf_counter()
        experience = collect_experience(agent, env_config, seed=unit.seed, **unit.experience)
        experience_seconds = time.perf_counter() - t0
        # One validator per agent: it caches the agent's held-out states and evaluation, and
        # evaluates the agent on the very episodes its rules are run on.
        validator = RuleValidator(env_config, seed=unit.seed, **unit.validator)
        shared = _Trained(agent, training, agent_folder, experience, experience_seconds,
                          validator, validator.agent_evaluation(agent))
    except Exception as exc:  # the whole unit fails: every cell records why
        stage = "training" if not agent_folder.exists() else "experience/evaluation"
        return UnitResult(tuple(_write_failure(unit, p, root, stage, exc) for p in unit.cells),
                          trained)
    outcomes = []
    for pending in unit.cells:
        try:
            outcomes.append(_run_cell(unit, pending, root, shared))
        except Exception as exc:  # one failing extractor must not stop the study
            outcomes.append(_write_failure(unit, pending, root, "extraction", exc))
    return UnitResult(tuple(outcomes), trained)


def _train_or_load(unit: WorkUnit, env_config, folder: Path, root: Path):
    from agents import AgentFileError, load_agent, make_agent

    if (folder / "training.json").is_file():
        training = read_json(folder / "training.json")
        try:
            if not isinstance(training, dict):
                raise AgentFileError(f"{folder / 'training.json'}: not valid JSON")
            return load_agent(folder / "agent"), training, False
        except AgentFileError as exc:  # damaged after its manifest was checked, or remote
            print(f"warning: damaged agent folder {folder}: {exc}; removing it, the agent "
                  "is trained again", file=sys.stderr)
            shutil.rmtree(folder, ignore_errors=True)
    # Warm up on a throwaway agent first, so that compiling (numba) and first-call set-up
    # are not counted as training: the same work costs 12 s on a cold cache, 0.05 s warm.
    t0 = time.perf_counter()
    make_agent(unit.agent, env_config, seed=unit.seed, **unit.agent_params).learn(1)
    warmup = time.perf_counter() - t0
    agent = make_agent(unit.agent, env_config, seed=unit.seed, **unit.agent_params)
    # An agent that checkpoints (the deep ones) keeps one here while it trains, so that an
    # interrupted study resumes its training where it stopped; it goes once the agent is saved.
    checkpoint = root / CHECKPOINTS / unit.agent_hash
    resumable = getattr(agent, "checkpoints", False)
    t0 = time.perf_counter()
    curve = agent.learn(unit.budget, progress=unit.progress,
                        **({"checkpoint": checkpoint} if resumable else {}))
    seconds = time.perf_counter() - t0
    tmp = new_staging(root)
    agent.save(tmp / "agent")
    pd.DataFrame(curve).to_csv(tmp / "curve.csv", index=False)
    training = {"agent_hash": unit.agent_hash, "settings": unit.agent_settings,
                "training_seconds": seconds, "warmup_seconds": warmup,
                "budget": unit.budget, "resumed_from": int(getattr(agent, "resumed_from_", 0)),
                "budget_unit": agent.budget_unit, "n_episodes": int(len(curve)),
                "meta": unit.meta}
    if getattr(agent, "selection_", None):  # the checks that picked the kept table (qtable)
        training["selection"] = agent.selection_
    write_json(tmp / "training.json", training)
    commit(tmp, folder)
    shutil.rmtree(checkpoint, ignore_errors=True)
    return agent, training, True


def _cell_config(unit: WorkUnit, pending: PendingCell) -> dict:
    return {"cell": asdict(unit.cell(pending.extractor)), "config_hash": pending.config_hash,
            "settings": pending.settings, "agent_dir": unit.agent_dir, **unit.meta}


def _run_cell(unit: WorkUnit, pending: PendingCell, root: Path, shared: _Trained) -> CellOutcome:
    from dzenv.plumbing.params import check_is_fitted
    from extractors import formats, make_extractor
    from extractors.pictures import plot_rules

    cell = unit.cell(pending.extractor)
    tmp = new_staging(root)
    write_json(tmp / "config.json", _cell_config(unit, pending))
    extractor = make_extractor(pending.extractor, **pending.params)
    t0 = time.perf_counter()
    extractor.fit(shared.experience)
    extraction_seconds = time.perf_counter() - t0
    check_is_fitted(extractor, "rules_")  # a plugin's fit that set no rules fails by name
    ruleset = extractor.rules_
    t0 = time.perf_counter()
    record = dict(shared.validator.score(ruleset, shared.agent, shared.experience,
                                         extraction_seconds))
    validation_seconds = time.perf_counter() - t0

    (tmp / "rules.json").write_text(formats.to_json(ruleset))
    (tmp / "rules_readable.txt").write_text(formats.to_readable(ruleset))
    if ruleset.exact_body:  # the thesis text lists exact states; a default rule is left out
        formats.write_thesis_text(ruleset, tmp / "rules.txt")
    plot_rules(ruleset, tmp / "rules.png", title=f"{unit.agent} + {pending.extractor}, seed "
                                                 f"{unit.seed}: {len(ruleset)} rules")
    if (shared.folder / "curve.csv").is_file():  # a published agent's is left local
        shutil.copyfile(shared.folder / "curve.csv", tmp / "curve.csv")
    training = shared.training
    metrics = {"status": "ok", **asdict(cell), **record,
               "training_seconds": training["training_seconds"],
               "warmup_seconds": training.get("warmup_seconds", float("nan")),
               "extraction_seconds": extraction_seconds,
               "experience_seconds": shared.experience_seconds,
               "validation_seconds": validation_seconds,
               "n_experience_states": len(shared.experience.states),
               **{f"agent_eval_{k}": v for k, v in shared.agent_eval.items()}}
    write_json(tmp / "metrics.json", metrics)
    link_agent(tmp, root / cell.relpath, shared.folder)
    commit(tmp, root / cell.relpath)
    return CellOutcome(cell)


def _write_failure(unit: WorkUnit, pending: PendingCell, root: Path, stage: str,
                   exc: BaseException) -> CellOutcome:
    cell = unit.cell(pending.extractor)
    tmp = new_staging(root)
    error = f"{type(exc).__name__}: {exc}"
    write_json(tmp / "config.json", _cell_config(unit, pending))
    write_json(tmp / "failed.json", {"status": "failed", **asdict(cell), "stage": stage,
                                     "error": error})
    (tmp / "traceback.txt").write_text(
        "".join(traceback.format_exception(type(exc), exc, exc.__traceback__)))
    commit(tmp, root / cell.relpath)
    return CellOutcome(cell, error)


def unit_failure(unit: WorkUnit, out: Path, error: str) -> UnitResult:
    """Record every pending cell of a unit whose worker died (crash, lost node)."""
    exc = RuntimeError(error)
    return UnitResult(tuple(_write_failure(unit, p, out, "worker", exc) for p in unit.cells),
                      False)


def commit_packed(unit: WorkUnit, result: UnitResult, out: Path) -> UnitResult:
    """Write a remote worker's folders: unpack under staging, then move each into place
    (the agent before the cells that link to it). Returns the result without its files."""
    tmp = new_staging(out)
    try:
        unpack(result.files or {}, tmp)
        agents = tmp / "agents"
        for path in sorted(agents.glob("*/*/seed*")) if agents.is_dir() else []:
            commit(path, out / path.relative_to(tmp))
        for outcome in result.cells:
            rel = outcome.folder
            if not (tmp / rel).is_dir():
                continue
            if outcome.ok:
                link_agent(tmp / rel, out / rel, out / unit.agent_dir)
            commit(tmp / rel, out / rel)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return replace(result, files=None)
