"""The DisasterZone rules, written once.

Every function here is compiled with numba and works on plain arrays and integers, so the
Gymnasium environment (one step at a time) and the fast tabular learner (millions of steps
inside one compiled loop) share the very same code. With ``NUMBA_DISABLE_JIT=1`` they run as
ordinary Python.

Grid codes follow the thesis: 0 empty, 1 obstacle, 2 survivor, 3 charger. The agent is not
stored in the grid; its position travels beside it.
"""

from __future__ import annotations

import numpy as np
from numba import njit

EMPTY, OBSTACLE, SURVIVOR, CHARGER = 0, 1, 2, 3
CELL_SYMBOLS = (".", "X", "S", "C")
UP, DOWN, LEFT, RIGHT = 0, 1, 2, 3
ACTION_NAMES = ("Up", "Down", "Left", "Right")
RULE_SETS = ("v1", "thesis")

# The thesis's reward constants: the defaults of ``EnvConfig.reward_*``. Every rule function
# takes the constants in force as ``rewards = (move, obstacle, rescue)``.
REWARD_MOVE = -2.0
REWARD_OBSTACLE = -3.0
REWARD_RESCUE = 4.0
DEFAULT_REWARDS = (REWARD_MOVE, REWARD_OBSTACLE, REWARD_RESCUE)
CHARGE = 3
START_MODES = ("random", "corner")

_DROW = np.array([-1, 1, 0, 0], dtype=np.int64)
_DCOL = np.array([0, 0, -1, 1], dtype=np.int64)
# The two directions at right angles to each action (Up/Down <-> Left/Right).
_PERPENDICULAR = np.array([[LEFT, RIGHT], [LEFT, RIGHT], [UP, DOWN], [UP, DOWN]],
                          dtype=np.int64)
# The most outcomes one move can have: the chosen direction and, under slip, the two at right
# angles to it.
MAX_OUTCOMES = 3


# --- the transition model: where a chosen action actually moves ----------------------------
# Everything a step leaves to chance lives here, read from the episode's constants ``world``
# (``dzenv.episode.World``). Players draw through it (``needs_draw``, ``direction_of``);
# planners and the validator read its distribution (``move_outcomes``). A new dynamics variant
# is one change here plus its ``EnvConfig`` and ``World`` fields.

@njit(cache=True)
def move_outcomes(world, action, dirs, probs):
    """The directions the agent may move when it chooses ``action``, with their probabilities,
    written into ``dirs``/``probs`` (length ``MAX_OUTCOMES``); returns how many there are.
    Slip (``world.slip`` = p, FrozenLake's slippery ice): the move goes to one of the two
    perpendicular directions instead with probability p, p/2 each; a slipped move into an
    obstacle or the border is a bump like any other."""
    if world.slip <= 0.0:
        dirs[0], probs[0] = action, 1.0
        return 1
    dirs[0], probs[0] = action, 1.0 - world.slip
    dirs[1], probs[1] = _PERPENDICULAR[action, 0], world.slip / 2.0
    dirs[2], probs[2] = _PERPENDICULAR[action, 1], world.slip / 2.0
    return 3


@njit(cache=True, inline="always")
def needs_draw(world):
    """Whether a step draws a uniform number. Deterministic moves draw nothing, so the random
    streams of layouts and exploration stay what they are without the variant."""
    return world.slip > 0.0


@njit(cache=True, inline="always")
def direction_of(world, action, u):
    """The direction a chosen ``action`` moves, given the step's uniform draw ``u`` in [0, 1)
    (ignored without a draw): the inverse of ``move_outcomes``'s distribution."""
    if world.slip <= 0.0 or u >= world.slip:
        return action
    return _PERPENDICULAR[action, 0] if u < world.slip / 2.0 else _PERPENDICULAR[action, 1]


@njit(cache=True)
def step_world(grid, row, col, battery, action, max_battery, thesis, rewards):
    """Apply one action in place on ``grid``.

    Returns ``(row, col, battery, reward, hit_obstacle, rescued)``. ``thesis`` selects the
    listing's behaviour: the agent walks onto obstacles and charging has no cap. ``rewards``
    is ``(move, obstacle, rescue)``, the base reward of each kind of move.
    """
    n_rows, n_cols = grid.shape
    trow = row + _DROW[action]
    tcol = col + _DCOL[action]
    if trow < 0 or trow >= n_rows or tcol < 0 or tcol >= n_cols:
        # Bumping the border means entering one's own cell.
        trow, tcol = row, col
    cell = grid[trow, tcol]
    hit = False
    rescued = False
    if cell == OBSTACLE:
        reward = rewards[1]
        hit = True
        if not thesis:
            trow, tcol = row, col
    elif cell == SURVIVOR:
        reward = rewards[2]
        grid[trow, tcol] = EMPTY
        rescued = True
    else:
        reward = rewards[0]
    if grid[trow, tcol] == CHARGER:
        battery = battery + CHARGE
        if not thesis and battery > max_battery:
            battery = max_battery
    else:
        battery = battery - 1
    reward -= max_battery - battery
    return trow, tcol, battery, reward, hit, rescued


@njit(cache=True, inline="always")
def is_terminal(survivors_left, battery):
    return survivors_left == 0 or battery <= 0


@njit(cache=True)
def sample_layout(rng, n_rows, n_cols, n_obstacles, n_survivors, n_chargers, corner=False):
    """Distinct uniformly drawn cells for every element, then the agent on an empty one.

    A partial Fisher-Yates shuffle: the first cells drawn become obstacles, then survivors,
    then chargers, then the agent's start. ``corner=True`` keeps the top-left cell (0, 0) for
    the agent and draws the elements from the other cells (the start inferred for the thesis,
    whose ``reset`` is not printed). Returns ``(grid, row, col)``.
    """
    n_cells = n_rows * n_cols
    cells = np.arange(n_cells)
    n_draw = n_obstacles + n_survivors + n_chargers + 1
    if corner:
        # Cell 0 goes last, out of the draw; the elements come from cells 1..n-1.
        cells[0], cells[n_cells - 1] = cells[n_cells - 1], cells[0]
        n_draw -= 1
        for i in range(n_draw):
            j = rng.integers(i, n_cells - 1)
            cells[i], cells[j] = cells[j], cells[i]
        cells[n_draw], cells[n_cells - 1] = cells[n_cells - 1], cells[n_draw]
    else:
        for i in range(n_draw):
            j = rng.integers(i, n_cells)
            cells[i], cells[j] = cells[j], cells[i]
    grid = np.zeros((n_rows, n_cols), dtype=np.int8)
    k = 0
    for code, count in ((OBSTACLE, n_obstacles), (SURVIVOR, n_survivors), (CHARGER, n_chargers)):
        for _ in range(count):
            grid[cells[k] // n_cols, cells[k] % n_cols] = code
            k += 1
    return grid, cells[k] // n_cols, cells[k] % n_cols


@njit(cache=True)
def count_survivors(grid):
    n = 0
    for v in grid.ravel():
        if v == SURVIVOR:
            n += 1
    return n
