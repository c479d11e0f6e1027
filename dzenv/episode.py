"""One episode, written once: reset from a layout, step, termination, truncation, counters.

Every player of DisasterZone calls these two compiled functions: the Gymnasium environment
(``dzenv.env``), the vector environment (``dzenv.vector``), the compiled tabular learner
(``agents.qtable_fast``) and the two-level agent. They work on plain arrays so that numba can
run millions of episodes inside one loop:

- ``world``: the environment's constants, a ``World`` built once by ``make_world(config)``;
- ``grid``: ``int8[n_rows, n_cols]``, the grid codes of ``dzenv.world`` (changed in place);
- ``ep``: ``int64[ep_length(n_rows, n_cols)]``, the episode's counters (``EP_SIZE`` of them,
  indexed by ``EP_ROW`` ... ``EP_LOST``), then from ``EP_DEADLINES`` one slot per cell
  (row-major): the step count at which the survivor there is lost, 0 where there is none or the
  world has no deadlines.

Survivor deadlines (``EnvConfig.deadline_min``/``deadline_max``): a survivor still on the grid
once ``steps`` reaches its deadline is lost: its cell empties, it leaves ``EP_LEFT`` (the
survivors still to rescue, which ends the episode at 0) and joins ``EP_LOST``, so the survivors
rescued are ``EP_START - EP_LEFT - EP_LOST`` (``rescued_of``) and a lost one stays in the
rescue rate's denominator. A step that enters the survivor's cell as its deadline comes still
rescues it.

The step limit is spelt one way: ``EnvConfig.max_steps`` is an integer or ``None`` (no
limit), and compiled code reads ``EnvConfig.step_limit`` (``World.step_limit``), the same
limit as an int that is ``dzenv.config.NO_STEP_LIMIT`` (0) where there is none.
"""

from __future__ import annotations

from collections import namedtuple

import numpy as np
from numba import njit

from dzenv.config import NO_STEP_LIMIT, EnvConfig
from dzenv.layout import parse_map
from dzenv.world import (
    SURVIVOR,
    count_survivors,
    direction_of,
    is_terminal,
    needs_draw,
    sample_layout,
    step_world,
)

# The episode's counters: agent cell, battery, steps taken, survivors left (on the grid) and
# at the start, survivors lost to their deadlines; then the deadlines, one slot per cell.
EP_ROW, EP_COL, EP_BATTERY, EP_STEPS, EP_LEFT, EP_START, EP_LOST = range(7)
EP_SIZE = 7
EP_DEADLINES = EP_SIZE


def ep_length(n_rows: int, n_cols: int) -> int:
    """The length of an episode's ``ep`` array on an ``n_rows x n_cols`` grid."""
    return EP_SIZE + n_rows * n_cols


# What the encoders and concepts read as the deadlines where survivors have none.
NO_DEADLINES = np.zeros(0, dtype=np.int64)


def deadlines_of(countdown, steps) -> np.ndarray:
    """Deadlines as step counts, ``ep[EP_DEADLINES:]``'s form (0: none), from countdowns (steps
    left, 0: none) seen after ``steps`` steps; ``steps`` broadcasts against ``countdown``."""
    count = np.asarray(countdown, dtype=np.int64)
    return np.where(count > 0, count + steps, 0)


def countdown_of(deadlines, steps: int, shape) -> np.ndarray:
    """The inverse of ``deadlines_of``: each cell's steps left before its survivor is lost
    (0: none), as an ``shape`` grid, after ``steps`` steps."""
    d = np.asarray(deadlines, dtype=np.int64).reshape(shape)
    return np.where(d > 0, np.maximum(d - steps, 0), 0)

# ``fixed_grid`` is the fixed layout's grid, or a blank one of the right shape when layouts are
# sampled (``use_fixed`` False). ``rewards`` is ``(move, obstacle, rescue)``.
World = namedtuple("World", "fixed_grid fixed_row fixed_col use_fixed n_obstacles n_survivors "
                            "n_chargers corner max_battery battery_cap thesis rewards "
                            "step_limit slip reward_flat_step deadline_min deadline_max")


