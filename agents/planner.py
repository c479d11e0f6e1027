"""``planner``: an exact rescue planner for deterministic worlds too large for the oracle, and
the upper bounds every report shows beside it.

The oracle (``agents.oracle``) tabulates every (cell, rescued subset, battery, steps left):
on a 16x16 grid with 12 survivors, battery 24 and 80 steps its values alone are 81 * 256 *
4096 * 25 float64, 17 GB, out of reach. This
planner uses what the rule sets guarantee: obstacles and chargers never change, and a rescue
turns a survivor's cell into an empty one, which changes neither where a move goes nor what it
does to the battery. So the agent moves in a fixed graph ``G`` over (cell, battery) states
(one edge per action, ``dzenv.world.step_world`` on the grid without its survivors), and the
survivors only say which cells are worth visiting. Two tables follow:

- *segments*: for every survivor cell ``i`` and battery ``b``, a breadth-first search in ``G``
  gives the fewest steps to reach survivor ``j`` with each arrival battery ``b'``; only the
  Pareto front (more battery costs more steps) is kept;
- *tours*, a Held-Karp recursion over subsets: ``H[U, i, b]`` is the fewest steps that,
  starting on survivor ``i`` (just rescued) with battery ``b``, visit every survivor of ``U``,
  ``H[U, i, b] = min over j in U and (tau, b') on the front of (i, b) -> j of
  tau + H[U - {j}, j, b']``, and ``M[i, b, c] = min over |U| = c of H[U, i, b]``: the fewest
  steps to rescue ``c`` more. A twin table ``S`` does the same for tours that end *safe*,
  with the battery to reach a charger from the last survivor (a tie-break for the return:
  running flat with survivors left costs every step left under ``dzenv.worlds.aligned``).

From any state, one more search in ``G`` from (cell, battery) to every survivor and the table
``M`` give ``value = (most survivors rescued within the steps left, whether a plan rescuing
that many can end safe, fewest steps for it)``. The agent's action values are that value
after each action (``q = (2 * rescued + safe) * BIG - steps - charger``, see
``PlannerAgent``); playing their argmax is optimal for the rescue count (below). ``H`` is
computed once per layout (the sets of survivors left later are subsets of the first, and
their ``M`` are read off it), the searches once per decision.

Why the value is exact, and an upper bound for every policy (also under slip)
------------------------------------------------------------------------------
Take any episode that any policy plays from a state (deterministic or random, history-
dependent or not, and under slip whatever directions the moves took). Its states (cell,
battery) form a walk in ``G``: each step is ``step_world`` of the direction actually moved,
on a grid whose obstacles and chargers are those of ``G`` (rescues only empty survivor
cells); the walk has at most ``steps left`` steps (truncation) and never leaves a state with
battery <= 0 (termination; a step that runs the battery flat still rescues, so the walk may
*end* at battery 0). Let ``j_1, ..., j_m`` be the survivors it rescues, in order: a survivor
is rescued exactly when its cell is first entered. Cut the walk at those first entries: piece
``q`` is a walk in ``G`` from (cell of ``j_{q-1}``, ``b_{q-1}``) to (cell of ``j_q``,
``b_q``) of some ``tau_q`` steps, so the search finds a front entry (tau, b') with tau <=
tau_q and b' >= b_q (more battery is never worse: both battery rules are monotone in the
battery, and termination only happens lower). By induction over the pieces, ``H`` (and the
first search) give a time <= the walk's ``tau_1 + ... + tau_m`` <= steps left for these ``m``
survivors, so the value is at least ``m``: **no policy rescues more than the value**. And the
value is reached: each term of the recursion is a real walk in ``G``, so following the plan
visits every planned survivor cell within the steps left, rescuing each (if a walk passes
over a survivor early, that one is rescued early: the count of distinct survivor cells
visited is what is counted, never more than are there). Under deterministic moves the value
is therefore the exact maximum, what the oracle's rescue objective finds where it can run.

The argmax of the action values is optimal (receding horizon): ``value(s) = max over a of
rescue(a) + value(s_a)`` by the same decomposition, and the lexicographic value (most
rescues, then ending safe, then fewest steps) is consistent along a plan (from the next state
the rest of the plan needs one step less, and no plan can need fewer, or the first state
would have had it). So each chosen action keeps the count and shortens the steps to go by
one; the episode reaches every planned rescue.

Battery is represented up to ``min(battery_cap, max_steps)``: a battery at least the steps
left can never run flat in time, so clipping there changes no walk's feasibility.

The cheaper bounds (``rescue_bounds``) are implied by the same argument: every survivor rescued
lies in the agent's component of the obstacle-free grid (``reachable``), and its first entry
ends a walk in ``G`` within the steps left (``individual``: survivors whose search distance is
within the steps left). ``reachable >= individual >= exact >= what any policy rescues``.

Budget, the same for every decision (nothing is sampled or cut short): per layout, ``k * B``
searches in ``G`` for the segment fronts and the two tables of ``2**k * k * (B+1)`` entries
each, for ``k`` survivors and battery ``B``; per decision, four searches in ``G`` (``cells *
(B+1)`` states each) and a scan of ``M``. ``max_survivors`` caps ``k`` (and each table stays
within 2**23 entries); a state with more survivors plans over its nearest and is no longer
exact. The 16x16 city (12 survivors, battery 24): 2 * 1.2 M entries per layout, searches over
256 * 25 states, about 0.16 CPU seconds per 80-step episode.
"""

