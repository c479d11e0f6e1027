"""N DisasterZone worlds stepped in one compiled call, as a Stable-Baselines3 ``VecEnv``.

The rules are ``dzenv.world``'s (``step_world``, ``is_terminal``, ``sample_layout``) and the
observation is ``dzenv.wrappers.egocentric_encode``: the same compiled functions the
Gymnasium environment and ``EgocentricObservation`` use. World ``i`` draws its layouts from its
own generator, made as Gymnasium makes ``Env.np_random`` (``seeding.np_random``), so with
``seed(s)`` it plays exactly the layouts of ``DisasterZoneEnv.reset(seed=s + i)`` followed by
auto-resets without a seed, as ``DummyVecEnv`` of the ordinary environments does.

Auto-reset follows SB3: a finished world's last observation is in
``infos[i]["terminal_observation"]`` and the returned observation is the new episode's;
``infos[i]["TimeLimit.truncated"]`` marks a time limit. Every finished episode also gets
``infos[i]["episode"]`` (Monitor's ``r``, ``l``, ``t`` plus ``rescued``, ``survivors`` and
``battery_out``) and ``survivors_left``. ``infos="full"`` adds the ordinary environment's
per-step info to every world at every step (``agent_pos``, ``battery``, ``survivors_left``,
``hit_obstacle``, ``rescued``, ``steps``); the default ``"episode"`` leaves the other worlds'
dicts empty, which is what keeps stepping cheap.
"""

from __future__ import annotations

import time

import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding
from numba import njit, typed
from stable_baselines3.common.vec_env import VecEnv

from dzenv.config import EnvConfig
from dzenv.layout import parse_map
from dzenv.params import check_int
from dzenv.world import is_terminal, sample_layout, step_world
from dzenv.wrappers import (
    check_egocentric_args,
    egocentric_encode,
    egocentric_size,
    egocentric_space,
)

INFO_MODES = ("episode", "full")


@njit(cache=True)
def _reset_world(i, rngs, grids, rows, cols, batteries, steps, left, starts, returns, fixed,
                 fixed_grid, fixed_row, fixed_col, n_obstacles, n_survivors, n_chargers, corner,
                 max_battery):
    if fixed:
        grids[i, :, :] = fixed_grid
        rows[i], cols[i] = fixed_row, fixed_col
    else:
        n_rows, n_cols = grids.shape[1], grids.shape[2]
        grid, r, c = sample_layout(rngs[i], n_rows, n_cols, n_obstacles, n_survivors,
                                   n_chargers, corner)
        grids[i, :, :] = grid
        rows[i], cols[i] = r, c
    n = 0
    for v in grids[i].ravel():
        if v == 2:
            n += 1
    batteries[i] = max_battery
    steps[i] = 0
    left[i] = n
    starts[i] = n
    returns[i] = 0.0


@njit(cache=True)
def _reset_all(which, rngs, grids, rows, cols, batteries, steps, left, starts, returns, fixed,
               fixed_grid, fixed_row, fixed_col, n_obstacles, n_survivors, n_chargers, corner,
               max_battery, battery_cap, radius, max_steps, time_scalar, time_levels, obs):
    for i in range(len(grids)):
        if which[i]:
            _reset_world(i, rngs, grids, rows, cols, batteries, steps, left, starts, returns,
                         fixed, fixed_grid, fixed_row, fixed_col, n_obstacles, n_survivors,
                         n_chargers, corner, max_battery)
            egocentric_encode(obs[i], grids[i], rows[i], cols[i], min(batteries[i], battery_cap),
                              steps[i], radius, max_battery, max_steps, time_scalar, time_levels)


@njit(cache=True)
def _step_all(actions, rngs, grids, rows, cols, batteries, steps, left, starts, returns, fixed,
              fixed_grid, fixed_row, fixed_col, n_obstacles, n_survivors, n_chargers, corner,
              max_battery, battery_cap, thesis, rewards, step_limit, radius, max_steps,
              time_scalar, time_levels, obs, terminal_obs, rew, term, trunc, hit, rescued,
              out_row, out_col, out_battery, out_left, out_steps, ep_return, ep_rescued,
              ep_survivors):
    for i in range(len(grids)):
        r, c, b, reward, h, s = step_world(grids[i], rows[i], cols[i], batteries[i], actions[i],
                                           max_battery, thesis, rewards)
        rows[i], cols[i], batteries[i] = r, c, b
        steps[i] += 1
        if s:
            left[i] -= 1
        returns[i] += reward
        rew[i] = reward
        hit[i], rescued[i] = h, s
        term[i] = is_terminal(left[i], b)
        trunc[i] = steps[i] >= step_limit
        out_row[i], out_col[i], out_battery[i] = r, c, b
        out_left[i], out_steps[i] = left[i], steps[i]
        if term[i] or trunc[i]:
            egocentric_encode(terminal_obs[i], grids[i], r, c, min(b, battery_cap), steps[i],
                              radius, max_battery, max_steps, time_scalar, time_levels)
            ep_return[i], ep_rescued[i], ep_survivors[i] = returns[i], starts[i] - left[i], \
                starts[i]
            _reset_world(i, rngs, grids, rows, cols, batteries, steps, left, starts, returns,
                         fixed, fixed_grid, fixed_row, fixed_col, n_obstacles, n_survivors,
                         n_chargers, corner, max_battery)
        egocentric_encode(obs[i], grids[i], rows[i], cols[i], min(batteries[i], battery_cap),
                          steps[i], radius, max_battery, max_steps, time_scalar, time_levels)


