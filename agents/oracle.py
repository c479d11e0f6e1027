"""``oracle``: an exact planner for the layout at hand, the ceiling every learner is measured by.

Dynamic programming over (agent cell, rescued-survivor subset, battery, steps left), with the
transition model of ``dzenv.world`` (each action's outcomes and their probabilities,
``move_outcomes``, each outcome's ``step_world``) tabulated once per layout; where a move has
several outcomes the recursion takes their expectation (expectimax). It plans for the steps
actually left, ``max_steps - states.steps`` (a state whose step count is unknown, -1, is read as
the start of an episode): a step-limited task is not Markov without the time left, and a
planner that assumes a fresh budget at every step may postpone a rescue for ever.

Two objectives (``objective=``), each one number per action:

- ``"rescue"`` (default), lexicographic: the most survivors rescued; among those, the earliest
  rescues (the largest sum, over the rescues, of the steps left when each happened, so that a
  rescue made earlier never loses to the same rescue made later); then the highest return::

      value = A * rescued + B * sum(steps left at each rescue) + return

  ``B`` exceeds twice the widest gap between two returns and ``A`` twice the widest gap of the
  two lower terms together (``lexicographic_constants``), so that each term outranks all
  below it and ``decode`` recovers the three from the value.
- ``"return"``: the highest undiscounted return, the ceiling of any reward-maximising learner.

Solutions are cached per static layout (obstacles, chargers) and survivor set; a state whose
survivors are a subset of a cached set reuses it. ``V`` covers every number of steps left, so
one plan serves a whole episode.
"""

from __future__ import annotations

import math
import os
from collections import OrderedDict

import numpy as np
import pandas as pd
from numba import njit

from agents.base import Agent
from dzenv.batch import StateBatch
from dzenv.episode import make_world
from dzenv.plumbing.params import OneOf, declared
from dzenv.world import MAX_OUTCOMES, SURVIVOR, is_terminal, move_outcomes, step_world

OBJECTIVES = ("rescue", "return")
_CACHE_BYTES = 1024 * 2**20
# The most recent layouts stay cached even beyond the byte budget: an evaluation plays 64
# layouts in lockstep (``dzenv.evaluate``) and would otherwise re-plan each of them at every
# step under thesis rules (~73 MB a plan: 64 plans are ~4.7 GB).
_KEEP_PLANS = 64
# Values stay below 2**52 so that the return term keeps sub-unit resolution next to A * rescued.
_MAX_VALUE = 2.0**52


def return_width(max_steps: int, max_battery: int, battery_cap: int, rewards,
                 flat_step: float = 0.0) -> float:
    """An upper bound on the gap between the returns of any two (partial) episodes.

    One step pays ``base - (max_battery - battery)`` with ``base`` one of the three constants
    and the battery after the step in ``0..battery_cap``; an episode sums up to ``max_steps``
    of these, possibly none (a state that is already terminal), so 0 is in the range too.
    """
    lo = min(rewards) - max_battery
    hi = max(rewards) - max_battery + battery_cap
    # Running flat adds up to ``max_steps`` steps at ``flat_step`` once.
    return max_steps * (max(hi, 0.0) - min(lo, 0.0) + abs(flat_step))


def _power_of_ten_above(x: float) -> float:
    return float(10 ** max(0, math.ceil(math.log10(x + 1))))


def lexicographic_constants(max_steps: int, max_battery: int, battery_cap: int, rewards,
                            n_survivors: int, flat_step: float = 0.0) -> tuple[float, float]:
    """``(A, B)`` of the rescue objective: powers of ten, so that values read in decimal."""
    width = return_width(max_steps, max_battery, battery_cap, rewards, flat_step)
    b = _power_of_ten_above(2 * width)
    a = _power_of_ten_above(2 * (b * n_survivors * max_steps + b))
    return a, b


def plan_bytes(cfg) -> int:
    """The memory one layout's plan takes: its values over (steps left, cell, rescued subset,
    battery) and its transition tables (deterministic moves; slip triples the tables)."""
    states = cfg.n_rows * cfg.n_cols * 2**cfg.n_survivors * (cfg.battery_cap + 1)
    outcomes = 3 if cfg.slip > 0 else 1
    return 8 * (cfg.max_steps + 1) * states + 21 * 4 * outcomes * states


