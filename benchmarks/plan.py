"""Planning and resume: which work a study folder still needs, as typed work units.

A study trains each (agent, seed) once and runs every extractor on it, so the unit of work is
one (agent, seed) with its unfinished cells: a ``WorkUnit``. The planner checks what the folder
holds against the settings asked for (refusing results made with other ones rather than mixing
them into one table), removes damaged records so that they are redone, and leaves finished
cells alone.
"""

from __future__ import annotations

import shutil
from dataclasses import dataclass
from pathlib import Path

from benchmarks.config import HarnessError, StudyConfig, digest, env_defaults, flatten
from benchmarks.folder import (
    STUDY_FILE,
    Cell,
    agent_relpath,
    folder_problem,
    is_finished,
)
from dzenv.plumbing.files import read_json


@dataclass(frozen=True)
class PendingCell:
    """One extractor still to run on a unit's agent."""

    extractor: str
    params: dict
    settings: dict     # what the cell's config.json records; its digest is config_hash
    config_hash: str


@dataclass(frozen=True)
class WorkUnit:
    """One (agent, seed) of a study: train the agent (or load it), then run each pending cell
    on it. It holds everything a worker needs and nothing of the driver's, so it pickles to a
    spawned process or a Ray task on another machine."""

    preset: str
    agent: str
    seed: int
    budget: int
    agent_params: dict
    agent_settings: dict   # what training.json records; its digest is agent_hash
    agent_hash: str
    cells: tuple[PendingCell, ...]  # empty when only the agent folder needs redoing
    env: dict
    experience: dict
    validator: dict
    meta: dict             # provenance, copied into every record
    progress: bool = False
    agent_files: dict[str, bytes] | None = None  # a trained agent shipped to a remote worker

    @property
    def agent_dir(self) -> str:
        return agent_relpath(self.preset, self.agent, self.seed)

    def cell(self, extractor: str) -> Cell:
        return Cell(self.preset, self.agent, extractor, self.seed)


def plan_units(config: StudyConfig, seeds: list[int], out: Path, meta: dict,
               progress: bool, log=None) -> tuple[list[WorkUnit], list[Cell]]:
    """The work left: one unit per (agent, seed) with its unfinished extractors, and the list
    of every cell of the study. Raises HarnessError where ``out`` holds results made with
    other settings, rather than mixing them into one table. A damaged agent folder is named
    (through ``log``) and removed, to be trained again; a damaged cell is named and redone."""
    log = log or (lambda msg: None)
    shared = {"env": config.env, "experience": config.experience,
              "validator": config.validator}
    units, cells = [], []
    for agent, a in config.agents.items():
        for seed in seeds:
            agent_settings = {"preset": config.preset, "env": config.env, "agent": agent,
                              "seed": seed, "budget": a["budget"], "params": a["params"]}
            agent_hash = digest(agent_settings)
            agent_folder = out / agent_relpath(config.preset, agent, seed)
            retrain = False
            if agent_folder.exists():
                _check_match(agent_folder / "training.json", "agent_hash", agent_hash,
                             agent_settings)
                problem = folder_problem(agent_folder)
                if problem:
                    log(f"warning: damaged agent folder {agent_folder}: {problem}; "
                        "removing it, the agent is trained again")
                    shutil.rmtree(agent_folder)
                    retrain = True
            todo = []
            for extractor, params in config.extractors.items():
                cell = Cell(config.preset, agent, extractor, seed)
                cells.append(cell)
                settings = {**shared, "preset": config.preset, "seed": seed,
                            "agent": {"name": agent, **a},
                            "extractor": {"name": extractor, "params": params}}
                cell_hash = digest(settings)
                folder = cell.folder(out)
                if (folder / "metrics.json").is_file():
                    _check_match(folder / "config.json", "config_hash", cell_hash, settings)
                if folder.exists() and not (folder / "failed.json").is_file():
                    problem = folder_problem(folder)
                    if problem is None and read_json(folder / "metrics.json") is None:
                        problem = "metrics.json is not valid JSON"
                    if problem:
                        log(f"warning: damaged cell {folder}: {problem}; running it again")
                        shutil.rmtree(folder)
                if not is_finished(folder):  # a failed record is simply redone
                    todo.append(PendingCell(extractor, params, settings, cell_hash))
            if todo or retrain:
                units.append(WorkUnit(
                    preset=config.preset, agent=agent, seed=seed, budget=a["budget"],
                    agent_params=a["params"], agent_settings=agent_settings,
                    agent_hash=agent_hash, cells=tuple(todo), meta=meta, progress=progress,
                    **shared))
    return units, cells


def _differ(old: dict, new: dict) -> list[str]:
    """The settings that differ between a record and this run. A record written before an
    environment setting existed lacks it: it reads as the setting's default (a new setting's
    default is what the world did before it), so older folders still take new cells."""
    defaults = env_defaults()

    def filled(settings):
        env = settings.get("env")
        return {**settings, "env": {**defaults, **env}} if isinstance(env, dict) else settings

    old, new = flatten(filled(old)), flatten(filled(new))
    return sorted(k for k in old.keys() | new.keys() if old.get(k) != new.get(k))


def _check_match(path: Path, key: str, expected: str, settings: dict) -> None:
    if not path.is_file():
        return
    found = read_json(path)
    if not isinstance(found, dict):
        return  # an unreadable record is redone, not trusted
    if found.get(key) == expected:
        return
    differ = _differ(found.get("settings", {}), settings)
    if differ:
        raise HarnessError(f"{path.parent} was made with other settings (differ: "
                           f"{', '.join(differ[:5])}); use another --out or delete it")


# --- one folder, one study -------------------------------------------------------------------
def study_record(config: StudyConfig) -> dict:
    """What makes two runs one study: the preset and the settings every cell shares."""
    settings = {"preset": config.preset, "env": config.env,
                "experience": config.experience, "validator": config.validator}
    return {"study_hash": digest(settings), "settings": settings}


def claim_study(out: Path, config: StudyConfig, command: list[str], log=None) -> dict:
    """Check that ``out`` holds this study (or none); return the record for
    ``OUT/study.json`` with this run's command added (the caller writes it once every cell
    is checked too). Another preset or other shared settings: a HarnessError naming them.
    Other agents, extractors or seeds of the same study are welcome."""
    log = log or (lambda msg: None)
    mine = study_record(config)
    path = out / STUDY_FILE
    found = read_json(path) if path.exists() else None
    if path.exists() and not isinstance(found, dict):
        log(f"warning: {path} is damaged; writing it again (each cell checks its own "
            "settings)")
        found = None
    if found is None:
        others = sorted(p.name for p in (out / "cells").glob("*") if p.is_dir()) \
            if (out / "cells").is_dir() else []
        others = [p for p in others if p != config.preset]
        if others:
            raise HarnessError(f"{out} holds a study of preset {others[0]!r}, not "
                               f"{config.preset!r}; use another --out")
        found = {**mine, "runs": []}
    elif found.get("settings", {}).get("preset") != config.preset:
        raise HarnessError(f"{out} holds a study of preset "
                           f"{found.get('settings', {}).get('preset')!r}, not "
                           f"{config.preset!r}; one folder holds one study: use another --out")
    elif found.get("study_hash") != mine["study_hash"]:
        differ = _differ(found.get("settings", {}), mine["settings"])
        if differ:
            raise HarnessError(f"{out} holds another study (differ: {', '.join(differ[:5])}); "
                               "one folder holds one study: use another --out")
    found["runs"] = [*found.get("runs", []), command][-50:]
    return found
