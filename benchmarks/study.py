"""Study cells: train each (agent, seed, preset) once, then run every extractor on it.

Layout under the study folder ``OUT``::

    OUT/agents/<preset>/<agent>/seed<k>/          agent/ (agent.save), curve.csv, training.json
    OUT/cells/<preset>/<agent>/<extractor>/seed<k>/
        config.json metrics.json curve.csv rules.txt rules.json rules_readable.txt agent -> ...
    (a failed cell: config.json failed.json traceback.txt, retried by the next run)

Every folder is built under ``OUT/.staging`` and moved into place with ``os.replace``, so a
folder that exists is complete: a killed study loses only the cells it was working on.
"""

from __future__ import annotations

import fcntl
import inspect
import json
import os
import shutil
import tempfile
import time
import traceback
import uuid
from dataclasses import dataclass
from pathlib import Path

import pandas as pd

from benchmarks.config import HarnessError, StudyConfig, digest, flatten

STAGING = ".staging"


@dataclass(frozen=True)
class Cell:
    preset: str
    agent: str
    extractor: str
    seed: int

    def folder(self, out: Path) -> Path:
        return Path(out) / cell_relpath(self.preset, self.agent, self.extractor, self.seed)


def cell_relpath(preset, agent, extractor, seed) -> str:
    return f"cells/{preset}/{agent}/{extractor}/seed{seed}"


def agent_relpath(preset, agent, seed) -> str:
    return f"agents/{preset}/{agent}/seed{seed}"


def is_finished(folder: Path) -> bool:
    return (folder / "metrics.json").is_file()


# --- atomic folders --------------------------------------------------------------------------
def write_json(path: Path, obj) -> None:
    tmp = path.with_name(path.name + f".{os.getpid()}.tmp")
    tmp.write_text(json.dumps(obj, indent=2, sort_keys=True, default=_jsonable) + "\n")
    os.replace(tmp, path)


def _jsonable(value):
    if hasattr(value, "item"):  # numpy scalars
        return value.item()
    if hasattr(value, "tolist"):
        return value.tolist()
    return str(value)


def new_staging(root: Path) -> Path:
    path = Path(root) / STAGING / uuid.uuid4().hex
    path.mkdir(parents=True)
    return path


def commit(tmp: Path, final: Path) -> None:
    """Move a finished folder into place. A failed cell's old record is the only thing ever
    replaced (finished cells are never rescheduled)."""
    final.parent.mkdir(parents=True, exist_ok=True)
    if final.exists():
        shutil.rmtree(final)
    os.replace(tmp, final)


def pack(root: Path, relpaths: list[str]) -> dict[str, bytes]:
    """Folders as ``{relative file path: bytes}``, to cross to a machine without our disk."""
    files = {}
    for rel in relpaths:
        for path in sorted((root / rel).rglob("*")):
            if path.is_file() and not path.is_symlink():
                files[str(path.relative_to(root))] = path.read_bytes()
    return files


def unpack(files: dict[str, bytes], root: Path) -> None:
    for rel, data in files.items():
        path = (root / rel).resolve()
        if not path.is_relative_to(root.resolve()):  # never write outside the staging folder
            raise ValueError(f"refusing to unpack {rel!r} outside {root}")
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(data)