def machine_bytes() -> int:
    return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")


@njit(cache=True)
def _transitions(world, grid, surv_rows, surv_cols):
    """Tabulate the transition model for every (cell, rescued mask, battery, action, outcome):
    ``dzenv.world.move_outcomes`` gives each action's directions and their probabilities
    (``t_prob[a, k]``, ``t_n[a]`` of them), ``step_world`` each direction's result."""
    n_rows, n_cols = grid.shape
    n_cells, k = n_rows * n_cols, surv_rows.size
    n_masks, nb = 1 << k, world.battery_cap + 1
    dirs, probs = np.zeros(MAX_OUTCOMES, np.int64), np.zeros(MAX_OUTCOMES)
    t_prob, t_n = np.zeros((4, MAX_OUTCOMES)), np.zeros(4, np.int64)
    t_dir = np.zeros((4, MAX_OUTCOMES), np.int64)
    for a in range(4):
        t_n[a] = move_outcomes(world, a, dirs, probs)
        t_dir[a], t_prob[a] = dirs, probs
    # As many outcome slots as the model's widest action needs (one without slip).
    shape = (n_cells, n_masks, nb, 4, t_n.max())
    t_pos, t_mask, t_bat = (np.zeros(shape, np.int32), np.zeros(shape, np.int32),
                            np.zeros(shape, np.int32))
    t_rew, t_resc = np.zeros(shape), np.zeros(shape, np.bool_)
    for m in range(n_masks):
        gm = grid.copy()
        for j in range(k):
            if m & (1 << j):
                gm[surv_rows[j], surv_cols[j]] = 0
        for p in range(n_cells):
            for b in range(nb):
                for a in range(4):
                    for o in range(t_n[a]):
                        g = gm.copy()
                        r2, c2, b2, rew, _, resc = step_world(
                            g, p // n_cols, p % n_cols, b, t_dir[a, o], world.max_battery,
                            world.thesis, world.rewards)
                        m2 = m
                        if resc:
                            for j in range(k):
                                if surv_rows[j] == r2 and surv_cols[j] == c2:
                                    m2 = m | (1 << j)
                        t_pos[p, m, b, a, o] = r2 * n_cols + c2
                        t_mask[p, m, b, a, o] = m2
                        t_bat[p, m, b, a, o] = min(max(b2, 0), world.battery_cap)
                        t_rew[p, m, b, a, o] = rew
                        t_resc[p, m, b, a, o] = resc
    return t_pos, t_mask, t_bat, t_rew, t_resc, t_prob, t_n


@njit(cache=True)
def _q(t_pos, t_mask, t_bat, t_rew, t_resc, t_prob, t_n, v_next, p, m, b, a, bonus, lost):
    """The expected value of action ``a``: its outcomes' bonus, reward and value after, where
    the survivors in mask ``lost`` are gone by then (their deadlines have come)."""
    q = 0.0
    for o in range(t_n[a]):
        q += t_prob[a, o] * (bonus * t_resc[p, m, b, a, o] + t_rew[p, m, b, a, o]
                             + v_next[t_pos[p, m, b, a, o], t_mask[p, m, b, a, o] | lost,
                                      t_bat[p, m, b, a, o]])
    return q