from __future__ import annotations

from collections import OrderedDict

import numpy as np
import pandas as pd
from numba import njit

from agents.base import Agent
from dzenv.batch import StateBatch
from dzenv.config import EnvConfig
from dzenv.paths import FAR, breadth_first
from dzenv.plumbing.params import Int, declared
from dzenv.world import CHARGER, SURVIVOR, step_world

_INF = 2**30
# Layouts kept: always the 64 most recent (an evaluation plays 64 layouts in lockstep), older
# ones while within _CACHE_BYTES (the 16x16 city's two tour tables are 4.7 MiB a layout); per
# layout, the tables of the last _KEEP_TOURS sets of survivors left.
_KEEP_LAYOUTS = 64
_CACHE_BYTES = 1024 * 2**20
_KEEP_TOURS = 64
# The most entries one of a layout's two tour tables may hold: 2**23 is 16 MiB (int16).
_MAX_TABLE = 2**23


# --- the graph G over (cell, battery) -------------------------------------------------------
@njit(cache=True)
def _moves(grid, max_battery, thesis, rewards, nb):
    """Where each action leads from each (cell, battery) of ``grid`` (survivors removed), the
    battery clipped at ``nb - 1``: ``(next_cell, next_battery)``, both ``int32[cells, nb, 4]``."""
    n_rows, n_cols = grid.shape
    n = n_rows * n_cols
    nxt_cell = np.zeros((n, nb, 4), np.int32)
    nxt_bat = np.zeros((n, nb, 4), np.int32)
    for p in range(n):
        for b in range(nb):
            for a in range(4):
                r2, c2, b2, _, _, _ = step_world(grid, p // n_cols, p % n_cols, b, a,
                                                 max_battery, thesis, rewards)
                nxt_cell[p, b, a] = r2 * n_cols + c2
                nxt_bat[p, b, a] = min(max(b2, 0), nb - 1)
    return nxt_cell, nxt_bat


@njit(cache=True)
def _search(nxt_cell, nxt_bat, cell, battery, limit, dist, queue):
    """Breadth-first search in G from (cell, battery), at most ``limit`` steps: ``dist[cell *
    nb + b]`` the fewest steps to (cell, b), ``_INF`` where not within the limit. States with
    battery 0 are reached but never left (the episode ends there)."""
    nb = nxt_cell.shape[1]
    dist[:] = _INF
    s = cell * nb + battery
    dist[s] = 0
    queue[0] = s
    head, tail = 0, 1
    while head < tail:
        s = queue[head]
        head += 1
        d = dist[s]
        if d >= limit:
            break  # breadth-first: every state still queued is as far
        p, b = s // nb, s % nb
        if b <= 0:
            continue
        for a in range(4):
            t = nxt_cell[p, b, a] * nb + nxt_bat[p, b, a]
            if dist[t] == _INF:
                dist[t] = d + 1
                queue[tail] = t
                tail += 1


