"""numba's on-disk cache, keyed on the whole source of the project.

numba keys a cached function on its own file's time stamp, yet the machine code it caches
includes every compiled function it calls, from other files too. Edit ``dzenv/world.py`` and
``agents/qtable_fast.py``'s cached loop still runs the old rules, silently; a process that
imported a module before the edit and compiles after it even stamps old code as new. So the
cache lives in a folder named by a hash of every ``.py`` file of the packages that hold
compiled code: any edit starts a fresh folder, and returning to a version finds its folder
again. Set ``NUMBA_CACHE_DIR`` yourself to take over. A process sets it for its children too
(with ``DZRULES_NUMBA_CACHE`` to tell its own setting from the user's), and each child that
imports ``dzenv`` keys it on the source it finds.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import sys
from pathlib import Path

PACKAGES = ("dzenv", "agents", "extractors", "benchmarks")
KEEP = 4  # source versions whose caches are kept (the newest by use)
_OURS = "DZRULES_NUMBA_CACHE"


def source_hash(root: Path) -> str:
    digest = hashlib.sha256()
    for package in PACKAGES:
        for path in sorted((root / package).rglob("*.py")):
            digest.update(str(path.relative_to(root)).encode())
            digest.update(path.read_bytes())
    return digest.hexdigest()[:16]


def cache_base() -> Path:
    home = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(home) / "dzrules" / "numba"


def use_source_keyed_cache() -> Path | None:
    """Point numba's cache at this source version's folder (unless ``NUMBA_CACHE_DIR`` is set)
    and prune the folders of versions not used lately. Returns the folder, or None."""
    current = os.environ.get("NUMBA_CACHE_DIR")
    if current and current != os.environ.get(_OURS):
        return None
    root = Path(__file__).resolve().parents[2]
    folder = cache_base() / source_hash(root)
    try:
        folder.mkdir(parents=True, exist_ok=True)
        os.utime(folder)  # "used now", for pruning
        others = sorted((p for p in folder.parent.iterdir() if p.is_dir() and p != folder),
                        key=lambda p: p.stat().st_mtime, reverse=True)
        for old in others[KEEP - 1:]:
            shutil.rmtree(old, ignore_errors=True)
    except OSError:
        return None  # an unwritable home: numba's own default (beside the sources) stays
    os.environ["NUMBA_CACHE_DIR"] = os.environ[_OURS] = str(folder)
    if "numba" in sys.modules:  # imported before dzenv: make it read the variable again
        from numba.core import config

        config.reload_config()
    return folder


# On import (``dzenv/__init__`` imports this module first of all).
FOLDER = use_source_keyed_cache()