@njit(cache=True)
def _solve(t_pos, t_mask, t_bat, t_rew, t_resc, t_prob, t_n, k, max_steps, big_a, big_b,
           flat_step, lost_by):
    """``V[t, cell, mask, battery]``: the best expected value with ``t`` steps left (expectimax
    where moves have several outcomes); ``mask`` holds the survivors gone (rescued, or lost to
    their deadlines: ``lost_by[s]`` is the mask of those lost once ``s`` steps are taken). A
    rescue made with ``t`` steps left earns ``big_a + big_b * t`` on top of its reward (0 and
    0: return only). A flat battery with survivors left is worth ``flat_step * t``: the env's
    ``reward_flat_step`` for each step left, paid on the step that runs flat."""
    n_cells, n_masks, nb = t_pos.shape[0], t_pos.shape[1], t_pos.shape[2]
    v = np.zeros((max_steps + 1, n_cells, n_masks, nb))
    for t in range(1, max_steps + 1):
        bonus = big_a + big_b * t
        lost = lost_by[max_steps - t + 1]
        for m in range(n_masks):
            left = k
            for j in range(k):
                if m & (1 << j):
                    left -= 1
            for p in range(n_cells):
                for b in range(nb):
                    if is_terminal(left, b):
                        if left > 0:
                            v[t, p, m, b] = flat_step * t
                        continue
                    best = -np.inf
                    for a in range(4):
                        q = _q(t_pos, t_mask, t_bat, t_rew, t_resc, t_prob, t_n, v[t - 1], p, m,
                               b, a, bonus, lost)
                        if q > best:
                            best = q
                    v[t, p, m, b] = best
    return v


@njit(cache=True)
def _follow(t_pos, t_mask, t_bat, t_rew, t_resc, t_prob, t_n, v, k, cell, mask, battery,
            steps_left, big_a, big_b, flat_step, lost_by):
    """Play the plan greedily (ties to the lowest action, as ``predict``): the expected
    survivors rescued, return and steps. The distribution over (cell, mask, battery) is carried
    forward step by step; with deterministic moves it is one state, the plan's own path."""
    if t_n.max() == 1:
        return _follow_path(t_pos, t_mask, t_bat, t_rew, t_resc, t_prob, t_n, v, k, cell, mask,
                            battery, steps_left, big_a, big_b, flat_step, lost_by)
    n_cells, n_masks, nb = t_pos.shape[0], t_pos.shape[1], t_pos.shape[2]
    now = np.zeros((n_cells, n_masks, nb))
    now[cell, mask, battery] = 1.0
    rescued, total, steps = 0.0, 0.0, 0.0
    max_steps = v.shape[0] - 1
    for t in range(steps_left, 0, -1):
        lost = lost_by[max_steps - t + 1]
        nxt = np.zeros_like(now)
        alive = False
        for c in range(n_cells):
            for m in range(n_masks):
                left = k
                for j in range(k):
                    if m & (1 << j):
                        left -= 1
                for b in range(nb):
                    pr = now[c, m, b]
                    if pr == 0.0 or is_terminal(left, b):
                        if pr > 0.0 and left > 0 and t < steps_left:
                            total += pr * flat_step * t  # ran flat on the step before
                        continue
                    alive = True
                    best, best_a = -np.inf, 0
                    for a in range(4):
                        q = _q(t_pos, t_mask, t_bat, t_rew, t_resc, t_prob, t_n, v[t - 1], c,
                               m, b, a, big_a + big_b * t, lost)
                        if q > best:
                            best, best_a = q, a
                    steps += pr
                    for o in range(t_n[best_a]):
                        po = pr * t_prob[best_a, o]
                        rescued += po * t_resc[c, m, b, best_a, o]
                        total += po * t_rew[c, m, b, best_a, o]
                        nxt[t_pos[c, m, b, best_a, o], t_mask[c, m, b, best_a, o] | lost,
                            t_bat[c, m, b, best_a, o]] += po
        if not alive:
            break
        now = nxt
    return rescued, total, steps


@njit(cache=True)
def _follow_path(t_pos, t_mask, t_bat, t_rew, t_resc, t_prob, t_n, v, k, cell, mask, battery,
                 steps_left, big_a, big_b, flat_step, lost_by):
    """``_follow`` where every move has one outcome: walk the one path."""
    rescued, total, steps = 0.0, 0.0, 0.0
    max_steps = v.shape[0] - 1
    for t in range(steps_left, 0, -1):
        lost = lost_by[max_steps - t + 1]
        left = k
        for j in range(k):
            if mask & (1 << j):
                left -= 1
        if is_terminal(left, battery):
            if left > 0 and t < steps_left:
                total += flat_step * t  # ran flat on the step before
            break
        best, best_a = -np.inf, 0
        for a in range(4):
            q = _q(t_pos, t_mask, t_bat, t_rew, t_resc, t_prob, t_n, v[t - 1], cell, mask,
                   battery, a, big_a + big_b * t, lost)
            if q > best:
                best, best_a = q, a
        rescued += t_resc[cell, mask, battery, best_a, 0]
        total += t_rew[cell, mask, battery, best_a, 0]
        steps += 1
        cell, mask, battery = (t_pos[cell, mask, battery, best_a, 0],
                               t_mask[cell, mask, battery, best_a, 0] | lost,
                               t_bat[cell, mask, battery, best_a, 0])
    return rescued, total, steps


