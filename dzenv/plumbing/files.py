"""Files, written one way: atomically (readers never see half a file), and JSON."""

from __future__ import annotations

import json
import os
import uuid
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from pathlib import Path


@contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """The one way this project writes a file: the block writes a temporary sibling (unique
    per process and call, so concurrent writers never share one), which replaces ``path`` when
    the block succeeds and is removed when it fails. Readers never see half a file, and a
    failure leaves the old file in place."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.{uuid.uuid4().hex[:8]}.tmp")
    try:
        yield tmp
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def atomic_write(path: str | Path, chunks: Iterable[str]) -> Path:
    """Text chunks to ``path`` through ``atomic_path``."""
    with atomic_path(path) as tmp, open(tmp, "w", encoding="utf-8", newline="\n") as fh:
        for chunk in chunks:
            fh.write(chunk)
    return Path(path)


def read_json(path: str | Path):
    """The JSON in ``path``, or None if it is missing or not valid JSON (never a traceback)."""
    try:
        return json.loads(Path(path).read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        return None


def write_json(path: str | Path, obj) -> Path:
    """``obj`` as indented, key-sorted JSON (numpy values as plain numbers), atomically."""
    return atomic_write(path, [json.dumps(obj, indent=2, sort_keys=True, default=_jsonable)
                               + "\n"])


def _jsonable(value):
    if hasattr(value, "item"):  # numpy scalars
        return value.item()
    if hasattr(value, "tolist"):
        return value.tolist()
    return str(value)
