"""Study cells: train each (agent, seed, preset) once, then run every extractor on it.

Layout under the study folder ``OUT``::

    OUT/agents/<preset>/<agent>/seed<k>/          agent/ (agent.save), curve.csv, training.json
    OUT/cells/<preset>/<agent>/<extractor>/seed<k>/
        config.json metrics.json curve.csv rules.txt rules.json rules_readable.txt agent -> ...
    (a failed cell: config.json failed.json traceback.txt, retried by the next run)

Every folder is built under ``OUT/.staging`` and moved into place with ``os.replace``, so a
folder that exists is complete: a killed study loses only the cells it was working on. Its
``manifest.json`` (every file's size and sha256), written last, is what makes it finished: a
folder whose files no longer match (truncated, emptied, deleted) is named and redone.
``OUT/study.json`` records the study a folder holds (preset, environment, experience and
validator settings); a run with other ones is refused.
"""

from __future__ import annotations

import fcntl
import hashlib
import json
import os
import shutil
import sys
import tempfile
import time
import traceback
import uuid
from dataclasses import dataclass
from pathlib import Path

import pandas as pd

from benchmarks.config import HarnessError, StudyConfig, digest, flatten
from extractors.formats import atomic_write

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


MANIFEST = "manifest.json"
STUDY_FILE = "study.json"


def is_finished(folder: Path) -> bool:
    """A cell is finished when it has metrics and every file matches its manifest."""
    return (folder / "metrics.json").is_file() and folder_problem(folder) is None


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def write_manifest(folder: Path) -> None:
    """List every plain file of ``folder`` (links are not the folder's own) with its size and
    sha256; written last, so a folder with a matching manifest was written whole."""
    files = {}
    for path in sorted(folder.rglob("*")):
        if path.is_file() and not path.is_symlink() and path.name != MANIFEST:
            rel = str(path.relative_to(folder))
            files[rel] = {"size": path.stat().st_size, "sha256": _sha256(path)}
    write_json(folder / MANIFEST, {"files": files})


def folder_problem(folder: Path) -> str | None:
    """None if ``folder`` matches its manifest, else what is wrong, in a few words."""
    try:
        files = json.loads((folder / MANIFEST).read_text())["files"]
        if not isinstance(files, dict):
            raise TypeError
    except FileNotFoundError:
        return "no manifest.json (written last: the folder was never finished)"
    except (OSError, ValueError, KeyError, TypeError):
        return "manifest.json is damaged"
    for rel, want in files.items():
        path = folder / rel
        if not path.is_file():
            return f"{rel} is missing"
        size = path.stat().st_size
        if size != want.get("size"):
            return f"{rel} has {size} bytes, the manifest says {want.get('size')}"
        if _sha256(path) != want.get("sha256"):
            return f"{rel} differs from the manifest (sha256)"
    return None


def read_json(path: Path):
    """The JSON in ``path``, or None if it is missing or not valid JSON (never a traceback)."""
    try:
        return json.loads(Path(path).read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        return None


# --- atomic folders --------------------------------------------------------------------------
def write_json(path: Path, obj) -> None:
    atomic_write(path, [json.dumps(obj, indent=2, sort_keys=True, default=_jsonable) + "\n"])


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
    """Write the folder's manifest (unless it came with one) and move the folder into place,
    replacing only a failed or damaged record (finished cells are never rescheduled)."""
    if not (tmp / MANIFEST).is_file():
        write_manifest(tmp)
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
                progress: bool, log=None) -> tuple[list[dict], list[Cell]]:
    """The work left: one spec per (agent, seed) with its unfinished extractors, and the list
    of every cell of the study. Raises HarnessError where ``out`` holds results made with
    other settings, rather than mixing them into one table. A damaged agent folder is named
    (through ``log``) and removed, to be trained again; a damaged cell is named and redone."""
    log = log or (lambda msg: None)
    shared = {"env": config.env, "experience": config.experience,
              "validator": config.validator}
    specs, cells = [], []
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
            todo = {}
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
                    todo[extractor] = {"params": params, "settings": settings,
                                       "config_hash": cell_hash}
            if todo or retrain:
                specs.append({"preset": config.preset, "agent": agent, "seed": seed,
                              "budget": a["budget"], "agent_params": a["params"],
                              "agent_settings": agent_settings, "agent_hash": agent_hash,
                              "extractors": todo, **shared, "meta": meta,
                              "progress": progress})
    return specs, cells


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
        old, new = flatten(found.get("settings", {})), flatten(mine["settings"])
        differ = sorted(k for k in old.keys() | new.keys() if old.get(k) != new.get(k))
        raise HarnessError(f"{out} holds another study (differ: {', '.join(differ[:5])}); "
                           "one folder holds one study: use another --out")
    found["runs"] = [*found.get("runs", []), command][-50:]
    return found