def lost_masks(deadlines, max_steps: int) -> np.ndarray:
    """``int64[max_steps + 2]``: entry ``s``, the mask of the survivors (bit ``j`` for
    ``deadlines[j]``, a step count; 0: none) lost once ``s`` steps are taken."""
    out = np.zeros(max_steps + 2, dtype=np.int64)
    for j, d in enumerate(deadlines):
        if d > 0:
            out[min(d, max_steps + 1):] |= 1 << j
    return out


class _Plan:
    """The solution for one static layout, survivor set and the survivors' deadlines."""

    def __init__(self, grid, survivors, deadlines, cfg, big_a, big_b):
        self.survivors = survivors  # tuple of (row, col)
        self.deadlines = deadlines  # {(row, col): step count}, the survivors' with one
        rows = np.array([s[0] for s in survivors], dtype=np.int64)
        cols = np.array([s[1] for s in survivors], dtype=np.int64)
        self.t = _transitions(make_world(cfg), grid, rows, cols)
        self.big_a, self.big_b = big_a, big_b
        self.flat_step = cfg.reward_flat_step
        self.max_steps = cfg.max_steps
        self.lost_by = lost_masks([deadlines.get(s, 0) for s in survivors], cfg.max_steps)
        self.v = _solve(*self.t, len(survivors), cfg.max_steps, big_a, big_b, self.flat_step,
                        self.lost_by)
        self.nbytes = self.v.nbytes + sum(a.nbytes for a in self.t)

    def covers(self, present: frozenset, deadlines: dict) -> bool:
        """Whether this plan holds the survivors ``present`` with these deadlines."""
        return present <= set(self.survivors) and all(
            self.deadlines.get(s, 0) == deadlines.get(s, 0) for s in present)

    def mask(self, present) -> int:
        return sum(1 << j for j, s in enumerate(self.survivors) if s not in present)

    def q(self, cell, present, battery, steps_left):
        if steps_left <= 0:
            return np.zeros(4)
        t_pos, t_mask, t_bat, t_rew, t_resc, t_prob, t_n = self.t
        i = (cell, self.mask(present), battery)
        n = t_n.max()
        lost = self.lost_by[self.max_steps - steps_left + 1]
        value = ((self.big_a + self.big_b * steps_left) * t_resc[i][:, :n] + t_rew[i][:, :n]
                 + self.v[steps_left - 1, t_pos[i][:, :n], t_mask[i][:, :n] | lost,
                          t_bat[i][:, :n]])
        if n == 1:
            return value[:, 0]  # one outcome: exactly its value, no product to round
        return (t_prob[:, :n] * value).sum(axis=1)

    def follow(self, cell, present, battery, steps_left):
        return _follow(*self.t, self.v, len(self.survivors), cell, self.mask(present), battery,
                       steps_left, self.big_a, self.big_b, self.flat_step, self.lost_by)


