"""Packing a DisasterZone state into one int64, and back.

Mixed radix: 2 bits per grid cell (row-major, cell 0 lowest), then the agent's cell index, then
the battery. ``n_battery`` is the number of battery values kept in the key; 1 drops the battery
(the thesis's key).
"""

from __future__ import annotations

import numpy as np
from numba import njit

_INT64_MAX = 2**63 - 1


def key_space_size(n_rows: int, n_cols: int, n_battery: int) -> int:
    """How many distinct keys there are; a ``ValueError`` if they do not fit in an int64."""
    n_cells = n_rows * n_cols
    size = 4**n_cells * n_cells * n_battery
    if size > _INT64_MAX:
        raise ValueError(
            f"a {n_rows}x{n_cols} grid with {n_battery} battery values has {size} states, more "
            "than an int64 state key holds; tabular keys support grids of up to 25 cells"
        )
    return size


@njit(cache=True)
def pack_key(grid, row, col, battery, n_battery):
    n_rows, n_cols = grid.shape
    g = 0
    flat = grid.ravel()
    for i in range(flat.size - 1, -1, -1):
        # Widen before adding: as plain Python (``py_func``), NumPy 2 would keep int8 and overflow.
        g = g * 4 + np.int64(flat[i])
    b = 0 if n_battery == 1 else battery
    return (g * (n_rows * n_cols) + row * n_cols + col) * n_battery + b


@njit(cache=True)
def pack_keys(grids, rows, cols, batteries, n_battery):
    """Batch ``pack_key``: ``int64[N]`` (a battery below 0, unknown, packs as 0; with
    ``n_battery=1`` the battery is dropped anyway)."""
    out = np.empty(rows.size, dtype=np.int64)
    for i in range(rows.size):
        out[i] = pack_key(grids[i], rows[i], cols[i], max(batteries[i], 0), n_battery)
    return out


@njit(cache=True)
def unpack_key(key, n_rows, n_cols, n_battery):
    """Returns ``(grid, row, col, battery)``; the battery is -1 when the key does not hold it."""
    n_cells = n_rows * n_cols
    battery = key % n_battery if n_battery > 1 else -1
    key //= n_battery
    pos = key % n_cells
    g = key // n_cells
    grid = np.empty((n_rows, n_cols), dtype=np.int8)
    flat = grid.ravel()
    for i in range(n_cells):
        flat[i] = g % 4
        g //= 4
    return grid, pos // n_cols, pos % n_cols, battery


@njit(cache=True)
def unpack_keys(keys, n_rows, n_cols, n_battery):
    """Batch ``unpack_key``: ``(grids[N,H,W], rows[N], cols[N], batteries[N])``."""
    n = keys.size
    grids = np.empty((n, n_rows, n_cols), dtype=np.int8)
    rows = np.empty(n, dtype=np.int64)
    cols = np.empty(n, dtype=np.int64)
    batteries = np.empty(n, dtype=np.int64)
    for i in range(n):
        g, r, c, b = unpack_key(keys[i], n_rows, n_cols, n_battery)
        grids[i] = g
        rows[i] = r
        cols[i] = c
        batteries[i] = b
    return grids, rows, cols, batteries
