"""Observation views, as Minigrid ships them: wrap the base environment for the learner at hand.

- ``FlatObservation``: one-hot grid, one-hot agent cell, battery; for neural agents.
- ``SymbolicObservation``: the named features of ``dzenv.features``; for rule extraction.
- ``StateKeyObservation``: one packed integer per Markov state; for tabular agents.
- ``EgocentricObservation``: an agent-centred window of cell-type planes, battery and
  (optionally) time left; for neural agents that must carry over to unseen layouts.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from numba import njit

from dzenv.config import NO_STEP_LIMIT
from dzenv.episode import NO_DEADLINES, deadlines_of
from dzenv.features import BATTERY_LABELS, FEATURES, Feature, battery_level, symbolic_features
from dzenv.keys import key_space_size, pack_key
from dzenv.plumbing.params import Int, OneOf
from dzenv.world import CHARGER, OBSTACLE, SURVIVOR


def flat_size(n_rows: int, n_cols: int, max_battery: int, deadline_max: int = 0) -> int:
    n_cells = n_rows * n_cols
    return 4 * n_cells + n_cells + max_battery + 2 + (n_cells if deadline_max > 0 else 0)


def flat_encode(grid, agent_pos, battery, max_battery, countdown=None,
                deadline_max: int = 0) -> np.ndarray:
    """Grid one-hot (4 codes per cell), agent cell one-hot, battery one-hot over
    0..max_battery (clipped) and battery / max_battery (above 1 only under thesis rules); where
    survivors have deadlines (``deadline_max > 0``), then each cell's countdown /
    ``deadline_max`` (0 where no survivor waits)."""
    n_rows, n_cols = grid.shape
    n_cells = n_rows * n_cols
    out = np.zeros(flat_size(n_rows, n_cols, max_battery, deadline_max), dtype=np.float32)
    out[np.arange(n_cells) * 4 + grid.ravel().astype(np.int64)] = 1.0
    out[4 * n_cells + agent_pos[0] * n_cols + agent_pos[1]] = 1.0
    out[5 * n_cells + min(max(int(battery), 0), max_battery)] = 1.0
    top = 5 * n_cells + max_battery + 1
    out[top] = battery / max_battery
    if deadline_max > 0:
        if countdown is not None:
            out[top + 1:] = np.asarray(countdown).ravel() / deadline_max
    return out


class FlatObservation(gym.ObservationWrapper, gym.utils.RecordConstructorArgs):
    r"""A ``float32`` vector for neural agents; see ``flat_encode`` for its layout.

    >>> import dzenv
    >>> env = FlatObservation(dzenv.DisasterZoneEnv(layout="A S\n. C", max_battery=10))
    >>> obs, _ = env.reset(seed=0)
    >>> obs.shape  # 4 cells x 4 codes, 4 agent cells, battery 0..10, battery / 10
    (32,)
    >>> obs[:16].reshape(4, 4).argmax(axis=1).tolist(), obs[16:20].tolist(), float(obs[-1])
    ([0, 2, 0, 3], [1.0, 0.0, 0.0, 0.0], 1.0)
    """

    def __init__(self, env: gym.Env):
        gym.utils.RecordConstructorArgs.__init__(self)
        super().__init__(env)
        cfg = env.unwrapped.config
        n = flat_size(cfg.n_rows, cfg.n_cols, cfg.max_battery, cfg.deadline_max)
        high = np.ones(n, dtype=np.float32)
        high[5 * cfg.n_rows * cfg.n_cols + cfg.max_battery + 1] = \
            cfg.battery_cap / cfg.max_battery
        self.observation_space = spaces.Box(np.zeros(n, np.float32), high, dtype=np.float32)

    def observation(self, obs):
        cfg = self.env.unwrapped.config
        return flat_encode(obs["grid"], obs["agent"], int(obs["battery"][0]), cfg.max_battery,
                           obs.get("countdown"), cfg.deadline_max)


# The symbolic view's extra feature where survivors have deadlines (perceived: a gauge).
COUNTDOWN_FEATURE = Feature("countdown", ("none",) + BATTERY_LABELS)


def countdown_level(countdown, deadline_max: int) -> int:
    """``COUNTDOWN_FEATURE``'s value: the most urgent survivor's steps left as a fraction of
    ``deadline_max``, in the battery's four levels after ``none`` (no survivor waits)."""
    waiting = np.asarray(countdown)[np.asarray(countdown) > 0]
    return 0 if waiting.size == 0 else 1 + int(battery_level(int(waiting.min()), deadline_max))


