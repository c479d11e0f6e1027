"""``oracle``: an exact planner for the layout at hand, the ceiling every learner is measured by.

Dynamic programming over (agent cell, rescued-survivor subset, battery, steps left), with the
transitions of ``dzenv.world.step_world`` tabulated once per layout. The objective is
lexicographic: the most survivors rescued within the battery and step limits first, the highest
(undiscounted) return second. Both live in one number::

    value = BIG * survivors_rescued + return,  BIG = 10**ceil(log10(max_steps * spread + 1))

where ``spread`` bounds the difference between any two one-step rewards, so that BIG exceeds the
difference between any two episode returns and one more rescue always outweighs any return.
``action_values(states)`` are these values for each action, assuming the step budget of a fresh
episode (``steps_left=max_steps``) unless ``steps_left`` is given; the agent's own episodes
(``learn``) pass the true steps left. Solutions are cached per static layout (obstacles,
chargers) and survivor set; a state whose survivors are a subset of a cached set reuses it.
"""

from __future__ import annotations

import math
from collections import OrderedDict

import numpy as np
import pandas as pd
from numba import njit
from tqdm.auto import tqdm

from agents.base import CURVE_COLUMNS, Agent, register_agent
from dzenv.batch import StateBatch
from dzenv.env import DisasterZoneEnv
from dzenv.world import (
    SURVIVOR,
    is_terminal,
    step_world,
)

_CACHE_BYTES = 1024 * 2**20


def big_constant(max_steps: int, max_battery: int, battery_cap: int, rewards) -> float:
    # One reward lies in [min(obstacle, move) - max_battery, rescue + battery_cap - max_battery].
    move, obstacle, rescue = rewards
    spread = max(rescue, move, obstacle) - min(obstacle, move, rescue) + battery_cap
    return float(10 ** math.ceil(math.log10(max_steps * spread + 1)))


@njit(cache=True)
def _transitions(grid, surv_rows, surv_cols, max_battery, battery_cap, thesis, rewards):
    """Tabulate ``step_world`` for every (cell, rescued mask, battery, action)."""
    n_rows, n_cols = grid.shape
    n_cells, k = n_rows * n_cols, surv_rows.size
    n_masks, nb = 1 << k, battery_cap + 1
    t_pos = np.empty((n_cells, n_masks, nb, 4), np.int32)
    t_mask = np.empty((n_cells, n_masks, nb, 4), np.int32)
    t_bat = np.empty((n_cells, n_masks, nb, 4), np.int32)
    t_rew = np.empty((n_cells, n_masks, nb, 4))
    t_resc = np.empty((n_cells, n_masks, nb, 4), np.bool_)
    for m in range(n_masks):
        gm = grid.copy()
        for j in range(k):
            if m & (1 << j):
                gm[surv_rows[j], surv_cols[j]] = 0
        for p in range(n_cells):
            for b in range(nb):
                for a in range(4):
                    g = gm.copy()
                    r2, c2, b2, rew, _, resc = step_world(g, p // n_cols, p % n_cols, b, a,
                                                          max_battery, thesis, rewards)
                    m2 = m
                    if resc:
                        for j in range(k):
                            if surv_rows[j] == r2 and surv_cols[j] == c2:
                                m2 = m | (1 << j)
                    t_pos[p, m, b, a] = r2 * n_cols + c2
                    t_mask[p, m, b, a] = m2
                    t_bat[p, m, b, a] = min(max(b2, 0), battery_cap)
                    t_rew[p, m, b, a] = rew
                    t_resc[p, m, b, a] = resc
    return t_pos, t_mask, t_bat, t_rew, t_resc


@njit(cache=True)
def _solve(t_pos, t_mask, t_bat, t_rew, t_resc, k, max_steps, big):
    """``V[t, cell, mask, battery]``: the best value with ``t`` steps left."""
    n_cells, n_masks, nb, _ = t_pos.shape
    v = np.zeros((max_steps + 1, n_cells, n_masks, nb))
    for t in range(1, max_steps + 1):
        for m in range(n_masks):
            left = k
            for j in range(k):
                if m & (1 << j):
                    left -= 1
            for p in range(n_cells):
                for b in range(nb):
                    if is_terminal(left, b):
                        continue
                    best = -np.inf
                    for a in range(4):
                        q = (big * t_resc[p, m, b, a] + t_rew[p, m, b, a]
                             + v[t - 1, t_pos[p, m, b, a], t_mask[p, m, b, a], t_bat[p, m, b, a]])
                        if q > best:
                            best = q
                    v[t, p, m, b] = best
    return v


class _Plan:
    """The solution for one static layout and survivor set."""

    def __init__(self, grid, survivors, cfg, big):
        self.survivors = survivors  # tuple of (row, col)
        rows = np.array([s[0] for s in survivors], dtype=np.int64)
        cols = np.array([s[1] for s in survivors], dtype=np.int64)
        self.t = _transitions(grid, rows, cols, cfg.max_battery, cfg.battery_cap, cfg.thesis,
                                  cfg.rewards)
        self.v = _solve(*self.t, len(survivors), cfg.max_steps, big)
        self.big = big
        self.nbytes = self.v.nbytes + sum(a.nbytes for a in self.t)

    def q(self, cell, present, battery, steps_left):
        mask = sum(1 << j for j, s in enumerate(self.survivors) if s not in present)
        if steps_left <= 0:
            return np.zeros(4)
        t_pos, t_mask, t_bat, t_rew, t_resc = self.t
        i = (cell, mask, battery)
        return (self.big * t_resc[i] + t_rew[i]
                + self.v[steps_left - 1, t_pos[i], t_mask[i], t_bat[i]])