def cells_on_disk(out: Path) -> list[Cell]:
    """Every cell folder of the study, whichever run made it."""
    cells = []
    for folder in sorted(Path(out).glob("cells/*/*/*/seed*")):
        if folder.is_dir() and folder.name[4:].isdigit():
            preset, agent, extractor = folder.parts[-4:-1]
            cells.append(Cell(preset, agent, extractor, int(folder.name[4:])))
    return cells


def _check_match(path: Path, key: str, expected: str, settings: dict) -> None:
    if not path.is_file():
        return
    found = read_json(path)
    if not isinstance(found, dict):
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
        if not spec["extractors"]:  # only the agent was damaged: its cells are whole
            return {"cells": cells, "trained": trained}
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
    make_agent(spec["agent"], env_config, seed=spec["seed"], **spec["agent_params"]).learn(1)
    warmup = time.perf_counter() - t0
    agent = make_agent(spec["agent"], env_config, seed=spec["seed"], **spec["agent_params"])
    t0 = time.perf_counter()
    curve = agent.learn(spec["budget"], progress=spec["progress"])
    seconds = time.perf_counter() - t0
    tmp = new_staging(root)
    agent.save(tmp / "agent")
    pd.DataFrame(curve).to_csv(tmp / "curve.csv", index=False)
    training = {"agent_hash": spec["agent_hash"], "settings": spec["agent_settings"],
                "training_seconds": seconds, "warmup_seconds": warmup,
                "budget": spec["budget"],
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
    from dzenv.params import check_is_fitted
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
    check_is_fitted(extractor, "rules_")  # a plugin's fit that set no rules fails by name
    ruleset = extractor.rules_
    t0 = time.perf_counter()
    record = dict(validator.score(ruleset, agent, experience, extraction_seconds))
    validation_seconds = time.perf_counter() - t0

    (tmp / "rules.json").write_text(formats.to_json(ruleset))
    (tmp / "rules_readable.txt").write_text(formats.to_readable(ruleset))
    if ruleset.exact_body:  # the thesis text lists exact states; a default rule is left out
        formats.write_thesis_text(ruleset, tmp / "rules.txt")
    from extractors.pictures import plot_rules

    plot_rules(ruleset, tmp / "rules.png",
               title=f"{spec['agent']} + {name}, seed {spec['seed']}: {len(ruleset)} rules")
    shutil.copyfile(agent_folder / "curve.csv", tmp / "curve.csv")
    metrics = {"status": "ok", **spec_ids(spec, name), **record,
               "training_seconds": training["training_seconds"],
               "warmup_seconds": training.get("warmup_seconds", float("nan")),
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
        specs, cells = group_specs(config, seeds, out, meta, train_progress, log=warn)
        write_json(out / STUDY_FILE, record)
        pending = sum(len(s["extractors"]) for s in specs)
        if not quiet:
            log(f"{len(cells)} cells, {len(cells) - pending} already finished, "
                f"{pending} to run -> {out}")
        failed = 0
        # No ETA on this bar: cells differ in cost by orders of magnitude (a trained agent
        # is shared by its extractors); each worker's training bar shows its own rate and ETA.
        with tqdm(total=pending, desc="cells", unit="cell", disable=quiet or not pending,
                  bar_format="{desc}: {n_fmt}/{total_fmt} done [{elapsed}]{postfix}") as bar:
            for _spec, result in executor.run(specs, out):
                for cell in result["cells"]:
                    if cell["status"] != "ok":
                        failed += 1
                        bar.write(f"failed: {cell['folder']}: {cell['error']}", file=sys.stderr)
                    bar.update(1)
        shutil.rmtree(out / STAGING, ignore_errors=True)
    if failed and not quiet:
        log(f"{failed} cell(s) failed; see traceback.txt in their folders; "
            "a rerun retries them")
    return cells


def write_text(path: Path, text: str) -> None:
    atomic_write(path, [text])