def make_world(config: EnvConfig) -> World:
    """The compiled episode's constants for ``config``."""
    if config.layout is not None:
        grid, (row, col) = parse_map(config.layout)
    else:
        grid, row, col = np.zeros((config.n_rows, config.n_cols), np.int8), 0, 0
    return World(
        fixed_grid=np.ascontiguousarray(grid, dtype=np.int8), fixed_row=int(row),
        fixed_col=int(col), use_fixed=config.layout is not None,
        n_obstacles=int(config.n_obstacles), n_survivors=int(config.n_survivors),
        n_chargers=int(config.n_chargers), corner=bool(config.corner),
        max_battery=int(config.max_battery), battery_cap=int(config.battery_cap),
        thesis=bool(config.thesis), rewards=tuple(float(r) for r in config.rewards),
        step_limit=int(config.step_limit), slip=float(config.slip),
        reward_flat_step=float(config.reward_flat_step),
        deadline_min=int(config.deadline_min), deadline_max=int(config.deadline_max))


@njit(cache=True)
def start_episode(world, grid, ep, row, col):
    """Start an episode on the layout already in ``grid`` with the agent at (row, col)."""
    ep[EP_ROW], ep[EP_COL] = row, col
    ep[EP_BATTERY] = world.max_battery
    ep[EP_STEPS] = 0
    ep[EP_LEFT] = count_survivors(grid)
    ep[EP_START] = ep[EP_LEFT]
    ep[EP_LOST] = 0
    ep[EP_DEADLINES:] = 0


