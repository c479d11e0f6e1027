"""The study folder: where each record lives, and how a folder is known to be whole.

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
import uuid
from dataclasses import dataclass
from pathlib import Path

from benchmarks.config import HarnessError
from dzenv.plumbing.files import atomic_write, write_json

STAGING = ".staging"
# Deep agents' training checkpoints, by agent hash, while they train (benchmarks.worker).
CHECKPOINTS = ".checkpoints"
MANIFEST = "manifest.json"
STUDY_FILE = "study.json"


@dataclass(frozen=True)
class Cell:
    """One (preset, agent, extractor, seed) of a study: the key of one cell folder."""

    preset: str
    agent: str
    extractor: str
    seed: int

    @property
    def relpath(self) -> str:
        return cell_relpath(self.preset, self.agent, self.extractor, self.seed)

    def folder(self, out: Path) -> Path:
        return Path(out) / self.relpath


def cell_relpath(preset, agent, extractor, seed) -> str:
    return f"cells/{preset}/{agent}/{extractor}/seed{seed}"


def agent_relpath(preset, agent, seed) -> str:
    return f"agents/{preset}/{agent}/seed{seed}"


def cells_on_disk(out: Path) -> list[Cell]:
    """Every cell folder of the study, whichever run made it."""
    cells = []
    for folder in sorted(Path(out).glob("cells/*/*/*/seed*")):
        if folder.is_dir() and folder.name[4:].isdigit():
            preset, agent, extractor = folder.parts[-4:-1]
            cells.append(Cell(preset, agent, extractor, int(folder.name[4:])))
    return cells


# --- manifests -------------------------------------------------------------------------------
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


def left_local(folder: Path, rel: str) -> bool:
    """Whether a published study may lack this file of a finished folder: what .gitignore
    keeps out of the repository (the learning curves, the thesis text written again from
    rules.json, RER's large rules.json, whose rules_readable.txt holds every rule). A fresh
    clone has none of them, and its folders are whole without them."""
    return rel in ("curve.csv", "rules.txt") or (rel == "rules.json"
                                                  and folder.parent.name == "rer")


def _listed_file_problem(path: Path, rel: str, want: dict) -> str | None:
    """None if the file at ``path`` is the one a manifest lists as ``want``, else how not."""
    size = path.stat().st_size
    if size != want.get("size"):
        return f"{rel} has {size} bytes, the manifest says {want.get('size')}"
    if _sha256(path) != want.get("sha256"):
        return f"{rel} differs from the manifest (sha256)"
    return None


def matches_manifest(folder: Path, rel: str) -> bool:
    """Whether ``folder/rel`` is the very file its finished folder's manifest lists: a file
    left local (``left_local``) outlives a ``git checkout`` of the folder around it, and may
    then belong to another run."""
    try:
        want = json.loads((folder / MANIFEST).read_text())["files"][rel]
        return _listed_file_problem(folder / rel, rel, want) is None
    except (OSError, ValueError, KeyError, TypeError, AttributeError):
        return False


def folder_problem(folder: Path) -> str | None:
    """None if ``folder`` matches its manifest, else what is wrong, in a few words. A file
    that is present must match; one that is absent is damage unless it is ``left_local``."""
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
            if left_local(folder, rel) and not path.exists():
                continue
            return f"{rel} is missing"
        problem = _listed_file_problem(path, rel, want)
        if problem:
            return problem
    return None


def rewrite_listed_file(path: Path, rewrite) -> bool:
    """Run ``rewrite(path)`` (which changes the file in place) on a file a finished folder's
    manifest may list (the nearest ``manifest.json`` above it that names it), and keep that
    manifest true: its entry is updated where the file matched it before, so a whole folder
    stays whole; a file that did not match is rewritten and its folder left as damaged as it
    was. Returns whether a manifest entry was updated."""
    path = Path(path)
    owner, rel, files = None, None, None
    for folder in path.parents:
        manifest = folder / MANIFEST
        if manifest.is_file():
            try:
                listed = json.loads(manifest.read_text())["files"]
            except (OSError, ValueError, KeyError, TypeError):
                listed = None
            name = str(path.relative_to(folder))
            if isinstance(listed, dict) and name in listed:
                owner, rel, files = folder, name, listed
            break
    matched = files is not None and files[rel] == {"size": path.stat().st_size,
                                                   "sha256": _sha256(path)}
    rewrite(path)
    if not matched:
        return False
    files[rel] = {"size": path.stat().st_size, "sha256": _sha256(path)}
    write_json(owner / MANIFEST, {"files": files})
    return True


# --- atomic folders --------------------------------------------------------------------------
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


def link_agent(tmp: Path, final: Path, agent_folder: Path) -> None:
    # A relative link keeps the study folder movable; the path is in config.json anyway.
    try:
        os.symlink(os.path.relpath(agent_folder / "agent", final), tmp / "agent")
    except OSError:
        pass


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


def write_text(path: Path, text: str) -> None:
    atomic_write(path, [text])


# --- the folder as a whole -------------------------------------------------------------------
def prepare_out(out: Path) -> None:
    try:
        out.mkdir(parents=True, exist_ok=True)
        probe = out / f".probe-{os.getpid()}"
        probe.write_text("")
        probe.unlink()
    except OSError as exc:
        raise HarnessError(f"cannot write to output folder {out}: {exc.strerror or exc}") from exc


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
