"""numba's cache folder follows the whole source (dzenv.plumbing.jit_cache)."""

import os
import subprocess
import sys
from pathlib import Path

from dzenv.plumbing import jit_cache


def _tree(root: Path, text: str) -> Path:
    for package in jit_cache.PACKAGES:
        (root / package).mkdir(parents=True, exist_ok=True)
        (root / package / "mod.py").write_text(f"# {package}\n")
    (root / "dzenv" / "world.py").write_text(text)
    return root


def test_any_edit_in_any_package_names_a_new_folder(tmp_path):
    a = jit_cache.source_hash(_tree(tmp_path / "a", "RULES = 1\n"))
    b = jit_cache.source_hash(_tree(tmp_path / "b", "RULES = 2\n"))
    assert a != b and a == jit_cache.source_hash(_tree(tmp_path / "c", "RULES = 1\n"))
    (tmp_path / "c" / "agents" / "mod.py").write_text("# changed\n")
    assert jit_cache.source_hash(tmp_path / "c") != a


def test_numba_caches_in_the_source_versions_folder_unless_told_otherwise(tmp_path):
    code = ("import os, dzenv, numba.core.config as c; "
            "print(os.environ.get('NUMBA_CACHE_DIR')); print(c.CACHE_DIR)")
    env = {k: v for k, v in os.environ.items()
           if k not in ("NUMBA_CACHE_DIR", "DZRULES_NUMBA_CACHE")}
    env["XDG_CACHE_HOME"] = str(tmp_path / "cache")
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True,
                         text=True, check=True).stdout.split()
    root = Path(jit_cache.__file__).resolve().parents[2]
    want = str(tmp_path / "cache" / "dzrules" / "numba" / jit_cache.source_hash(root))
    assert out == [want, want]
    env["NUMBA_CACHE_DIR"] = str(tmp_path / "mine")  # the user's own setting wins
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True,
                         text=True, check=True).stdout.split()
    assert out == [str(tmp_path / "mine")] * 2
