"""N DisasterZone worlds stepped in one compiled call, as a Gymnasium ``VectorEnv``.

Each world plays ``dzenv.episode``'s episode (the functions ``DisasterZoneEnv`` calls) and is
observed through ``dzenv.wrappers.egocentric_encode``, the encoder of
``EgocentricObservation``. World ``i`` draws from its own generator, made as Gymnasium makes
``Env.np_random``, so ``reset(seed=s)`` plays exactly the episodes of
``DisasterZoneEnv.reset(seed=s + i)`` followed by resets without a seed, as Gymnasium's
``SyncVectorEnv`` of the ordinary environments does. Nothing here imports an RL library: the
Stable-Baselines3 ``VecEnv`` face is ``agents.sb3_vec``.

Both of Gymnasium 1.x's autoreset modes (``metadata["autoreset_mode"]``):

- ``"next-step"`` (Gymnasium's default, what RLlib's runners assume): the step that ends an
  episode returns its last observation; the world's next ``step`` ignores its action, resets
  it and returns the new episode's first observation with reward 0 and both flags False.
- ``"same-step"`` (what SB3 does and TorchRL requires): the step that ends an episode resets
  the world at once and returns the new episode's first observation; the last one is in
  ``infos["final_obs"][i]`` (``infos["_final_obs"]`` marks which) and the finished step's info
  in ``infos["final_info"]``.

Infos, in Gymnasium's vector form (a dict of arrays, each key ``k`` with a mask ``"_k"``):
every step that ends an episode sets ``infos["episode"]`` for those worlds (``r`` return,
``l`` length, ``t`` seconds since the env was made, ``rescued``, ``survivors``,
``battery_out``), as ``RecordEpisodeStatistics`` does. ``infos="full"`` adds, for every world
at every step, the ordinary environment's info (``agent_pos``, ``battery``,
``survivors_left``, ``hit_obstacle``, ``rescued``, ``steps``); the default ``"episode"``
leaves it out, which is what keeps stepping cheap.
"""

from __future__ import annotations

import time

import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space
from numba import njit, typed

from dzenv.config import EnvConfig
from dzenv.episode import (
    EP_BATTERY,
    EP_COL,
    EP_DEADLINES,
    EP_LEFT,
    EP_LOST,
    EP_ROW,
    EP_START,
    EP_STEPS,
    ep_length,
    make_world,
    rescued_of,
    reset_episode,
    step_draw,
    step_episode,
)
from dzenv.plumbing.params import OneOf, check_int
from dzenv.world import needs_draw
from dzenv.wrappers import (
    check_egocentric_args,
    egocentric_encode,
    egocentric_size,
    egocentric_space,
)

INFO_MODES = ("episode", "full")
AUTORESET_MODES = {"next-step": AutoresetMode.NEXT_STEP, "same-step": AutoresetMode.SAME_STEP}


@njit(cache=True)
def _encode(out, world, grid, ep, view):
    radius, max_steps, time_scalar, time_levels = view
    egocentric_encode(out, grid, ep[EP_ROW], ep[EP_COL], min(ep[EP_BATTERY], world.battery_cap),
                      ep[EP_STEPS], radius, world.max_battery, max_steps, time_scalar,
                      time_levels, ep[EP_DEADLINES:], world.deadline_max)


@njit(cache=True)
def _reset_worlds(world, view, rngs, grids, eps, returns, which, obs):
    for i in range(len(grids)):
        if which[i]:
            reset_episode(world, rngs[i], grids[i], eps[i])
            returns[i] = 0.0
            _encode(obs[i], world, grids[i], eps[i], view)


@njit(cache=True)
def _step_worlds(world, view, same_step, rngs, grids, eps, returns, pending, actions, obs,
                 final_obs, rew, term, trunc, hit, rescued, done, after, stats_r, stats_i):
    """Step every world. ``after`` gets each world's counters after its step (before any
    reset), ``pending`` marks next-step worlds to reset, and a finished episode's return goes
    to ``stats_r`` and its length, rescues and survivors to ``stats_i`` (zeros elsewhere).
    Returns how many episodes ended, or -1 (nothing stepped) if an action is not 0..3."""
    for i in range(len(grids)):
        if actions[i] < 0 or actions[i] > 3:
            return -1
    n_done = 0
    for i in range(len(grids)):
        stats_r[i] = 0.0
        stats_i[i, :] = 0
        if pending[i]:
            pending[i] = False
            reset_episode(world, rngs[i], grids[i], eps[i])
            returns[i] = 0.0
            rew[i], term[i], trunc[i], hit[i], rescued[i] = 0.0, False, False, False, False
            done[i] = False
            after[i, :] = eps[i]
            _encode(obs[i], world, grids[i], eps[i], view)
            continue
        # ``rngs[i]`` only where a step draws: fetching a generator from the list costs.
        u = step_draw(world, rngs[i]) if needs_draw(world) else 0.0
        r, t, tr, h, s = step_episode(world, grids[i], eps[i], actions[i], u)
        returns[i] += r
        rew[i], term[i], trunc[i], hit[i], rescued[i] = r, t, tr, h, s
        done[i] = t or tr
        after[i, :] = eps[i]
        if done[i]:
            n_done += 1
            stats_r[i] = returns[i]
            stats_i[i, 0] = eps[i, EP_STEPS]
            stats_i[i, 1] = rescued_of(eps[i])
            stats_i[i, 2] = eps[i, EP_START]
            stats_i[i, 3] = eps[i, EP_BATTERY] <= 0
            if same_step:
                _encode(final_obs[i], world, grids[i], eps[i], view)
                reset_episode(world, rngs[i], grids[i], eps[i])
                returns[i] = 0.0
            else:
                pending[i] = True
        _encode(obs[i], world, grids[i], eps[i], view)
    return n_done