class DisasterZoneVecEnv(VecEnv):
    """``n_envs`` worlds of ``config`` on the egocentric view (``radius``, ``time_scalar``,
    ``time_levels`` as ``EgocentricObservation``).

    World ``i`` after ``seed(s)`` starts as ``DisasterZoneEnv().reset(seed=s + i)`` does, and
    finished worlds reset themselves (SB3's auto-reset):

    >>> import numpy as np
    >>> from dzenv import DisasterZoneEnv, EgocentricObservation, EnvConfig
    >>> venv = DisasterZoneVecEnv(EnvConfig(), n_envs=4)
    >>> venv.seed(0)
    [0, 1, 2, 3]
    >>> obs = venv.reset()
    >>> obs.shape  # 4 planes of 7x7, battery 0..20, battery / 20
    (4, 218)
    >>> single, _ = EgocentricObservation(DisasterZoneEnv()).reset(seed=2)
    >>> bool(np.array_equal(obs[2], single))
    True
    >>> rng = np.random.default_rng(0)
    >>> dones = np.zeros(4, dtype=bool)
    >>> while not dones.any():
    ...     obs, rewards, dones, infos = venv.step(rng.integers(0, 4, size=4))
    >>> sorted(infos[int(np.flatnonzero(dones)[0])]["episode"])
    ['battery_out', 'l', 'r', 'rescued', 'survivors', 't']
    """

    def __init__(self, config: EnvConfig, n_envs: int, radius: int = 3,
                 time_scalar: bool = False, time_levels: int = 0, infos: str = "episode"):
        if not isinstance(config, EnvConfig):
            raise ValueError(f"config must be a dzenv.EnvConfig, got {type(config).__name__}")
        check_int("n_envs", n_envs, 1, 1_000_000)
        check_egocentric_args(radius, time_scalar, time_levels)
        if infos not in INFO_MODES:
            raise ValueError(f"infos must be one of {', '.join(INFO_MODES)}; got {infos!r}")
        self.config, self.radius = config, int(radius)
        self.time_scalar, self.time_levels = bool(time_scalar), int(time_levels)
        self.full_infos = infos == "full"
        self.render_mode = None
        n, cfg = int(n_envs), config
        super().__init__(n, egocentric_space(self.radius, cfg.max_battery, cfg.max_steps,
                                             cfg.battery_cap, self.time_scalar,
                                             self.time_levels), spaces.Discrete(4))
        dim = egocentric_size(self.radius, cfg.max_battery, cfg.max_steps, self.time_scalar,
                              self.time_levels)
        if cfg.layout is not None:
            grid, (r, c) = parse_map(cfg.layout)
            self._fixed = (True, grid.astype(np.int8), int(r), int(c))
        else:
            self._fixed = (False, np.zeros((cfg.n_rows, cfg.n_cols), np.int8), 0, 0)
        z = np.zeros
        self._grids = z((n, cfg.n_rows, cfg.n_cols), np.int8)
        self._rows, self._cols = z(n, np.int64), z(n, np.int64)
        self._batteries, self._steps = z(n, np.int64), z(n, np.int64)
        self._left, self._starts, self._returns = z(n, np.int64), z(n, np.int64), z(n)
        self._obs, self._terminal_obs = z((n, dim), np.float32), z((n, dim), np.float32)
        self._rew = z(n, np.float32)
        self._term, self._trunc = z(n, np.bool_), z(n, np.bool_)
        self._hit, self._rescued = z(n, np.bool_), z(n, np.bool_)
        self._out = [z(n, np.int64) for _ in range(5)]  # row, col, battery, left, steps
        self._ep_return, self._ep_rescued, self._ep_survivors = z(n), z(n, np.int64), \
            z(n, np.int64)
        self._generators: list[np.random.Generator | None] = [None] * n
        self._rngs = None
        self._actions = None
        self._started = False
        self._t0 = time.perf_counter()

    # --- the compiled calls' shared arguments ----------------------------------------------
    def _world_args(self):
        cfg = self.config
        fixed, fgrid, frow, fcol = self._fixed
        return (self._rngs, self._grids, self._rows, self._cols, self._batteries, self._steps,
                self._left, self._starts, self._returns, fixed, fgrid, frow, fcol,
                cfg.n_obstacles, cfg.n_survivors, cfg.n_chargers, cfg.corner, cfg.max_battery)

    def _view_args(self):
        cfg = self.config
        return (self.radius, 0 if cfg.max_steps is None else cfg.max_steps, self.time_scalar,
                self.time_levels)

    # --- VecEnv API ------------------------------------------------------------------------
    def reset(self):
        for i, seed in enumerate(self._seeds):
            if seed is not None or self._generators[i] is None:
                self._generators[i] = seeding.np_random(seed)[0]
        self._rngs = typed.List(self._generators)
        cfg = self.config
        _reset_all(np.ones(self.num_envs, np.bool_), *self._world_args(), cfg.battery_cap,
                   *self._view_args(), self._obs)
        self._reset_seeds()
        self._reset_options()
        self._started = True
        self.reset_infos = [self._step_info(i) for i in range(self.num_envs)] \
            if self.full_infos else [{} for _ in range(self.num_envs)]
        return self._obs.copy()

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = actions

    def step_wait(self):
        if not self._started:
            raise RuntimeError("call reset() before step()")
        actions = np.asarray(self._actions)
        if actions.shape != (self.num_envs,) or not np.issubdtype(actions.dtype, np.integer) \
                or ((actions < 0) | (actions > 3)).any():
            raise ValueError(f"actions must be {self.num_envs} integers 0..3 (Up, Down, Left, "
                             f"Right); got {actions!r}")
        cfg = self.config
        _step_all(actions.astype(np.int64), *self._world_args(), cfg.battery_cap, cfg.thesis,
                  cfg.rewards, cfg.step_limit, *self._view_args(), self._obs,
                  self._terminal_obs, self._rew, self._term, self._trunc, self._hit,
                  self._rescued, *self._out, self._ep_return, self._ep_rescued,
                  self._ep_survivors)
        dones = self._term | self._trunc
        if self.full_infos:
            infos = [self._step_info(i, after_step=True) for i in range(self.num_envs)]
            for i, info in enumerate(infos):
                info["TimeLimit.truncated"] = bool(self._trunc[i] and not self._term[i])
        else:
            infos = [{} for _ in range(self.num_envs)]
        for i in np.flatnonzero(dones):
            info = infos[i]
            if not self.full_infos:
                info["TimeLimit.truncated"] = bool(self._trunc[i] and not self._term[i])
                info["survivors_left"] = int(self._out[3][i])
            info["terminal_observation"] = self._terminal_obs[i].copy()
            info["episode"] = {
                "r": float(self._ep_return[i]), "l": int(self._out[4][i]),
                "t": round(time.perf_counter() - self._t0, 6),
                "rescued": int(self._ep_rescued[i]), "survivors": int(self._ep_survivors[i]),
                "battery_out": bool(self._out[2][i] <= 0),
            }
            if self.full_infos:
                self.reset_infos[i] = self._step_info(i)
        return self._obs.copy(), self._rew.copy(), dones, infos

    def _step_info(self, i: int, after_step: bool = False) -> dict:
        """The ordinary environment's info: after a step (the state before any auto-reset) or
        after a reset (the new episode's)."""
        if after_step:
            row, col, battery, left, steps = (int(a[i]) for a in self._out)
            return {"agent_pos": (row, col), "battery": battery, "survivors_left": left,
                    "hit_obstacle": bool(self._hit[i]), "rescued": bool(self._rescued[i]),
                    "steps": steps}
        return {"agent_pos": (int(self._rows[i]), int(self._cols[i])),
                "battery": int(self._batteries[i]), "survivors_left": int(self._left[i]),
                "hit_obstacle": False, "rescued": False, "steps": int(self._steps[i])}

    def close(self) -> None:
        pass

    def _indices(self, indices) -> list[int]:
        if indices is None:
            return list(range(self.num_envs))
        if isinstance(indices, int):
            return [indices]
        return list(indices)

    def get_attr(self, attr_name, indices=None):
        # Every world shares the one configuration; the attributes are the vector env's own.
        if attr_name in ("render_mode", "config", "radius", "time_scalar", "time_levels"):
            return [getattr(self, attr_name)] * len(self._indices(indices))
        raise AttributeError(f"DisasterZoneVecEnv worlds have no attribute {attr_name!r}")

    def set_attr(self, attr_name, value, indices=None) -> None:
        raise AttributeError(f"DisasterZoneVecEnv worlds cannot set {attr_name!r}: they are "
                             f"arrays, not objects")

    def env_method(self, method_name, *method_args, indices=None, **method_kwargs):
        raise AttributeError(f"DisasterZoneVecEnv worlds have no method {method_name!r}")

    def env_is_wrapped(self, wrapper_class, indices=None):
        return [False] * len(self._indices(indices))

    def get_images(self):
        raise NotImplementedError("DisasterZoneVecEnv does not render")
