"""An RGB picture of the grid, numpy only: no window, no extra dependency."""

from __future__ import annotations

import numpy as np

CELL = 24
# empty, obstacle, survivor, charger: light grey, near-black, red, gold. The agent is blue.
_COLOURS = np.array([[235, 235, 235], [40, 40, 40], [220, 40, 40], [240, 190, 20]], np.uint8)
_AGENT = np.array([30, 90, 230], np.uint8)


def render_rgb(grid: np.ndarray, agent_pos, battery: int, max_battery: int) -> np.ndarray:
    n_rows, n_cols = grid.shape
    img = np.full(((n_rows + 1) * CELL, n_cols * CELL, 3), 255, np.uint8)
    for r in range(n_rows):
        for c in range(n_cols):
            y, x = r * CELL, c * CELL
            img[y + 1 : y + CELL - 1, x + 1 : x + CELL - 1] = _COLOURS[grid[r, c]]
    r, c = agent_pos
    m = CELL // 4
    img[r * CELL + m : (r + 1) * CELL - m, c * CELL + m : (c + 1) * CELL - m] = _AGENT
    # Battery bar under the grid: green share of the full width.
    frac = min(max(battery / max_battery, 0.0), 1.0)
    y = n_rows * CELL
    img[y + 6 : y + CELL - 6, : int(frac * n_cols * CELL)] = (60, 180, 75)
    return img
