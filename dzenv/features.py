"""Named discrete features of a state, the vocabulary that rules are written in.

``up``/``down``/``left``/``right``: what lies in that neighbouring cell (``wall`` off the grid);
``here``: the cell under the agent; ``survivor``/``charger``: the direction of the nearest one
(Manhattan distance, ties to the first in row-major order; the longer axis names the direction,
vertical on a tie); ``battery``: a level by fraction of ``max_battery``;
``survivor_path``/``charger_path``: the first move of a shortest path around obstacles to the
nearest survivor / charger it can reach (breadth-first, neighbours tried Up, Down, Left, Right,
so among equally short paths the first found wins; ``none`` when none can be reached, ``here``
when the agent stands on one).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from dzenv.world import CHARGER, OBSTACLE, SURVIVOR

CELL_LABELS = ("empty", "obstacle", "survivor", "charger", "wall")
DIRECTION_LABELS = ("none", "here", "up", "down", "left", "right")
BATTERY_LABELS = ("critical", "low", "medium", "high")


@dataclass(frozen=True)
class Feature:
    name: str
    values: tuple[str, ...]
    # Computed by a search around obstacles (a planner), not read off the agent's surroundings:
    # a rule or key that follows it copies that search.
    planned: bool = False
    # Values in increasing order (a count, a level): a tree splits it at a threshold, "at
    # least this value", which one-hot columns would spell out one value at a time.
    ordinal: bool = False


FEATURES = (
    Feature("up", CELL_LABELS),
    Feature("down", CELL_LABELS),
    Feature("left", CELL_LABELS),
    Feature("right", CELL_LABELS),
    Feature("here", CELL_LABELS[:4]),
    Feature("survivor", DIRECTION_LABELS),
    Feature("charger", DIRECTION_LABELS),
    Feature("battery", BATTERY_LABELS),
    Feature("survivor_path", DIRECTION_LABELS, planned=True),
    Feature("charger_path", DIRECTION_LABELS, planned=True),
)
FEATURE_NAMES = tuple(f.name for f in FEATURES)
N_FEATURES = len(FEATURES)
WALL = 4


@njit(cache=True)
def _neighbour(grid, row, col):
    n_rows, n_cols = grid.shape
    if 0 <= row < n_rows and 0 <= col < n_cols:
        return grid[row, col]
    return WALL


@njit(cache=True)
def _direction(grid, row, col, code):
    n_rows, n_cols = grid.shape
    best = -1
    bdr = 0
    bdc = 0
    for r in range(n_rows):
        for c in range(n_cols):
            if grid[r, c] == code:
                d = abs(r - row) + abs(c - col)
                if best < 0 or d < best:
                    best, bdr, bdc = d, r - row, c - col
    if best < 0:
        return 0
    if best == 0:
        return 1
    if abs(bdr) >= abs(bdc):
        return 2 if bdr < 0 else 3
    return 4 if bdc < 0 else 5


@njit(cache=True)
def _path_direction(grid, row, col, code):
    """First move (a ``DIRECTION_LABELS`` index) of a shortest obstacle-free path to a ``code``
    cell, breadth-first from the agent's cell."""
    n_rows, n_cols = grid.shape
    if grid[row, col] == code:
        return 1
    n = n_rows * n_cols
    first = np.full(n, -1, dtype=np.int64)
    queue = np.empty(n, dtype=np.int64)
    start = row * n_cols + col
    first[start] = 4  # any value >= 0 marks it visited
    queue[0] = start
    head, tail = 0, 1
    while head < tail:
        cell = queue[head]
        head += 1
        r, c = cell // n_cols, cell % n_cols
        for a in range(4):
            r2 = r + (-1 if a == 0 else (1 if a == 1 else 0))
            c2 = c + (-1 if a == 2 else (1 if a == 3 else 0))
            if r2 < 0 or r2 >= n_rows or c2 < 0 or c2 >= n_cols:
                continue
            nxt = r2 * n_cols + c2
            if first[nxt] >= 0 or grid[r2, c2] == OBSTACLE:
                continue
            move = a if cell == start else first[cell]
            if grid[r2, c2] == code:
                return 2 + move
            first[nxt] = move
            queue[tail] = nxt
            tail += 1
    return 0


