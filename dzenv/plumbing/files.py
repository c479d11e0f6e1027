"""Files, written one way: atomically (readers never see half a file), JSON, and pictures."""

from __future__ import annotations

import io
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


# A palette of this many colours holds every picture the project draws (rule diagrams, curves,
# heatmaps) without visible loss, at about a third of a full-colour PNG's bytes: results/ is
# committed, and its pictures were most of its size.
PNG_COLOURS = 256


def save_figure(fig, path: str | Path, **savefig_kwargs) -> Path:
    """A matplotlib figure to ``path``, atomically; the format from the suffix (PNG without
    one), a PNG as a ``PNG_COLOURS``-colour palette image."""
    path = Path(path)
    fmt = path.suffix.lstrip(".").lower() or "png"
    buffer = io.BytesIO()
    fig.savefig(buffer, format=fmt, **savefig_kwargs)
    with atomic_path(path) as tmp:
        if fmt == "png":
            _write_palette_png(buffer, tmp)
        else:
            tmp.write_bytes(buffer.getvalue())
    return path


def shrink_png(path: str | Path) -> tuple[int, int]:
    """Rewrite a PNG as ``save_figure`` writes one (for pictures drawn before it did);
    returns its bytes before and after. A palette PNG is left as it is."""
    from PIL import Image

    path = Path(path)
    data = io.BytesIO(path.read_bytes())
    before = len(data.getvalue())
    with Image.open(data) as image:
        if image.mode == "P":
            return before, before
    data.seek(0)
    with atomic_path(path) as tmp:
        _write_palette_png(data, tmp)
    return before, path.stat().st_size


def _write_palette_png(source, target: Path) -> None:
    from PIL import Image

    with Image.open(source) as image:
        # Pictures are drawn on white: the alpha channel carries nothing.
        image.convert("RGB").quantize(colors=PNG_COLOURS).save(target, format="png",
                                                                optimize=True)
