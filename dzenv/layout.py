"""Map strings in the thesis's symbols: ``.`` empty, ``X`` obstacle, ``S`` survivor, ``C`` charger,
``A`` the agent's start (on an empty cell). One line per row, cells separated by single spaces."""

from __future__ import annotations

import numpy as np

from dzenv.world import CELL_SYMBOLS

_CODES = {s: i for i, s in enumerate(CELL_SYMBOLS)}


def parse_map(text: str) -> tuple[np.ndarray, tuple[int, int]]:
    """Parse a map string into ``(grid, (row, col))``; a ``ValueError`` names what is wrong."""
    if not isinstance(text, str):
        raise ValueError(f"layout must be a map string, got {type(text).__name__}")
    lines = [line.strip() for line in text.strip().splitlines()]
    if not lines or not lines[0]:
        raise ValueError("layout is empty: give one line per row, e.g. 'A S\\n. C'")
    rows: list[list[int]] = []
    agent: list[tuple[int, int]] = []
    width = None
    for r, line in enumerate(lines):
        cells = line.split(" ")
        if width is None:
            width = len(cells)
        elif len(cells) != width:
            raise ValueError(
                f"layout row {r + 1} has {len(cells)} cells, row 1 has {width}: rows must be equal"
            )
        row = []
        for c, sym in enumerate(cells):
            if sym == "A":
                agent.append((r, c))
                row.append(0)
            elif sym in _CODES:
                row.append(_CODES[sym])
            else:
                raise ValueError(
                    f"layout row {r + 1} column {c + 1}: unknown symbol {sym!r}; "
                    "allowed: . X S C A (single spaces between cells)"
                )
        rows.append(row)
    if len(agent) != 1:
        raise ValueError(f"layout must hold exactly one agent 'A', found {len(agent)}")
    return np.array(rows, dtype=np.int8), agent[0]


def format_grid(grid: np.ndarray, agent_pos: tuple[int, int] | None) -> str:
    """The inverse of ``parse_map``: rows of symbols, ``A`` drawn over whatever lies beneath."""
    out = []
    for r, row in enumerate(np.asarray(grid)):
        syms = [CELL_SYMBOLS[int(v)] for v in row]
        if agent_pos is not None and r == agent_pos[0]:
            syms[agent_pos[1]] = "A"
        out.append(" ".join(syms))
    return "\n".join(out)
