"""Concepts: features beyond the rules' vocabulary (``dzenv.features``) that a tabular key may
use where the battery binds (the battery-bound 8x8 of ``dzenv.worlds``).

Each is marked *planned* (computed by a search around obstacles, so a policy keyed on it
copies that search) or *perceived* (read off the agent's cell, its neighbours or its own
gauges):

- ``affordable_path`` (planned): the first move of a shortest path to the nearest survivor
  (breadth-first order, as ``survivor_path``) that the battery affords: the path to it plus,
  from it, either the path to its nearest charger or the nearest-neighbour chain through every
  other survivor reachable from it (then no charge is needed). ``none`` when no survivor is
  affordable: the agent must charge first, or cannot finish.
- ``spare`` (planned): the battery left over after that survivor and what must follow it (the
  charger or the chain), as a level: ``none`` (no survivor affordable), ``0``, ``1-2``,
  ``3-5``, ``6+``. Under slip a move may go astray, and a plan with nothing spare runs flat.
- ``safe_path`` (planned): as ``affordable_path``, with a reserve: the battery must cover the
  plan and a fifth of its length again. Under slip 0.1 a move goes astray one time in ten and
  costs about two steps to undo, a fifth of a step per planned step on average; the nearest
  survivor affordable without that reserve is one a slipping agent often runs flat on.
- ``reserve`` (planned): whether the plan of ``affordable_path`` leaves the reserve that
  ``safe_path`` asks for (``no`` also where no survivor is affordable): one bit where
  ``safe_path`` is a whole direction, so a table keyed on it grows twofold, not sixfold.
- ``urgent_path`` (planned), where survivors have deadlines: the first move toward the
  survivor with the least time to spare (its steps left before it is lost, less the path to
  it) among those the agent can still reach in time and the battery affords; ``none`` when
  none has a deadline it can make. Every survivor-seeking concept skips survivors the agent
  cannot reach before their deadline.
- ``timely_path`` (planned), where survivors have deadlines: among the survivors that
  ``affordable_path`` could choose (affordable, and reachable before their deadline), the one
  after which a nearest-first walk (ignoring the battery) still makes the most survivors before
  their deadlines, the nearer on a tie; ``affordable_path`` itself without deadlines.
- ``full`` (perceived): the battery is at ``max_battery``.
- ``bump`` (perceived): the first direction (Up, Down, Left, Right) whose neighbour is the
  border or an obstacle, ``none`` if every neighbour is open; moving there stays put, which on
  a charger is how the agent charges.
- ``time_left`` (perceived): the steps left before the step limit as a fraction of it, in the
  battery's four levels (``high`` without a limit); where the limit binds (the city), charging
  late is wasted time.

``key_vector`` returns ``dzenv.features.symbolic_features`` followed by these, the vector a
feature-keyed Q-table codes (``agents.qtable``'s ``key_features`` names any of them).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from dzenv.features import (
    BATTERY_LABELS,
    DIRECTION_LABELS,
    FEATURES,
    N_FEATURES,
    Feature,
    battery_level,
    symbolic_features,
)
from dzenv.paths import FAR, breadth_first
from dzenv.world import CHARGER, OBSTACLE, SURVIVOR

CONCEPTS = (
    Feature("affordable_path", DIRECTION_LABELS, planned=True),
    Feature("spare", ("none", "0", "1-2", "3-5", "6+"), planned=True),
    Feature("full", ("no", "yes")),
    Feature("bump", ("none", "up", "down", "left", "right")),
    Feature("time_left", BATTERY_LABELS),
    Feature("safe_path", DIRECTION_LABELS, planned=True),
    Feature("urgent_path", DIRECTION_LABELS, planned=True),
    Feature("reserve", ("no", "yes"), planned=True),
    Feature("timely_path", DIRECTION_LABELS, planned=True),
)
N_CONCEPTS = len(CONCEPTS)
# What a feature-keyed table may key on: the rules' vocabulary, then the concepts.
KEY_VOCABULARY = FEATURES + CONCEPTS
KEY_NAMES = tuple(f.name for f in KEY_VOCABULARY)


@njit(cache=True)
def _pair_row(grid, survivors, k, i, pair, done, scratch):
    """Fill ``pair[i]`` (path lengths from survivor ``i`` to every survivor) once, on demand."""
    if done[i]:
        return
    dist, first, queue, sources = scratch
    sources[0] = survivors[i]
    breadth_first(grid, sources, 1, dist, first, queue)
    for j in range(k):
        pair[i, j] = dist[survivors[j]]
    done[i] = True


@njit(cache=True)
def _chain_length(grid, survivors, k, start, cap, pair, done, used, scratch):
    """The nearest-neighbour chain from survivor ``start`` through every survivor reachable
    from it (ties to the first in row-major order), or any length >= ``cap`` once it is
    certain to reach ``cap``: past that the caller has no use for the exact figure."""
    used[:] = False
    used[start] = True
    cur, total = start, 0
    while total < cap:
        _pair_row(grid, survivors, k, cur, pair, done, scratch)
        best, nxt = FAR, -1
        for j in range(k):
            if not used[j] and pair[cur, j] < best:
                best, nxt = pair[cur, j], j
        if nxt < 0:
            return total
        used[nxt] = True
        total += best
        cur = nxt
    return total


@njit(cache=True)
def _made_after(grid, survivors, k, start, t, deadlines, pair, done, seen, scratch):
    """Survivors a nearest-first walk makes in time after rescuing survivor ``start`` at step
    ``t`` (it included), moving on to the nearest one it can still reach before its deadline."""
    seen[:] = False
    seen[start] = True
    cur, made = start, 1
    while True:
        _pair_row(grid, survivors, k, cur, pair, done, scratch)
        best, nxt = FAR, -1
        for j in range(k):
            d = pair[cur, j]
            if seen[j] or d >= FAR or d >= best:
                continue
            due = deadlines[survivors[j]]
            if due == 0 or t + d <= due:
                best, nxt = d, j
        if nxt < 0:
            return made
        seen[nxt] = True
        t += best
        made += 1
        cur = nxt


@njit(cache=True)
def concept_features(grid, row, col, battery, max_battery, steps, step_limit, deadlines):
    """``int64[N_CONCEPTS]``, in ``CONCEPTS`` order (the values' indices), for a state after
    ``steps`` steps of an episode limited to ``step_limit`` (0: no limit); ``deadlines``: the
    cells' deadlines as step counts (0: none; ``dzenv.episode.NO_DEADLINES`` where the world
    has none), as ``dzenv.episode`` keeps them. The survivors' chains are searched only as far
    as the answer needs (a few breadth-first searches)."""
    n_rows, n_cols = grid.shape
    n = n_rows * n_cols
    out = np.zeros(N_CONCEPTS, dtype=np.int64)
    out[4] = 3 if step_limit <= 0 else battery_level(max(step_limit - steps, 0), step_limit)
    out[2] = 1 if battery >= max_battery else 0
    for a in range(4):
        r2 = row + (-1 if a == 0 else (1 if a == 1 else 0))
        c2 = col + (-1 if a == 2 else (1 if a == 3 else 0))
        if r2 < 0 or r2 >= n_rows or c2 < 0 or c2 >= n_cols or grid[r2, c2] == OBSTACLE:
            out[3] = 1 + a
            break
    dist = np.empty(n, dtype=np.int64)
    first = np.empty(n, dtype=np.int64)
    queue = np.empty(n, dtype=np.int64)
    sources = np.empty(n, dtype=np.int64)
    survivors = np.empty(n, dtype=np.int64)
    k, m = 0, 0
    for i in range(n):
        v = grid[i // n_cols, i % n_cols]
        if v == SURVIVOR:
            survivors[k] = i
            k += 1
        elif v == CHARGER:
            sources[m] = i
            m += 1
    if k == 0:
        return out
    # The agent's search is kept in dist/first/queue; the survivors' searches use their own.
    scratch = (np.empty(n, dtype=np.int64), np.empty(n, dtype=np.int64),
               np.empty(n, dtype=np.int64), np.empty(n, dtype=np.int64))
    to_charger = np.empty(n, dtype=np.int64)
    breadth_first(grid, sources, m, to_charger, first, queue)
    sources[0] = row * n_cols + col
    reached = breadth_first(grid, sources, 1, dist, first, queue)
    pair = np.empty((k, k), dtype=np.int64)
    done = np.zeros(k, dtype=np.bool_)
    used = np.empty(k, dtype=np.bool_)
    timed = False  # a survivor with a deadline: the search cannot stop at the first affordable
    if deadlines.size:
        for i in range(k):
            if deadlines[survivors[i]] > 0:
                timed = True
    least = FAR
    most = 0
    seen = np.empty(k, dtype=np.bool_)
    for q in range(reached):
        cell = queue[q]
        if grid[cell // n_cols, cell % n_cols] != SURVIVOR:
            continue
        if dist[cell] > battery:
            break  # every survivor after this one is as far or farther
        slack = FAR
        if timed and deadlines[cell] > 0:
            slack = deadlines[cell] - steps - dist[cell]
            if slack < 0:
                continue  # lost before the agent could get there
        i = 0
        while survivors[i] != cell:
            i += 1
        # A chain as long as the charger's path, or longer than the battery allows, changes
        # nothing: the search stops there.
        cap = min(to_charger[cell], battery - dist[cell] + 1)
        after = min(to_charger[cell],
                    _chain_length(grid, survivors, k, i, cap, pair, done, used, scratch))
        spare = battery - dist[cell] - after
        if spare >= 0 and out[0] == 0:
            out[0] = 2 + first[cell]
            out[1] = 1 if spare == 0 else (2 if spare <= 2 else (3 if spare <= 5 else 4))
            out[7] = 1 if 5 * spare >= dist[cell] + after else 0
        if spare >= 0 and slack < least:
            least = slack
            out[6] = 2 + first[cell]
        if spare >= 0 and timed:
            made = _made_after(grid, survivors, k, i, steps + dist[cell], deadlines, pair, done,
                               seen, scratch)
            if made > most:  # survivors come in breadth-first order: the nearer wins ties
                most = made
                out[8] = 2 + first[cell]
        if 5 * spare >= dist[cell] + after and out[5] == 0:
            out[5] = 2 + first[cell]
            if not timed:
                break
    if not timed:
        out[8] = out[0]
    return out


@njit(cache=True)
def key_vector(grid, row, col, battery, max_battery, steps, step_limit, deadlines):
    """``symbolic_features`` then ``concept_features``: ``int64[len(KEY_VOCABULARY)]``."""
    out = np.empty(N_FEATURES + N_CONCEPTS, dtype=np.int64)
    out[:N_FEATURES] = symbolic_features(grid, row, col, battery, max_battery)
    out[N_FEATURES:] = concept_features(grid, row, col, battery, max_battery, steps, step_limit,
                                        deadlines)
    return out


@njit(cache=True)
def key_vector_batch(grids, rows, cols, batteries, max_battery, steps, step_limit, deadlines):
    """``key_vector`` of many states; ``steps[N]`` taken so far (unknown: 0), ``deadlines[N,
    cells]`` (``dzenv.batch.StateBatch.deadline_cells``; zero columns without deadlines)."""
    n = grids.shape[0]
    out = np.empty((n, N_FEATURES + N_CONCEPTS), dtype=np.int64)
    for i in range(n):
        out[i] = key_vector(grids[i], rows[i], cols[i], batteries[i], max_battery, steps[i],
                            step_limit, deadlines[i])
    return out