class StudyLock:
    """One study at a time per output folder: two would race on the same cells."""

    def __init__(self, out: Path):
        self.path = Path(out) / ".lock"

    def __enter__(self):
        self.fh = open(self.path, "w")
        try:
            fcntl.flock(self.fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError as exc:
            self.fh.close()
            raise HarnessError(f"another study is writing to {self.path.parent}; "
                               "wait for it or use another --out") from exc
        return self

    def __exit__(self, *exc):
        fcntl.flock(self.fh, fcntl.LOCK_UN)
        self.fh.close()


# --- planning --------------------------------------------------------------------------------
def group_specs(config: StudyConfig, seeds: list[int], out: Path, meta: dict,
                progress: bool) -> tuple[list[dict], list[Cell]]:
    """The work left: one spec per (agent, seed) with its unfinished extractors, and the list
    of every cell of the study. Raises HarnessError where ``out`` holds results made with
    other settings, rather than mixing them into one table."""
    shared = {"env": config.env, "experience": config.experience,
              "validator": config.validator}
    specs, cells = [], []
    for agent, a in config.agents.items():
        for seed in seeds:
            agent_settings = {"preset": config.preset, "env": config.env, "agent": agent,
                              "seed": seed, "budget": a["budget"], "params": a["params"]}
            agent_hash = digest(agent_settings)
            _check_match(out / agent_relpath(config.preset, agent, seed) / "training.json",
                         "agent_hash", agent_hash, agent_settings)
            todo = {}
            for extractor, params in config.extractors.items():
                cell = Cell(config.preset, agent, extractor, seed)
                cells.append(cell)
                settings = {**shared, "preset": config.preset, "seed": seed,
                            "agent": {"name": agent, **a},
                            "extractor": {"name": extractor, "params": params}}
                cell_hash = digest(settings)
                folder = cell.folder(out)
                if is_finished(folder):  # a failed record is simply redone
                    _check_match(folder / "config.json", "config_hash", cell_hash, settings)
                if not is_finished(folder):
                    todo[extractor] = {"params": params, "settings": settings,
                                       "config_hash": cell_hash}
            if todo:
                specs.append({"preset": config.preset, "agent": agent, "seed": seed,
                              "budget": a["budget"], "agent_params": a["params"],
                              "agent_settings": agent_settings, "agent_hash": agent_hash,
                              "extractors": todo, **shared, "meta": meta,
                              "progress": progress})
    return specs, cells


def _check_match(path: Path, key: str, expected: str, settings: dict) -> None:
    if not path.is_file():
        return
    try:
        found = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError):
        return  # an unreadable record is redone, not trusted
    if found.get(key) == expected:
        return
    old, new = flatten(found.get("settings", {})), flatten(settings)
    differ = sorted(k for k in old.keys() | new.keys() if old.get(k) != new.get(k))
    raise HarnessError(f"{path.parent} was made with other settings (differ: "
                       f"{', '.join(differ[:5]) or 'unknown'}); use another --out or delete it")


# --- the work of one (agent, seed): runs in a worker -------------------------------------
def run_group(spec: dict, out: str | None = None) -> dict:
    """Train (or load) one agent, then run each pending extractor on it.

    With ``out`` (a disk the driver shares), finished folders go straight into place there.
    Without it (a Ray worker elsewhere), the work happens in a temporary folder and the
    finished folders come back packed in the result, for the driver to write.
    """
    remote = out is None
    root = Path(tempfile.mkdtemp(prefix="dzrules-")) if remote else Path(out)
    try:
        if remote and spec.get("agent_files"):
            unpack(spec["agent_files"], root)
        results = _run_group(spec, root)
        if remote:
            rels = [r["folder"] for r in results["cells"]]
            if results["trained"]:
                rels.append(agent_relpath(spec["preset"], spec["agent"], spec["seed"]))
            results["files"] = pack(root, rels)
        return results
    finally:
        if remote:
            shutil.rmtree(root, ignore_errors=True)


def _run_group(spec: dict, root: Path) -> dict:
    from dzenv.config import EnvConfig

    env_config = EnvConfig(**spec["env"])
    agent_folder = root / agent_relpath(spec["preset"], spec["agent"], spec["seed"])
    cells, trained = [], False
    try:
        agent, training, trained = _train_or_load(spec, env_config, agent_folder, root)
        t0 = time.perf_counter()
        experience = _collect(agent, env_config, spec)
        experience_seconds = time.perf_counter() - t0
        from extractors.validator import RuleValidator

        # One validator per agent: it caches the agent's held-out states and evaluation, and
        # evaluates the agent on the very episodes its rules are run on.
        validator = RuleValidator(env_config, seed=spec["seed"], **spec["validator"])
        agent_eval = validator.agent_evaluation(agent)
    except Exception as exc:  # the whole group fails: every cell records why
        stage = "training" if not agent_folder.exists() else "experience/evaluation"
        for name, ext in spec["extractors"].items():
            cells.append(_write_failure(spec, name, ext, root, stage, exc))
        return {"cells": cells, "trained": trained}
    for name, ext in spec["extractors"].items():
        try:
            cells.append(_run_cell(spec, name, ext, root, agent, experience, agent_eval,
                                   validator, training, experience_seconds, agent_folder))
        except Exception as exc:  # one failing extractor must not stop the study
            cells.append(_write_failure(spec, name, ext, root, "extraction", exc))
    return {"cells": cells, "trained": trained}