@njit(cache=True)
def _segments(nxt_cell, nxt_bat, cells, limit):
    """The Pareto fronts from each survivor ``cells[i]`` and battery ``b`` to each other
    survivor ``j``: entries ``off[i, j, b] .. off + cnt[i, j, b]`` of ``(f_t, f_b)`` (steps,
    arrival battery), arrival battery falling and steps falling with it."""
    n, nb = nxt_cell.shape[0], nxt_cell.shape[1]
    k = cells.size
    off = np.zeros((k, k, nb), np.int64)
    cnt = np.zeros((k, k, nb), np.int64)
    cap = max(16, k * nb * k * 2)
    f_t = np.empty(cap, np.int32)
    f_b = np.empty(cap, np.int32)
    dist = np.empty(n * nb, np.int32)
    queue = np.empty(n * nb, np.int64)
    pos = 0
    for i in range(k):
        for b in range(1, nb):
            _search(nxt_cell, nxt_bat, cells[i], b, limit, dist, queue)
            for j in range(k):
                off[i, j, b] = pos
                if j == i:
                    continue
                best = _INF
                for b2 in range(nb - 1, -1, -1):
                    d = dist[cells[j] * nb + b2]
                    if d < best:
                        best = d
                        if pos >= cap:
                            cap *= 2
                            t2, b3 = np.empty(cap, np.int32), np.empty(cap, np.int32)
                            t2[:pos], b3[:pos] = f_t[:pos], f_b[:pos]
                            f_t, f_b = t2, b3
                        f_t[pos], f_b[pos] = d, b2
                        pos += 1
                cnt[i, j, b] = pos - off[i, j, b]
    return off, cnt, f_t[:pos].copy(), f_b[:pos].copy()


@njit(cache=True)
def _popcount(x):
    n = 0
    while x:
        x &= x - 1
        n += 1
    return n


@njit(cache=True)
def _tours(off, cnt, f_t, f_b, limit, safe, h, g):
    """Fill ``h[U, i, b]`` (``H``): the fewest steps that, from survivor ``i`` just rescued
    with battery ``b``, visit every survivor of the set ``U`` (a bit mask; Held-Karp over
    subsets, see the module docstring), and ``g[U, i, b]`` (``S``): the same for tours that
    end *safe*, with the battery to reach a charger (at least ``safe[i]`` on the last survivor
    ``i``); ``limit + 1`` where more than ``limit`` (the step limit)."""
    k, nb = off.shape[0], off.shape[2]
    n_sets = 1 << k
    over = limit + 1
    h[0, :, :] = 0
    for i in range(k):
        for b in range(nb):
            g[0, i, b] = 0 if b >= safe[i] else over
    for u in range(1, n_sets):
        for i in range(k):
            if u & (1 << i):
                continue
            h[u, i, 0] = over
            g[u, i, 0] = over
            # From the fullest battery down: a tour never needs fewer steps with more battery
            # taken away, so the values at b + 1 bound those at b from below (reaching them
            # ends the search), and the best next survivor at b + 1 is tried first.
            floor_h, floor_g, first = 0, 0, -1
            for b in range(nb - 1, 0, -1):
                best_h, best_g, arg = over, over, -1
                for jj in range(-1, k):
                    j = first if jj < 0 else jj
                    if j < 0 or not u & (1 << j) or (jj >= 0 and j == first):
                        continue
                    rest = u ^ (1 << j)
                    o, m = off[i, j, b], cnt[i, j, b]
                    if m == 0:
                        continue
                    # Fronts run from the most battery (most steps) to the least: the last
                    # entry's steps and the tour from j on a full battery bound them all.
                    low = f_t[o + m - 1]
                    if low + h[rest, j, nb - 1] >= best_h and low + g[rest, j, nb - 1] >= best_g:
                        continue
                    for f in range(m):
                        t, b2 = f_t[o + f], f_b[o + f]
                        v = t + h[rest, j, b2]
                        if v < best_h:
                            best_h, arg = v, j
                        v = t + g[rest, j, b2]
                        if v < best_g:
                            best_g = v
                    if best_h <= floor_h and best_g <= floor_g:
                        break
                h[u, i, b] = best_h
                g[u, i, b] = best_g
                floor_h, floor_g, first = best_h, best_g, arg