class SymbolicObservation(gym.ObservationWrapper, gym.utils.RecordConstructorArgs):
    r"""``MultiDiscrete`` features; ``feature_names`` and ``value_labels`` say what each means.
    Where survivors have deadlines a last feature, ``countdown`` (``COUNTDOWN_FEATURE``),
    follows the rules' vocabulary.

    >>> import dzenv
    >>> env = SymbolicObservation(dzenv.DisasterZoneEnv(layout="A S\n. C", max_battery=10))
    >>> obs, _ = env.reset(seed=0)
    >>> for name, labels, value in zip(env.feature_names, env.value_labels, obs):
    ...     print(name, labels[value])
    up wall
    down empty
    left wall
    right survivor
    here empty
    survivor right
    charger down
    battery high
    survivor_path right
    charger_path down
    """

    def __init__(self, env: gym.Env):
        gym.utils.RecordConstructorArgs.__init__(self)
        super().__init__(env)
        features = FEATURES + ((COUNTDOWN_FEATURE,) if env.unwrapped.config.deadlines else ())
        self.feature_names = tuple(f.name for f in features)
        self.value_labels = tuple(f.values for f in features)
        self.observation_space = spaces.MultiDiscrete([len(f.values) for f in features])

    def observation(self, obs):
        agent = obs["agent"]
        cfg = self.env.unwrapped.config
        out = symbolic_features(obs["grid"], int(agent[0]), int(agent[1]),
                                int(obs["battery"][0]), cfg.max_battery)
        if cfg.deadlines:
            out = np.append(out, countdown_level(obs["countdown"], cfg.deadline_max))
        return out


class StateKeyObservation(gym.ObservationWrapper, gym.utils.RecordConstructorArgs):
    r"""A ``Discrete`` packed key of (grid, agent cell, battery); see ``dzenv.keys``.

    ``with_battery=False`` drops the battery from the key, as the thesis's Q-table did.

    >>> import dzenv
    >>> from dzenv.keys import unpack_key
    >>> env = StateKeyObservation(dzenv.DisasterZoneEnv(layout="A S\n. C", max_battery=10))
    >>> env.observation_space  # 4**4 grids x 4 agent cells x 11 batteries
    Discrete(11264)
    >>> key, _ = env.reset(seed=0)
    >>> grid, row, col, battery = unpack_key(key, 2, 2, env.n_battery)
    >>> grid.tolist(), int(row), int(col), int(battery)
    ([[0, 2], [0, 3]], 0, 0, 10)
    >>> StateKeyObservation(env.unwrapped, with_battery=False).observation_space
    Discrete(1024)
    """

    def __init__(self, env: gym.Env, with_battery: bool = True):
        gym.utils.RecordConstructorArgs.__init__(self, with_battery=with_battery)
        super().__init__(env)
        cfg = env.unwrapped.config
        if cfg.deadlines:
            raise ValueError("the state-key view packs grid, cell and battery and has no room "
                             "for survivor deadlines; use the symbolic, flat or egocentric view")
        self.n_battery = cfg.battery_cap + 1 if with_battery else 1
        self.observation_space = spaces.Discrete(
            key_space_size(cfg.n_rows, cfg.n_cols, self.n_battery)
        )

    def observation(self, obs):
        agent = obs["agent"]
        return int(pack_key(obs["grid"], int(agent[0]), int(agent[1]),
                            int(obs["battery"][0]), self.n_battery))


# --- the egocentric view -------------------------------------------------------------------
# One compiled encoder serves the wrapper, the vector environment (inside its compiled step)
# and the agents' StateBatch path, so the three cannot drift apart.


