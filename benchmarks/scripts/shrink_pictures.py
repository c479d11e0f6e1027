"""Rewrite the PNGs under some folders as the project now writes every picture: a palette image
of ``dzenv.plumbing.files.PNG_COLOURS`` colours (``save_figure``), about a third of the bytes of
the full-colour PNGs drawn before; prints the bytes before and after.

    python -m benchmarks.scripts.shrink_pictures results docs

Palette PNGs are left as they are, so a second run changes nothing. A picture in a finished
study cell is listed in the cell's manifest: its entry is updated with it (where the picture
matched it before), so the cell stays finished.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from benchmarks.folder import rewrite_listed_file
from dzenv.plumbing.files import shrink_png


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("folders", nargs="+", type=Path, help="folders searched for *.png")
    args = parser.parse_args(argv)
    for folder in args.folders:
        if not folder.is_dir():
            print(f"error: {folder} is not a folder", file=sys.stderr)
            return 2
    total_before = total_after = files = 0
    for folder in args.folders:
        before = after = 0
        for path in sorted(folder.rglob("*.png")):
            b = path.stat().st_size
            rewrite_listed_file(path, shrink_png)
            before, after, files = before + b, after + path.stat().st_size, files + 1
        print(f"{folder}: {before:,} -> {after:,} bytes")
        total_before, total_after = total_before + before, total_after + after
    print(f"{files} PNGs: {total_before:,} -> {total_after:,} bytes")
    return 0


if __name__ == "__main__":
    sys.exit(main())