@njit(cache=True)
def _tours_of(h, g, members, limit):
    """``M[r, b, c, e]``, for the survivors ``members`` (indices into ``h``'s): the fewest
    steps that, from ``members[r]`` just rescued with battery ``b``, rescue ``c`` more of
    ``members`` (the least ``h`` over those sets; ``e = 1``: of ``g``, ending safe); ``_INF``
    beyond ``limit``."""
    k = members.size
    nb = h.shape[2]
    full = 0
    for r in range(k):
        full |= 1 << members[r]
    out = np.full((k, nb, k, 2), _INF, np.int32)
    for r in range(k):
        i = members[r]
        others = full & ~(1 << i)
        u = others  # every subset of ``others``, down to the empty set
        while True:
            c = _popcount(u)
            for b in range(nb):
                v = h[u, i, b]
                if v <= limit and v < out[r, b, c, 0]:
                    out[r, b, c, 0] = v
                v = g[u, i, b]
                if v <= limit and v < out[r, b, c, 1]:
                    out[r, b, c, 1] = v
            if u == 0:
                break
            u = (u - 1) & others
    return out


@njit(cache=True)
def _more(tours, j, b, k, budget):
    """``(survivors, safe, steps)`` of the best continuation from survivor ``j`` just rescued
    with battery ``b`` within ``budget`` steps: the most rescues (``j`` counted), then ending
    safe (or with every survivor rescued), then the fewest steps."""
    for c in range(k - 1, -1, -1):
        t_any = tours[j, b, c, 0]
        if t_any <= budget:
            if c + 1 == k:
                return c + 1, 1, t_any
            t_safe = tours[j, b, c, 1]
            if t_safe <= budget:
                return c + 1, 1, t_safe
            return c + 1, 0, t_any
    return 1, 0, 0  # not reached: c = 0 always fits


@njit(cache=True)
def _value(nxt_cell, nxt_bat, cells, tours, to_charger, cell, battery, limit, dist, queue):
    """``(most rescues, safe, fewest steps)`` from (cell, battery) with ``limit`` steps left,
    over the survivors ``cells`` (whose tour table is ``tours``): the most survivors rescued;
    among those, ending safe (with the battery to reach a charger, or with nobody left to
    rescue) first; then the fewest steps to the last rescue. Rescuing none, ``safe`` is
    whether the state itself is."""
    here_safe = 1 if battery >= max(1, to_charger[cell]) else 0
    if battery <= 0 or limit <= 0:
        return 0, here_safe, 0
    nb = nxt_cell.shape[1]
    k = cells.size
    _search(nxt_cell, nxt_bat, cell, battery, limit, dist, queue)
    best_n, best_e, best_t = 0, here_safe, 0
    for j in range(k):
        for b in range(nb):
            d = dist[cells[j] * nb + b]
            if d > limit:
                continue
            n, e, t = _more(tours, j, b, k, limit - d)
            t += d
            if n > best_n or (n == best_n and (e > best_e or (e == best_e and t < best_t))):
                best_n, best_e, best_t = n, e, t
    return best_n, best_e, best_t


@njit(cache=True)
def _action_values(nxt_cell, nxt_bat, cells, tours, to_charger, cell, battery, limit, big,
                   out):
    """``out[a]``: the lexicographic value after action ``a`` (see ``PlannerAgent``)."""
    n, nb = nxt_cell.shape[0], nxt_cell.shape[1]
    k = cells.size
    dist = np.empty(n * nb, np.int32)
    queue = np.empty(n * nb, np.int64)
    for a in range(4):
        p2, b2 = nxt_cell[cell, battery, a], nxt_bat[cell, battery, a]
        j = -1
        for q in range(k):
            if cells[q] == p2:
                j = q
        if j >= 0:
            count, safe, steps = _more(tours, j, b2, k, limit - 1)
            steps += 1
        else:
            count, safe, steps = _value(nxt_cell, nxt_bat, cells, tours, to_charger, p2, b2,
                                        limit - 1, dist, queue)
            if count > 0:
                steps += 1
        out[a] = (2 * count + safe) * big - steps - to_charger[p2] / (n + 1.0)