@njit(cache=True)
def draw_deadlines(world, rng, grid, ep):
    """Each survivor's deadline, uniform in ``deadline_min..deadline_max``, in row-major order
    (nothing is drawn without deadlines, so layouts' random streams stay what they were)."""
    if world.deadline_max <= 0:
        return
    n_cols = grid.shape[1]
    for i in range(grid.size):
        if grid[i // n_cols, i % n_cols] == SURVIVOR:
            ep[EP_DEADLINES + i] = rng.integers(world.deadline_min, world.deadline_max + 1)


@njit(cache=True, inline="always")
def rescued_of(ep):
    """Survivors rescued so far."""
    return ep[EP_START] - ep[EP_LEFT] - ep[EP_LOST]


@njit(cache=True)
def expire_survivors(grid, ep):
    """Remove the survivors whose deadline has come (``steps >= deadline``)."""
    n_cols = grid.shape[1]
    steps = ep[EP_STEPS]
    for i in range(grid.size):
        d = ep[EP_DEADLINES + i]
        if d > 0 and d <= steps:
            ep[EP_DEADLINES + i] = 0
            if grid[i // n_cols, i % n_cols] == SURVIVOR:
                grid[i // n_cols, i % n_cols] = 0
                ep[EP_LEFT] -= 1
                ep[EP_LOST] += 1


@njit(cache=True)
def reset_episode(world, rng, grid, ep):
    """A new episode: the fixed layout, or one drawn from ``rng`` (``sample_layout``)."""
    if world.use_fixed:
        grid[:, :] = world.fixed_grid
        start_episode(world, grid, ep, world.fixed_row, world.fixed_col)
    else:
        drawn, row, col = sample_layout(rng, grid.shape[0], grid.shape[1], world.n_obstacles,
                                        world.n_survivors, world.n_chargers, world.corner)
        grid[:, :] = drawn
        start_episode(world, grid, ep, row, col)
    draw_deadlines(world, rng, grid, ep)


@njit(cache=True, inline="always")
def truncated_at(world, steps):
    return world.step_limit != NO_STEP_LIMIT and steps >= world.step_limit


@njit(cache=True, inline="always")
def step_draw(world, rng):
    """The uniform number a step of ``world`` draws from ``rng`` (0.0, drawing nothing, where
    the moves are deterministic). Python callers draw it themselves (``needs_draw``): a
    generator costs about 30 us to pass into compiled code."""
    return rng.random() if needs_draw(world) else 0.0


@njit(cache=True, inline="always")
def step_episode(world, grid, ep, action, u):
    """One step of the chosen ``action``: ``(reward, terminated, truncated, hit, rescued)``.
    ``u`` is the step's uniform draw (``step_draw``), which the transition model
    (``dzenv.world.direction_of``) reads where the moves are left to chance."""
    direction = direction_of(world, action, u)
    row, col, battery, reward, hit, rescued = step_world(
        grid, ep[EP_ROW], ep[EP_COL], ep[EP_BATTERY], direction, world.max_battery,
        world.thesis, world.rewards)
    ep[EP_ROW], ep[EP_COL], ep[EP_BATTERY] = row, col, battery
    ep[EP_STEPS] += 1
    if rescued:
        ep[EP_LEFT] -= 1
        ep[EP_DEADLINES + row * grid.shape[1] + col] = 0
    if world.deadline_max > 0:
        expire_survivors(grid, ep)
    terminated = is_terminal(ep[EP_LEFT], battery)
    if battery <= 0 and ep[EP_LEFT] > 0 and world.step_limit != NO_STEP_LIMIT:
        # Flat with survivors left: the steps the episode would still have had, each at
        # ``reward_flat_step``.
        reward += world.reward_flat_step * max(world.step_limit - ep[EP_STEPS], 0)
    return reward, terminated, truncated_at(world, ep[EP_STEPS]), hit, rescued


# --- the Gymnasium environment's entry: one step called from Python ---------------------------
# numba unboxes a ``World`` (15 fields, an array and a tuple among them) in about 3 us a call,
# four times the step itself; the same constants packed in one float array cost well under
# 1 us. Python callers stepping one world at a time pack it once (``pack_world``).

def pack_world(world: World) -> np.ndarray:
    """The constants ``step_episode`` reads, as the float64 array ``step_packed`` takes."""
    return np.array([world.slip, world.max_battery, world.battery_cap, float(world.thesis),
                     *world.rewards, world.step_limit, world.reward_flat_step,
                     world.deadline_max])


@njit(cache=True)
def step_packed(packed, grid, ep, action, u):
    """``step_episode`` on the constants of ``pack_world`` (the fields it does not read are
    blanks)."""
    world = World(grid, 0, 0, False, 0, 0, 0, False, np.int64(packed[1]), np.int64(packed[2]),
                  packed[3] != 0.0, (packed[4], packed[5], packed[6]), np.int64(packed[7]),
                  packed[0], packed[8], 0, np.int64(packed[9]))
    return step_episode(world, grid, ep, action, u)


# --- a record of the steps a compiled loop plays, for tests that replay them elsewhere ---
# ``actions[t]`` taken, then ``rewards[t]``, ``counters[t]`` (``ep`` after the step) and
# ``flags[t]`` (terminated, truncated, hit, rescued); ``count[0]`` steps recorded so far. A
# loop records its first ``capacity`` steps; capacity 0 records nothing.
Trace = namedtuple("Trace", "actions rewards counters flags count")


def make_trace(capacity: int = 0) -> Trace:
    return Trace(np.zeros(capacity, np.int64), np.zeros(capacity), np.zeros(
        (capacity, EP_SIZE), np.int64), np.zeros((capacity, 4), np.bool_),
        np.zeros(1, np.int64))


@njit(cache=True)
def record_step(trace, ep, action, reward, terminated, truncated, hit, rescued):
    t = trace.count[0]
    if t >= trace.actions.size:
        return
    trace.actions[t], trace.rewards[t] = action, reward
    trace.counters[t, :] = ep[:EP_SIZE]
    trace.flags[t, 0], trace.flags[t, 1] = terminated, truncated
    trace.flags[t, 2], trace.flags[t, 3] = hit, rescued
    trace.count[0] = t + 1