class DisasterZoneVectorEnv(VectorEnv):
    """``n_envs`` worlds of ``config`` on the egocentric view (``radius``, ``time_scalar``,
    ``time_levels`` as ``EgocentricObservation``), resetting themselves in
    ``autoreset_mode`` ``"next-step"`` (default) or ``"same-step"``:

    >>> import numpy as np
    >>> from dzenv import DisasterZoneEnv, EgocentricObservation, EnvConfig
    >>> venv = DisasterZoneVectorEnv(EnvConfig(), n_envs=4, autoreset_mode="same-step")
    >>> obs, infos = venv.reset(seed=0)
    >>> obs.shape  # 4 planes of 7x7, battery 0..20, battery / 20
    (4, 218)
    >>> single, _ = EgocentricObservation(DisasterZoneEnv()).reset(seed=2)
    >>> bool(np.array_equal(obs[2], single))
    True
    >>> rng = np.random.default_rng(0)
    >>> done = np.zeros(4, dtype=bool)
    >>> while not done.any():
    ...     obs, rewards, terminated, truncated, infos = venv.step(rng.integers(0, 4, size=4))
    ...     done = terminated | truncated
    >>> sorted(infos["episode"]), bool((infos["_final_obs"] == done).all())
    (['battery_out', 'l', 'r', 'rescued', 'survivors', 't'], True)
    """

    metadata = {"render_modes": [], "autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(self, config: EnvConfig, n_envs: int, radius: int = 3,
                 time_scalar: bool = False, time_levels: int = 0, infos: str = "episode",
                 autoreset_mode: str = "next-step"):
        if not isinstance(config, EnvConfig):
            raise ValueError(f"config must be a dzenv.EnvConfig, got {type(config).__name__}")
        check_int("n_envs", n_envs, 1, 1_000_000)
        check_egocentric_args(radius, time_scalar, time_levels)
        OneOf(*INFO_MODES).check("infos", infos)
        OneOf(*AUTORESET_MODES).check("autoreset_mode", autoreset_mode)
        self.config, self.radius = config, int(radius)
        self.time_scalar, self.time_levels = bool(time_scalar), int(time_levels)
        self.full_infos = infos == "full"
        self.autoreset_mode = AUTORESET_MODES[autoreset_mode]
        self.metadata = {**self.metadata, "autoreset_mode": self.autoreset_mode}
        self.render_mode = None
        n, cfg = int(n_envs), config
        self.num_envs = n
        self.single_observation_space = egocentric_space(
            self.radius, cfg.max_battery, cfg.max_steps, cfg.battery_cap, self.time_scalar,
            self.time_levels, cfg.deadline_max)
        self.single_action_space = spaces.Discrete(4)
        self.observation_space = batch_space(self.single_observation_space, n)
        self.action_space = batch_space(self.single_action_space, n)
        dim = egocentric_size(self.radius, cfg.max_battery, cfg.max_steps, self.time_scalar,
                              self.time_levels, cfg.deadline_max)
        self._world = make_world(cfg)
        self._view = (self.radius, int(cfg.step_limit), self.time_scalar, self.time_levels)
        z = np.zeros
        self._grids = z((n, cfg.n_rows, cfg.n_cols), np.int8)
        n_ep = ep_length(cfg.n_rows, cfg.n_cols)
        self._eps, self._after = z((n, n_ep), np.int64), z((n, n_ep), np.int64)
        self._returns, self._stats_r, self._stats_i = z(n), z(n), z((n, 4), np.int64)
        self._done = z(n, np.bool_)
        self._pending = z(n, np.bool_)
        self._obs, self._final_obs = z((n, dim), np.float32), z((n, dim), np.float32)
        self._rew = z(n)
        self._term, self._trunc = z(n, np.bool_), z(n, np.bool_)
        self._hit, self._rescued = z(n, np.bool_), z(n, np.bool_)
        self._generators: list[np.random.Generator | None] = [None] * n
        self._rngs = None
        self._t0 = time.perf_counter()

    @property
    def np_random(self) -> tuple[np.random.Generator, ...]:
        return tuple(self._generators)

    # --- Gymnasium VectorEnv API ---------------------------------------------------------
    def reset(self, *, seed: int | list[int | None] | None = None, options: dict | None = None):
        """Reset every world: ``seed`` an int (world ``i`` gets ``seed + i``), a list of one
        int-or-None per world, or None (each world's generator goes on)."""
        n = self.num_envs
        if seed is None:
            seeds = [None] * n
        elif isinstance(seed, int | np.integer):
            seeds = [int(seed) + i for i in range(n)]
        else:
            seeds = list(seed)
            if len(seeds) != n:
                raise ValueError(f"seed must be an int, None or {n} seeds; got {len(seeds)}")
        for i, s in enumerate(seeds):
            if s is not None or self._generators[i] is None:
                self._generators[i] = seeding.np_random(s)[0]
        self._rngs = typed.List(self._generators)
        self._pending[:] = False
        _reset_worlds(self._world, self._view, self._rngs, self._grids, self._eps,
                      self._returns, np.ones(n, np.bool_), self._obs)
        infos = self._full_info(self._eps, np.zeros(n, bool), np.zeros(n, bool)) \
            if self.full_infos else {}
        return self._obs.copy(), infos

    def step(self, actions):
        n_done = self.step_arrays(actions)
        same_step = self.autoreset_mode == AutoresetMode.SAME_STEP
        infos = {}
        if self.full_infos:
            # Same-step: the top level is each world's state now (a finished world's new
            # episode), the finished step's own info is in final_info (as SyncVectorEnv).
            infos = self._full_info(self._eps if same_step else self._after, self._hit,
                                    self._rescued, reset=self._done if same_step else None)
        if n_done:
            done = self._done.copy()
            s = self._stats_i
            infos["episode"] = {
                "r": self._stats_r.copy(), "l": s[:, 0].copy(), "t": np.full(
                    self.num_envs, self.elapsed()),
                "rescued": s[:, 1].copy(), "survivors": s[:, 2].copy(),
                "battery_out": s[:, 3].astype(bool)}
            infos["_episode"] = done
            if same_step:
                final = np.full(self.num_envs, None, dtype=object)
                for i in np.flatnonzero(done):
                    final[i] = self._final_obs[i].copy()
                infos["final_obs"], infos["_final_obs"] = final, done
                infos["final_info"] = self._full_info(self._after, self._hit, self._rescued) \
                    if self.full_infos else {"survivors_left": self._after[:, EP_LEFT].copy(),
                                             "_survivors_left": done}
                infos["_final_info"] = done
        return self._obs.copy(), self._rew.copy(), self._term.copy(), self._trunc.copy(), infos

    def step_arrays(self, actions) -> int:
        """The step without Gymnasium's info dict, for adapters (``agents.sb3_vec``): returns
        how many episodes ended and leaves the results in the env's own buffers, valid until
        the next step: ``obs_buf``, ``rewards_buf``, ``terminated_buf``, ``truncated_buf``,
        ``done_buf``, ``final_obs_buf`` (same-step), ``after_buf`` (counters after the step, as
        ``dzenv.episode``'s ``ep``) and ``episode_buf`` (return; length, rescued, survivors,
        battery ran out)."""
        if self._rngs is None:
            raise RuntimeError("call reset() before step()")
        actions = np.asarray(actions)
        n_done = -1
        if actions.shape == (self.num_envs,) and actions.dtype.kind in "iu":
            n_done = _step_worlds(
                self._world, self._view, self.autoreset_mode == AutoresetMode.SAME_STEP,
                self._rngs, self._grids, self._eps, self._returns, self._pending,
                actions.astype(np.int64, copy=False), self._obs, self._final_obs, self._rew,
                self._term, self._trunc, self._hit, self._rescued, self._done, self._after,
                self._stats_r, self._stats_i)
        if n_done < 0:
            raise ValueError(f"actions must be {self.num_envs} integers 0..3 (Up, Down, Left, "
                             f"Right); got {actions!r}")
        return n_done

    @property
    def obs_buf(self):
        return self._obs

    @property
    def rewards_buf(self):
        return self._rew

    @property
    def terminated_buf(self):
        return self._term

    @property
    def truncated_buf(self):
        return self._trunc

    @property
    def done_buf(self):
        return self._done

    @property
    def final_obs_buf(self):
        return self._final_obs

    @property
    def after_buf(self):
        return self._after

    @property
    def episode_buf(self):
        return self._stats_r, self._stats_i

    def elapsed(self) -> float:
        """Seconds since the env was made (``episode["t"]``, as Monitor's)."""
        return round(time.perf_counter() - self._t0, 6)

    def _full_info(self, eps, hit, rescued, reset=None) -> dict:
        """The ordinary environment's info for every world, from counters ``eps``; worlds in
        ``reset`` read as just reset (no hit, no rescue)."""
        n = self.num_envs
        hit, rescued = hit.copy(), rescued.copy()
        if reset is not None:
            hit[reset] = rescued[reset] = False
        info = {"agent_pos": eps[:, [EP_ROW, EP_COL]].copy(), "battery": eps[:, EP_BATTERY].copy(),
                "survivors_left": eps[:, EP_LEFT].copy(),
                "survivors_lost": eps[:, EP_LOST].copy(), "hit_obstacle": hit,
                "rescued": rescued, "steps": eps[:, EP_STEPS].copy()}
        for key in list(info):
            info["_" + key] = np.ones(n, dtype=bool)
        return info

    def close_extras(self, **kwargs) -> None:
        pass