@njit(cache=True)
def _charger_distance(grid, nxt_cell):
    """Moves from each cell to the nearest charger (``cells`` where none can be reached)."""
    n = nxt_cell.shape[0]
    nb = nxt_cell.shape[1]
    n_cols = grid.shape[1]
    dist = np.full(n, n, np.int64)
    queue = np.empty(n, np.int64)
    tail = 0
    for p in range(n):
        if grid[p // n_cols, p % n_cols] == CHARGER:
            dist[p] = 0
            queue[tail] = p
            tail += 1
    # Moves between free neighbours go both ways (under either rule set), so a search out
    # from the chargers finds the distance to them.
    head = 0
    while head < tail:
        p = queue[head]
        head += 1
        for a in range(4):
            q = nxt_cell[p, nb - 1, a]
            if dist[q] > dist[p] + 1:
                dist[q] = dist[p] + 1
                queue[tail] = q
                tail += 1
    return dist


def _grid_reach(grid, cell, thesis):
    """Cells a walk from ``cell`` can reach, ignoring battery and time."""
    n = grid.size
    dist, first, queue = np.empty(n, np.int64), np.empty(n, np.int64), np.empty(n, np.int64)
    breadth_first(grid, np.array([cell], np.int64), 1, dist, first, queue, bool(thesis))
    return dist < FAR


# --- one layout's tables ------------------------------------------------------------------
class _Layout:
    """The graph of one static layout (obstacles, chargers), the segment fronts and the tour
    recursion ``h`` over the survivor cells seen on it (at most ``k_max``), and the tables
    ``M`` of each set of survivors left, read off ``h`` (a set left is a subset of the cells
    seen, and a tour over it never involves the others). Every table is a function of the
    layout and the cells it covers alone, so whatever was cached before, a state's action
    values are the same."""

    def __init__(self, static: np.ndarray, cfg: EnvConfig, nb: int, k_max: int):
        self.nb, self.k_max = nb, k_max
        self.limit = int(cfg.max_steps)
        self.nxt_cell, self.nxt_bat = _moves(static, cfg.max_battery, cfg.thesis,
                                             tuple(float(r) for r in cfg.rewards), nb)
        self.to_charger = _charger_distance(static, self.nxt_cell)
        self.cells = np.zeros(0, np.int64)
        self.h = self.g = np.zeros((0, 0, 0), np.int16)
        self.tours: OrderedDict[bytes, np.ndarray] = OrderedDict()

    @property
    def nbytes(self) -> int:
        return self.nxt_cell.nbytes * 2 + self.h.nbytes * 2 + sum(
            t.nbytes for t in self.tours.values())

    def cover(self, cells: np.ndarray) -> None:
        """The recursion over the cells seen so far and ``cells`` (over ``cells`` alone where
        the union would exceed the budget)."""
        if np.isin(cells, self.cells).all():
            return
        union = np.union1d(self.cells, cells).astype(np.int64)
        self.cells = union if union.size <= self.k_max else np.sort(cells).astype(np.int64)
        k = self.cells.size
        seg = _segments(self.nxt_cell, self.nxt_bat, self.cells, self.limit)
        dtype = np.int16 if self.limit + 1 <= np.iinfo(np.int16).max else np.int32
        self.h = np.empty((1 << k, k, self.nb), dtype)
        self.g = np.empty_like(self.h)
        safe = np.maximum(self.to_charger[self.cells], 1)
        _tours(*seg, self.limit, safe, self.h, self.g)
        self.tours.clear()  # indexed by position in ``self.cells``

    def tour_table(self, cells: np.ndarray) -> np.ndarray:
        """``M`` for the survivors ``cells`` (sorted, at most ``k_max``)."""
        self.cover(cells)
        key = cells.tobytes()
        table = self.tours.get(key)
        if table is None:
            members = np.searchsorted(self.cells, cells).astype(np.int64)
            table = _tours_of(self.h, self.g, members, self.limit)
            self.tours[key] = table
            while len(self.tours) > _KEEP_TOURS:
                self.tours.popitem(last=False)
        else:
            self.tours.move_to_end(key)
        return table


def battery_levels(cfg: EnvConfig) -> int:
    """``B + 1``, the battery values the planner tells apart: up to ``min(battery_cap,
    max_steps)`` (a battery of at least the steps left never runs flat in time)."""
    return min(cfg.battery_cap, cfg.max_steps) + 1


@declared
class PlannerAgent(Agent):
    """Exact rescue planner for deterministic worlds (see the module docstring): the most
    survivors any policy can rescue from the state, in the fewest steps.

    ``action_values``: for each action, ``(2 * rescued + safe) * BIG - steps - charger /
    (cells + 1)``: the survivors rescued by the action and optimal play after it; whether that
    play ends *safe*, with the battery to reach a charger, or with nobody left to rescue
    (running flat with survivors left costs every step left under ``dzenv.worlds.aligned``,
    parking on a charger costs 2 a step); the steps until the last rescue
    (``BIG = max_steps + 2`` outranks them); and, to break ties and to park once nothing more
    can be rescued, the moves from where the action leads to the nearest charger. A pure
    function of the state (grid, position, battery, steps taken; unknown steps read as the
    start, unknown battery as full), so ``predict``, their argmax, is deterministic. Under slip
    it plans as if moves were deterministic and plans again at every step.

    ``max_survivors`` is the budget: the most survivors the tour recursion covers (``2 *
    2**k * k * (B+1)`` entries per layout); a state with more plans over its
    ``max_survivors`` nearest (by moves) and is no longer exact.

    Needs no training: ``learn(budget)`` plays ``budget`` episodes (seeds ``seed + i``) and
    returns their curve.
    """

    name = "planner"
    budget_unit = "episodes"
    constraints = {"max_survivors": Int(1, 16)}
    max_survivors: int = 12

    def _validate(self) -> None:
        super()._validate()
        cfg = self.env_config
        if cfg.max_steps is None:
            raise ValueError("the planner plans over the steps left and needs a step limit; "
                             "got max_steps=None (give max_steps an integer)")
        if cfg.deadlines:
            raise ValueError("the planner's tours do not model survivor deadlines "
                             f"(deadline_max={cfg.deadline_max}); use the oracle, which does")
        self.nb = battery_levels(cfg)
        self.big = float(cfg.max_steps + 2)
        # The largest tour table this budget allows, within _MAX_TABLE entries.
        k = self.max_survivors
        while k > 1 and (1 << k) * k * self.nb > _MAX_TABLE:
            k -= 1
        self.k_max = k
        self._layouts: OrderedDict[bytes, _Layout] = OrderedDict()

    def _layout(self, grid: np.ndarray) -> _Layout:
        static = np.where(grid == SURVIVOR, 0, grid).astype(np.int8)
        key = static.tobytes()
        layout = self._layouts.get(key)
        if layout is None:
            layout = _Layout(np.ascontiguousarray(static), self.env_config, self.nb,
                             self.k_max)
            self._layouts[key] = layout
            # The most recent layouts stay (an evaluation plays 64 in lockstep and would
            # otherwise rebuild them at every step); older ones while over the byte budget.
            while (len(self._layouts) > _KEEP_LAYOUTS
                   and sum(lay.nbytes for lay in self._layouts.values()) > _CACHE_BYTES):
                self._layouts.popitem(last=False)
        else:
            self._layouts.move_to_end(key)
        return layout

    def _state(self, states: StateBatch, i: int):
        """The layout, survivor cells planned over, cell, battery and steps left of state i."""
        cfg = self.env_config
        grid = states.grids[i]
        layout = self._layout(grid)
        cell = int(states.rows[i]) * cfg.n_cols + int(states.cols[i])
        battery = int(states.batteries[i])
        battery = cfg.max_battery if battery < 0 else battery
        battery = min(max(battery, 0), self.nb - 1)
        steps = int(states.steps[i])
        left = cfg.max_steps - max(steps, 0)
        cells = np.flatnonzero(grid.ravel() == SURVIVOR).astype(np.int64)
        if cells.size > self.k_max:
            # Over budget: the nearest survivors (moves, ignoring battery; ties by cell).
            seen = _grid_reach(grid, cell, cfg.thesis)
            dist = np.full(layout.nxt_cell.shape[0] * self.nb, _INF, np.int32)
            queue = np.empty(dist.size, np.int64)
            _search(layout.nxt_cell, layout.nxt_bat, cell, self.nb - 1, cfg.max_steps, dist,
                    queue)
            d = dist.reshape(-1, self.nb).min(axis=1)[cells]
            d = np.where(seen[cells], d, _INF)
            cells = np.sort(cells[np.lexsort((cells, d))[:self.k_max]])
        return layout, cells, cell, battery, left

    def action_values(self, states: StateBatch) -> np.ndarray:
        self._check_steps(states)
        out = np.zeros((len(states), 4))
        for i in range(len(states)):
            layout, cells, cell, battery, left = self._state(states, i)
            if cells.size == 0 or left <= 0 or battery <= 0:
                # Terminal: nothing to gain; the charger term still orders the moves.
                out[i] = -layout.to_charger[layout.nxt_cell[cell, max(battery, 0)]] / (
                    layout.nxt_cell.shape[0] + 1.0)
                continue
            _action_values(layout.nxt_cell, layout.nxt_bat, cells, layout.tour_table(cells),
                           layout.to_charger, cell, battery, left, self.big, out[i])
        return out

    def value(self, states: StateBatch) -> np.ndarray:
        """``int64[N, 3]``: from each state, under deterministic moves, the most survivors any
        policy can rescue (the exact upper bound, ``max_survivors`` permitting), whether the
        best such plan ends safe (1: with the battery to reach a charger, or every survivor
        rescued), and its steps to the last rescue."""
        self._check_steps(states)
        out = np.zeros((len(states), 3), np.int64)
        for i in range(len(states)):
            layout, cells, cell, battery, left = self._state(states, i)
            if cells.size == 0:
                continue
            dist = np.empty(layout.nxt_cell.shape[0] * self.nb, np.int32)
            queue = np.empty(dist.size, np.int64)
            out[i] = _value(layout.nxt_cell, layout.nxt_bat, cells, layout.tour_table(cells),
                            layout.to_charger, cell, battery, left, dist, queue)
        return out

    def _check_steps(self, states: StateBatch) -> None:
        cfg = self.env_config
        if len(states) and (states.grids.shape[1:] != (cfg.n_rows, cfg.n_cols)):
            raise ValueError(f"states are {states.grids.shape[1:]} grids; the configuration's "
                             f"are {(cfg.n_rows, cfg.n_cols)}")
        if (states.steps > cfg.max_steps).any():
            bad = states.steps[states.steps > cfg.max_steps][0]
            raise ValueError(f"states.steps must lie in -1..{cfg.max_steps}, got {bad}")

    def learn(self, budget: int, progress: bool = False) -> pd.DataFrame:
        return self.play_greedy(budget, progress)


# --- bounds for every policy ---------------------------------------------------------------
def rescue_bounds(cfg: EnvConfig, grid, row: int, col: int, battery: int | None = None,
                  steps: int = 0, planner: PlannerAgent | None = None,
                  exact: bool = True) -> dict:
    """Upper bounds on the survivors any policy rescues from a state (the module docstring
    proves each): ``reachable`` (in the agent's obstacle-free component), ``individual``
    (each reachable alone within the steps left and the battery, charging included) and
    ``exact`` (the planner's value: the most, reached by the planner under deterministic
    moves; the individual bound where the survivors exceed ``max_survivors``, None where
    ``exact=False`` skips the tour tables), and ``survivors`` present."""
    grid = np.ascontiguousarray(grid, dtype=np.int8)
    planner = planner or PlannerAgent(cfg)
    battery = cfg.max_battery if battery is None else battery
    states = StateBatch(grid[None], [row], [col], [battery], [steps])
    layout, _, cell, b, left = planner._state(states, 0)
    cells = np.flatnonzero(grid.ravel() == SURVIVOR)
    reach = _grid_reach(grid, cell, cfg.thesis)
    dist = np.empty(layout.nxt_cell.shape[0] * planner.nb, np.int32)
    queue = np.empty(dist.size, np.int64)
    if b > 0 and left > 0:
        _search(layout.nxt_cell, layout.nxt_bat, cell, b, left, dist, queue)
        individual = int((dist.reshape(-1, planner.nb)[cells].min(axis=1) <= left).sum())
    else:
        individual = 0
    best = None
    if exact:
        best = int(planner.value(states)[0, 0])
        if cells.size > planner.k_max:
            best = individual  # the value covers only some survivors: not a bound
    return {"reachable": int(reach[cells].sum()), "individual": individual, "exact": best,
            "survivors": int(cells.size)}