def _train_or_load(spec, env_config, folder: Path, root: Path):
    from agents import load_agent, make_agent

    if (folder / "training.json").is_file():
        training = json.loads((folder / "training.json").read_text())
        return load_agent(folder / "agent"), training, False
    agent = make_agent(spec["agent"], env_config, seed=spec["seed"], **spec["agent_params"])
    t0 = time.perf_counter()
    curve = agent.learn(spec["budget"], progress=spec["progress"])
    seconds = time.perf_counter() - t0
    tmp = new_staging(root)
    agent.save(tmp / "agent")
    pd.DataFrame(curve).to_csv(tmp / "curve.csv", index=False)
    training = {"agent_hash": spec["agent_hash"], "settings": spec["agent_settings"],
                "training_seconds": seconds, "budget": spec["budget"],
                "budget_unit": agent.budget_unit, "n_episodes": int(len(curve)),
                "meta": spec["meta"]}
    write_json(tmp / "training.json", training)
    commit(tmp, folder)
    return agent, training, True


def _collect(agent, env_config, spec):
    from extractors.experience import collect_experience

    return collect_experience(agent, env_config, seed=spec["seed"], **spec["experience"])


def _cell_config(spec, name, ext, agent_folder_rel: str) -> dict:
    return {"cell": {"preset": spec["preset"], "agent": spec["agent"], "extractor": name,
                     "seed": spec["seed"]},
            "config_hash": ext["config_hash"], "settings": ext["settings"],
            "agent_dir": agent_folder_rel, **spec["meta"]}


def _run_cell(spec, name, ext, root, agent, experience, agent_eval, validator, training,
              experience_seconds, agent_folder) -> dict:
    from extractors import formats, make_extractor

    rel = cell_relpath(spec["preset"], spec["agent"], name, spec["seed"])
    tmp = new_staging(root)
    write_json(tmp / "config.json",
               _cell_config(spec, name, ext, agent_relpath(spec["preset"], spec["agent"],
                                                           spec["seed"])))
    extractor = make_extractor(name, **ext["params"])
    t0 = time.perf_counter()
    extractor.fit(experience)
    extraction_seconds = time.perf_counter() - t0
    ruleset = extractor.rules_
    t0 = time.perf_counter()
    score_kwargs = {}
    if "extraction_seconds" in inspect.signature(validator.score).parameters:
        score_kwargs["extraction_seconds"] = extraction_seconds
    record = dict(validator.score(ruleset, agent, experience, **score_kwargs))
    validation_seconds = time.perf_counter() - t0

    (tmp / "rules.json").write_text(formats.to_json(ruleset))
    (tmp / "rules_readable.txt").write_text(formats.to_readable(ruleset))
    if len(ruleset) and all(rule.is_exact for rule in ruleset.rules):
        formats.write_thesis_text(ruleset, tmp / "rules.txt")
    shutil.copyfile(agent_folder / "curve.csv", tmp / "curve.csv")
    metrics = {"status": "ok", **spec_ids(spec, name), **record,
               "training_seconds": training["training_seconds"],
               "extraction_seconds": extraction_seconds,
               "experience_seconds": experience_seconds,
               "validation_seconds": validation_seconds,
               "n_experience_states": len(experience.states),
               **{f"agent_eval_{k}": v for k, v in agent_eval.items()}}
    write_json(tmp / "metrics.json", metrics)
    _link_agent(tmp, root / rel, agent_folder)
    commit(tmp, root / rel)
    return {"extractor": name, "status": "ok", "folder": rel,
            "agent_dir": agent_relpath(spec["preset"], spec["agent"], spec["seed"])}


def spec_ids(spec, extractor) -> dict:
    return {"preset": spec["preset"], "agent": spec["agent"], "extractor": extractor,
            "seed": spec["seed"]}