@declared
class OracleAgent(Agent):
    """Exact planner for the steps left; ``objective`` ``"rescue"`` (most rescues, then the
    earliest, then return) or ``"return"`` (highest return). Needs no training.

    ``learn(budget)`` plays ``budget`` episodes (seeds ``seed + i``) and returns their curve.
    """

    name = "oracle"
    budget_unit = "episodes"
    constraints = {"objective": OneOf(*OBJECTIVES)}
    objective: str = "rescue"

    def _validate(self) -> None:
        super()._validate()
        cfg = self.env_config
        if cfg.max_steps is None:
            raise ValueError("the oracle plans over the steps left and needs a step limit; "
                             "got max_steps=None (give max_steps an integer)")
        if self.objective == "rescue":
            self.big_a, self.big_b = lexicographic_constants(
                cfg.max_steps, cfg.max_battery, cfg.battery_cap, cfg.rewards, cfg.n_survivors,
                cfg.reward_flat_step)
        else:
            self.big_a, self.big_b = 0.0, 0.0
        top = (self.big_a * cfg.n_survivors + self.big_b * cfg.n_survivors * cfg.max_steps
               + return_width(cfg.max_steps, cfg.max_battery, cfg.battery_cap, cfg.rewards,
                              cfg.reward_flat_step))
        if top >= _MAX_VALUE:
            raise ValueError(f"values up to {top:.3g} exceed the {_MAX_VALUE:.3g} that float64 "
                             "holds exactly enough; use smaller rewards or fewer max_steps")
        need = plan_bytes(cfg)
        if need > machine_bytes() / 2:
            raise ValueError(
                f"the oracle would need {need / 2**30:.1f} GiB per layout for a "
                f"{cfg.n_rows}x{cfg.n_cols} grid with {cfg.n_survivors} survivors, battery "
                f"{cfg.battery_cap} and {cfg.max_steps} steps (this machine has "
                f"{machine_bytes() / 2**30:.0f} GiB); use agents.planner for such worlds")
        # Plans depend on the objective: a changed parameter starts a fresh cache.
        self._cache: OrderedDict[bytes, list[_Plan]] = OrderedDict()
        self._cache_bytes = 0

    @property
    def big(self) -> float:
        """The weight of one rescue (0 under the return objective)."""
        return self.big_a

    def _plan(self, grid: np.ndarray, deadlines: dict) -> tuple[_Plan, frozenset]:
        """The plan for ``grid`` whose survivors have ``deadlines`` ({cell: step count})."""
        present = frozenset((int(r), int(c)) for r, c in zip(*np.nonzero(grid == SURVIVOR),
                                                                strict=True))
        if len(present) > self.env_config.n_survivors:
            # The lexicographic constants are sized for the configured number of survivors.
            raise ValueError(f"a state holds {len(present)} survivors; the configuration has "
                             f"at most {self.env_config.n_survivors}")
        static = np.where(grid == SURVIVOR, 0, grid).astype(np.int8)
        key = static.tobytes()
        plans = self._cache.get(key, [])
        deadlines = {s: deadlines[s] for s in present if deadlines.get(s, 0) > 0}
        for plan in plans:
            if plan.covers(present, deadlines):
                self._cache.move_to_end(key)
                return plan, present
        plan = _Plan(np.ascontiguousarray(grid, dtype=np.int8), tuple(sorted(present)),
                     deadlines, self.env_config, self.big_a, self.big_b)
        plans.append(plan)
        self._cache[key] = plans
        self._cache.move_to_end(key)
        self._cache_bytes += plan.nbytes
        while self._cache_bytes > _CACHE_BYTES and len(self._cache) > _KEEP_PLANS:
            _, old = self._cache.popitem(last=False)
            self._cache_bytes -= sum(p.nbytes for p in old)
        return plan, present

    @staticmethod
    def _by_layout(states: StateBatch) -> np.ndarray:
        """State indices with each static layout's states together, so that a batch of many
        layouts plans each once, whatever the cache keeps."""
        if len(states) == 0:
            return np.arange(0)
        static = np.where(states.grids == SURVIVOR, 0, states.grids).reshape(len(states), -1)
        return np.lexsort(static.T[::-1])

    def steps_left(self, states: StateBatch, steps_left=None) -> np.ndarray:
        """``int64[N]``: ``steps_left`` if given (an int or int[N]), else
        ``max_steps - states.steps`` with unknown steps (-1) read as a fresh episode."""
        cfg = self.env_config
        n = len(states)
        if steps_left is None:
            if (states.steps > cfg.max_steps).any():
                bad = states.steps[states.steps > cfg.max_steps][0]
                raise ValueError(f"states.steps must lie in -1..{cfg.max_steps}, got {bad}")
            return cfg.max_steps - states.known_steps()
        steps = np.broadcast_to(np.asarray(steps_left, dtype=np.int64), (n,))
        if (steps < 0).any() or (steps > cfg.max_steps).any():
            raise ValueError(f"steps_left must lie in 0..{cfg.max_steps}, got "
                             f"{steps[(steps < 0) | (steps > cfg.max_steps)][0]}")
        return steps

    def action_values(self, states: StateBatch, steps_left=None) -> np.ndarray:
        """``float64[N, 4]``: the objective's value of each action, then optimal play, for the
        steps left (``steps_left``: None = from ``states.steps``, an int, or int[N])."""
        return self._per_state(states, steps_left, 4, "q")

    def _per_state(self, states: StateBatch, steps_left, width: int, ask: str) -> np.ndarray:
        """The plan's method ``ask`` (``q`` or ``follow``) at every state, layout by layout (each
        plan made once per batch), into ``float64[N, width]``."""
        cfg = self.env_config
        steps = self.steps_left(states, steps_left)
        batteries = np.clip(states.known_batteries(cfg.max_battery), 0, cfg.battery_cap)
        out = np.empty((len(states), width))
        counts = states.countdowns
        for i in self._by_layout(states):
            deadlines = {}
            if counts is not None:
                # A deadline as a step count: the steps taken (those the plan reads) plus the
                # steps left before the survivor is lost.
                taken = cfg.max_steps - int(steps[i])
                deadlines = {(int(r), int(c)): taken + int(counts[i, r, c])
                             for r, c in zip(*np.nonzero(counts[i] > 0), strict=True)}
            plan, present = self._plan(states.grids[i], deadlines)
            cell = int(states.rows[i]) * cfg.n_cols + int(states.cols[i])
            out[i] = getattr(plan, ask)(cell, present, int(batteries[i]), int(steps[i]))
        return out

    def act(self, states: StateBatch, steps_left=None) -> np.ndarray:
        return np.argmax(self.action_values(states, steps_left), axis=1).astype(np.int64)

    def value(self, states: StateBatch, steps_left=None) -> np.ndarray:
        """``float64[N]``: the optimal value of each state (0 once terminal or out of steps)."""
        cfg = self.env_config
        q = self.action_values(states, steps_left).max(axis=1)
        over = (~(states.grids == SURVIVOR).any(axis=(1, 2))
                | (states.known_batteries(cfg.max_battery) <= 0))
        return np.where(over, 0.0, q)

    def decode(self, value: float) -> tuple[int, int, float]:
        """``(rescued, sum of steps left at the rescues, return)`` of a rescue-objective value."""
        if self.objective != "rescue":
            raise ValueError("decode reads rescue-objective values; this oracle's objective is "
                             f"{self.objective!r}")
        rescued = round(value / self.big_a)
        rest = value - rescued * self.big_a
        timing = round(rest / self.big_b)
        return rescued, timing, rest - timing * self.big_b

    def outcome(self, states: StateBatch, steps_left=None) -> np.ndarray:
        """``float64[N, 3]``: (rescued, return, steps) of playing the plan greedily from each
        state, as ``predict`` plays it (the rescue count under either objective)."""
        return self._per_state(states, steps_left, 3, "follow")

    def best_value(self, grid, pos, battery=None, steps_left=None) -> tuple[int, float]:
        """``(survivors rescued, return)`` of optimal play from a state (the return objective:
        the rescues of the plan that ``predict`` follows)."""
        cfg = self.env_config
        battery = cfg.max_battery if battery is None else battery
        batch = StateBatch(np.asarray(grid)[None], [pos[0]], [pos[1]], [battery])
        value = float(self.value(batch, steps_left)[0])
        if self.objective == "rescue":
            rescued, _, ret = self.decode(value)
            return rescued, ret
        return int(self.outcome(batch, steps_left)[0, 0]), value

    def learn(self, budget: int, progress: bool = False) -> pd.DataFrame:
        return self.play_greedy(budget, progress)