@register_agent
class OracleAgent(Agent):
    """Exact lexicographic planner (survivors rescued, then return); needs no training.

    ``learn(budget)`` plays ``budget`` episodes (seeds ``seed + i``) and returns their curve.
    """

    name = "oracle"
    budget_unit = "episodes"
    defaults: dict = {}

    def __init__(self, env_config, seed=0, **params):
        super().__init__(env_config, seed=seed, **params)
        cfg = env_config
        self.big = big_constant(cfg.max_steps, cfg.max_battery, cfg.battery_cap, cfg.rewards)
        self._cache: OrderedDict[bytes, list[_Plan]] = OrderedDict()
        self._cache_bytes = 0

    def _plan(self, grid: np.ndarray) -> tuple[_Plan, frozenset]:
        present = frozenset(zip(*np.nonzero(grid == SURVIVOR), strict=True))
        present = frozenset((int(r), int(c)) for r, c in present)
        static = np.where(grid == SURVIVOR, 0, grid).astype(np.int8)
        key = static.tobytes()
        plans = self._cache.get(key, [])
        for plan in plans:
            if present <= set(plan.survivors):
                self._cache.move_to_end(key)
                return plan, present
        plan = _Plan(np.ascontiguousarray(grid, dtype=np.int8), tuple(sorted(present)),
                     self.env_config, self.big)
        plans.append(plan)
        self._cache[key] = plans
        self._cache.move_to_end(key)
        self._cache_bytes += plan.nbytes
        while self._cache_bytes > _CACHE_BYTES and len(self._cache) > 1:
            _, old = self._cache.popitem(last=False)
            self._cache_bytes -= sum(p.nbytes for p in old)
        return plan, present

    def action_values(self, states: StateBatch, steps_left=None) -> np.ndarray:
        """``float64[N, 4]``: ``BIG * rescued + return`` of each action, then optimal play.

        ``steps_left``: None (a fresh episode's ``max_steps``), an int, or int[N].
        """
        cfg = self.env_config
        n = len(states)
        steps = np.broadcast_to(np.asarray(cfg.max_steps if steps_left is None else steps_left,
                                           dtype=np.int64), (n,))
        if (steps < 0).any() or (steps > cfg.max_steps).any():
            raise ValueError(f"steps_left must lie in 0..{cfg.max_steps}, got "
                             f"{steps[(steps < 0) | (steps > cfg.max_steps)][0]}")
        batteries = np.clip(states.known_batteries(cfg.max_battery), 0, cfg.battery_cap)
        out = np.empty((n, 4))
        for i in range(n):
            plan, present = self._plan(states.grids[i])
            cell = int(states.rows[i]) * cfg.n_cols + int(states.cols[i])
            out[i] = plan.q(cell, present, int(batteries[i]), int(steps[i]))
        return out

    def act(self, states: StateBatch, steps_left=None) -> np.ndarray:
        return np.argmax(self.action_values(states, steps_left), axis=1).astype(np.int64)

    def best_value(self, grid, pos, battery=None, steps_left=None) -> tuple[int, float]:
        """``(survivors rescued, return)`` of optimal play from a state."""
        cfg = self.env_config
        battery = cfg.max_battery if battery is None else battery
        batch = StateBatch(np.asarray(grid)[None], [pos[0]], [pos[1]], [battery])
        value = float(self.action_values(batch, steps_left).max())
        if steps_left == 0 or not (np.asarray(grid) == SURVIVOR).any() or battery <= 0:
            return 0, 0.0
        rescued = math.floor((value + self.big / 2) / self.big)
        return rescued, value - rescued * self.big

    def learn(self, budget: int, progress: bool = False) -> pd.DataFrame:
        if isinstance(budget, bool) or not isinstance(budget, (int, np.integer)) or budget < 0:
            raise ValueError(f"budget must be a whole number of episodes >= 0, got {budget!r}")
        env = DisasterZoneEnv(**self.env_config.kwargs())
        rows = []
        for i in tqdm(range(budget), desc="oracle", disable=not progress, leave=False):
            _, info = env.reset(seed=self.seed + i)
            start, total, done = info["survivors_left"], 0.0, False
            while not done:
                s = env.get_state()
                batch = StateBatch(s.grid[None], [s.agent_pos[0]], [s.agent_pos[1]],
                                   [s.battery])
                action = int(self.act(batch, self.env_config.max_steps - s.steps)[0])
                _, reward, terminated, truncated, info = env.step(action)
                total += reward
                done = terminated or truncated
            rows.append((i, total, start - info["survivors_left"], info["steps"],
                         info["battery"] <= 0))
        return pd.DataFrame(rows, columns=list(CURVE_COLUMNS))