@njit(cache=True)
def battery_level(battery, max_battery):
    if 4 * battery <= max_battery:
        return 0
    if 2 * battery <= max_battery:
        return 1
    if 4 * battery <= 3 * max_battery:
        return 2
    return 3


@njit(cache=True)
def symbolic_features(grid, row, col, battery, max_battery):
    out = np.empty(N_FEATURES, dtype=np.int64)
    out[0] = _neighbour(grid, row - 1, col)
    out[1] = _neighbour(grid, row + 1, col)
    out[2] = _neighbour(grid, row, col - 1)
    out[3] = _neighbour(grid, row, col + 1)
    out[4] = grid[row, col]
    out[5] = _direction(grid, row, col, SURVIVOR)
    out[6] = _direction(grid, row, col, CHARGER)
    out[7] = battery_level(battery, max_battery)
    out[8] = _path_direction(grid, row, col, SURVIVOR)
    out[9] = _path_direction(grid, row, col, CHARGER)
    return out


@njit(cache=True)
def symbolic_features_batch(grids, rows, cols, batteries, max_battery):
    """Features for many states at once: ``grids[N,H,W]`` etc. to ``int64[N, N_FEATURES]``."""
    n = grids.shape[0]
    out = np.empty((n, N_FEATURES), dtype=np.int64)
    for i in range(n):
        out[i] = symbolic_features(grids[i], rows[i], cols[i], batteries[i], max_battery)
    return out


FEATURE_SIZES = np.array([len(f.values) for f in FEATURES], dtype=np.int64)
_RADIX = np.concatenate([[1], np.cumprod(FEATURE_SIZES)[:-1]])


def feature_radix(names=None, vocabulary=FEATURES) -> np.ndarray:
    """Mixed-radix weights of the code over the features ``names`` (all when None), in
    ``vocabulary`` order (``dzenv.concepts.KEY_VOCABULARY`` for keys with concepts); a feature
    left out weighs 0, so states that differ only there share a code. A ``ValueError`` names
    an unknown or repeated feature."""
    sizes = np.array([len(f.values) for f in vocabulary], dtype=np.int64)
    allowed = [f.name for f in vocabulary]
    names = allowed if names is None else list(names)
    if not names:
        raise ValueError("key features must not be empty")
    unknown = [n for n in names if n not in allowed]
    repeated = [n for n in names if names.count(n) > 1]
    if unknown or repeated:
        raise ValueError(f"key features must be distinct names among {', '.join(allowed)}"
                         f"; got {(unknown or repeated)[0]!r}")
    keep = np.array([f.name in names for f in vocabulary])
    radix = np.concatenate([[1], np.cumprod(np.where(keep, sizes, 1))[:-1]])
    return np.where(keep, radix, 0).astype(np.int64)


def code_space(radix: np.ndarray, vocabulary=FEATURES) -> int:
    """How many codes a ``feature_radix`` over ``vocabulary`` spans."""
    sizes = np.array([len(f.values) for f in vocabulary], dtype=np.int64)
    return int(np.prod(np.where(np.asarray(radix) > 0, sizes, 1)))


@njit(cache=True)
def feature_code(features, radix=_RADIX):
    """``feature_codes`` of one feature vector, for compiled loops (the feature-keyed Q-table)."""
    code = 0
    for i in range(features.size):
        code += features[i] * radix[i]
    return code


def feature_codes(features: np.ndarray, radix: np.ndarray | None = None) -> np.ndarray:
    """One integer per feature row (mixed radix; over a subset of the features with a
    ``feature_radix``): millions of states share a few thousand rows, so whatever depends on
    the features alone can be computed once per distinct code."""
    return (np.asarray(features, dtype=np.int64) * (_RADIX if radix is None else radix)).sum(
        axis=1)


def decode_codes(codes: np.ndarray) -> np.ndarray:
    """The inverse of ``feature_codes``: ``int64[N, N_FEATURES]``."""
    return (np.asarray(codes, dtype=np.int64)[:, None] // _RADIX) % FEATURE_SIZES


def describe(features: np.ndarray) -> dict[str, str]:
    """``{"up": "obstacle", ...}`` for one feature vector."""
    return {f.name: f.values[int(v)] for f, v in zip(FEATURES, features, strict=True)}