def egocentric_size(radius: int, max_battery: int, max_steps: int | None,
                    time_scalar: bool = False, time_levels: int = 0,
                    deadline_max: int = 0) -> int:
    """Length of the egocentric observation; time features count only with a step limit, the
    countdown plane only where survivors have deadlines (``deadline_max > 0``)."""
    width = 2 * radius + 1
    n_time = 0 if max_steps is None else int(bool(time_scalar)) + int(time_levels)
    return (4 + int(deadline_max > 0)) * width * width + max_battery + 2 + n_time


@njit(cache=True)
def egocentric_encode(out, grid, row, col, battery, steps, radius, max_battery, max_steps,
                      time_scalar, time_levels, deadlines, deadline_max):
    """Write the egocentric observation of one state into ``out`` (float32, zeroed here).

    Planes (each ``(2r+1)**2``, row-major, centred on the agent): obstacle, survivor, charger,
    off-grid. Then battery one-hot over 0..max_battery (clipped), battery / max_battery (above
    1 only under thesis rules), and with ``max_steps > 0``: steps_left / max_steps if
    ``time_scalar``, then a one-hot of ``time_levels`` equal bands of the steps left (lowest
    band first). ``max_steps <= 0`` means no step limit: no time features. Where survivors
    have deadlines (``deadline_max > 0``; ``deadlines`` the cells' deadlines as step counts, 0
    where none, as ``dzenv.episode`` keeps them), a last window plane: each survivor's steps
    left before it is lost / ``deadline_max``.
    """
    out[:] = 0.0
    n_rows, n_cols = grid.shape
    width = 2 * radius + 1
    area = width * width
    for dr in range(-radius, radius + 1):
        r = row + dr
        for dc in range(-radius, radius + 1):
            c = col + dc
            k = (dr + radius) * width + (dc + radius)
            if r < 0 or r >= n_rows or c < 0 or c >= n_cols:
                out[3 * area + k] = 1.0
                continue
            v = grid[r, c]
            if v == OBSTACLE:
                out[k] = 1.0
            elif v == SURVIVOR:
                out[area + k] = 1.0
            elif v == CHARGER:
                out[2 * area + k] = 1.0
    base = 4 * area
    b = min(max(battery, 0), max_battery)
    out[base + b] = 1.0
    out[base + max_battery + 1] = battery / max_battery
    base += max_battery + 2
    if max_steps > 0:
        left = min(max(max_steps - steps, 0), max_steps)
        if time_scalar:
            out[base] = left / max_steps
            base += 1
        if time_levels > 0:
            out[base + min(left * time_levels // max_steps, time_levels - 1)] = 1.0
            base += time_levels
    if deadline_max > 0:
        for dr in range(-radius, radius + 1):
            r = row + dr
            for dc in range(-radius, radius + 1):
                c = col + dc
                if 0 <= r < n_rows and 0 <= c < n_cols:
                    d = deadlines[r * n_cols + c]
                    if d > steps and grid[r, c] == SURVIVOR:
                        out[base + (dr + radius) * width + (dc + radius)] = \
                            (d - steps) / deadline_max


@njit(cache=True)
def egocentric_encode_batch(grids, rows, cols, batteries, steps, radius, max_battery,
                            max_steps, time_scalar, time_levels, out, deadlines, deadline_max):
    for i in range(len(grids)):
        egocentric_encode(out[i], grids[i], rows[i], cols[i], batteries[i], steps[i], radius,
                          max_battery, max_steps, time_scalar, time_levels, deadlines[i],
                          deadline_max)
    return out


def egocentric_states(states, radius: int, max_battery: int, max_steps: int | None,
                      time_scalar: bool = False, time_levels: int = 0,
                      deadline_max: int = 0) -> np.ndarray:
    """``float32[N, D]`` egocentric observations of a ``dzenv.batch.StateBatch`` (unknown
    battery read as full, unknown steps as the start of an episode; the countdown plane where
    ``deadline_max > 0``, from ``states.countdowns``)."""
    n = egocentric_size(radius, max_battery, max_steps, time_scalar, time_levels, deadline_max)
    out = np.zeros((len(states), n), dtype=np.float32)
    if len(states):
        egocentric_encode_batch(states.grids, states.rows, states.cols,
                                states.known_batteries(max_battery), states.known_steps(),
                                radius, max_battery,
                                NO_STEP_LIMIT if max_steps is None else max_steps,
                                bool(time_scalar), int(time_levels), out,
                                states.deadline_cells(), int(deadline_max))
    return out


def egocentric_space(radius: int, max_battery: int, max_steps: int | None, battery_cap: int,
                     time_scalar: bool = False, time_levels: int = 0,
                     deadline_max: int = 0) -> spaces.Box:
    n = egocentric_size(radius, max_battery, max_steps, time_scalar, time_levels, deadline_max)
    high = np.ones(n, dtype=np.float32)
    high[4 * (2 * radius + 1) ** 2 + max_battery + 1] = battery_cap / max_battery
    return spaces.Box(np.zeros(n, np.float32), high, dtype=np.float32)


# What the egocentric view's arguments may hold: checked here for the wrapper and the vector
# env, and declared by the agents that train on the view.
EGOCENTRIC_CONSTRAINTS = {"radius": Int(1, 64), "time_scalar": OneOf(True, False),
                          "time_levels": Int(0, 1000)}


def check_egocentric_args(radius, time_scalar, time_levels) -> None:
    for (name, constraint), value in zip(EGOCENTRIC_CONSTRAINTS.items(),
                                         (radius, time_scalar, time_levels), strict=True):
        constraint.check(name, value)


class EgocentricObservation(gym.ObservationWrapper, gym.utils.RecordConstructorArgs):
    r"""The agent-centred window (``radius`` 3: 7x7, the whole of a 4x4 grid from any cell).

    Time features (``time_scalar``, ``time_levels``) read ``env.unwrapped.steps_taken`` and
    are left out when the environment has no step limit. See ``egocentric_encode``.

    >>> import dzenv
    >>> base = dzenv.DisasterZoneEnv(layout="A S\n. C", max_battery=10, max_steps=20)
    >>> env = EgocentricObservation(base, radius=1, time_scalar=True)
    >>> obs, _ = env.reset(seed=0)
    >>> obs.shape  # 4 planes of 3x3, battery 0..10, battery / 10, steps left / 20
    (49,)
    >>> obs[9:18].reshape(3, 3).astype(int).tolist()  # the survivor plane, agent in the centre
    [[0, 0, 0], [0, 0, 1], [0, 0, 0]]
    >>> obs[27:36].reshape(3, 3).astype(int).tolist()  # the off-grid plane
    [[1, 1, 1], [1, 0, 0], [1, 0, 0]]
    >>> obs, *_ = env.step(1)  # Down: one step of 20 taken
    >>> round(float(obs[-1]), 2)
    0.95
    """

    def __init__(self, env: gym.Env, radius: int = 3, time_scalar: bool = False,
                 time_levels: int = 0):
        check_egocentric_args(radius, time_scalar, time_levels)
        gym.utils.RecordConstructorArgs.__init__(self, radius=radius, time_scalar=time_scalar,
                                                 time_levels=time_levels)
        super().__init__(env)
        cfg = env.unwrapped.config
        self.radius, self.time_scalar, self.time_levels = int(radius), bool(time_scalar), \
            int(time_levels)
        self.observation_space = egocentric_space(self.radius, cfg.max_battery, cfg.max_steps,
                                                  cfg.battery_cap, self.time_scalar,
                                                  self.time_levels, cfg.deadline_max)

    def observation(self, obs):
        cfg = self.env.unwrapped.config
        out = np.empty(self.observation_space.shape[0], dtype=np.float32)
        egocentric_encode(out, obs["grid"], int(obs["agent"][0]), int(obs["agent"][1]),
                          int(obs["battery"][0]), int(self.env.unwrapped.steps_taken),
                          self.radius, cfg.max_battery, cfg.step_limit, self.time_scalar,
                          self.time_levels, *self._deadlines(obs))
        return out

    def _deadlines(self, obs):
        if "countdown" not in obs:
            return NO_DEADLINES, 0
        steps = int(self.env.unwrapped.steps_taken)
        return deadlines_of(obs["countdown"], steps).ravel(), \
            self.env.unwrapped.config.deadline_max