def _link_agent(tmp: Path, final: Path, agent_folder: Path) -> None:
    # A relative link keeps the study folder movable; the path is in config.json anyway.
    try:
        os.symlink(os.path.relpath(agent_folder / "agent", final), tmp / "agent")
    except OSError:
        pass


def _write_failure(spec, name, ext, root, stage, exc) -> dict:
    rel = cell_relpath(spec["preset"], spec["agent"], name, spec["seed"])
    tmp = new_staging(root)
    error = f"{type(exc).__name__}: {exc}"
    write_json(tmp / "config.json",
               _cell_config(spec, name, ext, agent_relpath(spec["preset"], spec["agent"],
                                                           spec["seed"])))
    write_json(tmp / "failed.json", {"status": "failed", **spec_ids(spec, name),
                                     "stage": stage, "error": error})
    (tmp / "traceback.txt").write_text(
        "".join(traceback.format_exception(type(exc), exc, exc.__traceback__)))
    commit(tmp, root / rel)
    return {"extractor": name, "status": "failed", "folder": rel, "error": error,
            "agent_dir": agent_relpath(spec["preset"], spec["agent"], spec["seed"])}


def worker_failure(spec: dict, out: Path, error: str) -> dict:
    """Record every pending cell of a group whose worker died (crash, lost node)."""
    exc = RuntimeError(error)
    cells = [_write_failure(spec, name, ext, out, "worker", exc)
             for name, ext in spec["extractors"].items()]
    return {"cells": cells, "trained": False}


def commit_packed(result: dict, out: Path) -> None:
    """Write a remote worker's folders: unpack under staging, then move each into place
    (the agent before the cells that link to it)."""
    tmp = new_staging(out)
    try:
        unpack(result.pop("files", {}), tmp)
        agents = tmp / "agents"
        for path in sorted(agents.glob("*/*/seed*")) if agents.is_dir() else []:
            commit(path, out / path.relative_to(tmp))
        for cell in result["cells"]:
            rel = cell["folder"]
            if not (tmp / rel).is_dir():
                continue
            if cell["status"] == "ok":
                _link_agent(tmp / rel, out / rel, out / cell["agent_dir"])
            commit(tmp / rel, out / rel)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


# --- the driver ------------------------------------------------------------------------------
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


def prepare_out(out: Path) -> None:
    try:
        out.mkdir(parents=True, exist_ok=True)
        probe = out / f".probe-{os.getpid()}"
        probe.write_text("")
        probe.unlink()
    except OSError as exc:
        raise HarnessError(f"cannot write to output folder {out}: {exc.strerror or exc}") from exc


def run_study(config: StudyConfig, seeds: list[int], out: Path, executor, command: list[str],
              quiet: bool = False, train_progress: bool = False, log=print) -> list[Cell]:
    """Run every unfinished cell of the study; return all its cells (finished before or now)."""
    from tqdm.auto import tqdm

    out = Path(out)
    prepare_out(out)
    with StudyLock(out):
        # Leftovers of an interrupted run: never moved into place, so never trusted.
        shutil.rmtree(out / STAGING, ignore_errors=True)
        meta = provenance(command)
        specs, cells = group_specs(config, seeds, out, meta, train_progress)
        pending = sum(len(s["extractors"]) for s in specs)
        if not quiet:
            log(f"{len(cells)} cells, {len(cells) - pending} already finished, "
                f"{pending} to run -> {out}")
        failed = 0
        with tqdm(total=pending, desc="cells", unit="cell", disable=quiet or not pending) as bar:
            for _spec, result in executor.run(specs, out):
                for cell in result["cells"]:
                    if cell["status"] != "ok":
                        failed += 1
                        bar.write(f"failed: {cell['folder']}: {cell['error']}")
                    bar.update(1)
        shutil.rmtree(out / STAGING, ignore_errors=True)
    if failed and not quiet:
        log(f"{failed} cell(s) failed; see traceback.txt in their folders; "
            "a rerun retries them")
    return cells


def write_text(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + f".{os.getpid()}.tmp")
    tmp.write_text(text)
    os.replace(tmp, path)
