"""The Gymnasium environment: a thin shell around ``dzenv.world``."""

from __future__ import annotations

from dataclasses import dataclass

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from dzenv.config import EnvConfig
from dzenv.episode import (
    EP_BATTERY,
    EP_COL,
    EP_DEADLINES,
    EP_LEFT,
    EP_LOST,
    EP_ROW,
    EP_STEPS,
    countdown_of,
    deadlines_of,
    ep_length,
    make_world,
    pack_world,
    reset_episode,
    start_episode,
    step_packed,
)
from dzenv.layout import format_grid
from dzenv.render import render_rgb
from dzenv.world import SURVIVOR, needs_draw


@dataclass
class DZState:
    """Everything that determines the future: grid, agent position, battery, steps taken and,
    where survivors have deadlines, each one's countdown (steps left before it is lost; 0
    where there is no survivor with a deadline)."""

    grid: np.ndarray
    agent_pos: tuple[int, int]
    battery: int
    steps: int = 0
    countdown: np.ndarray | None = None

    def copy(self) -> DZState:
        return DZState(self.grid.copy(), self.agent_pos, self.battery, self.steps,
                       None if self.countdown is None else self.countdown.copy())


class DisasterZoneEnv(gym.Env):
    r"""Search and rescue on a grid: rescue every survivor before the battery runs out.

    ## Description
    A rescue robot moves on an ``n_rows x n_cols`` grid whose cells are empty, obstacles
    (debris), survivors or chargers. It rescues a survivor by stepping onto the survivor's
    cell, which then becomes empty. Every step costs one unit of battery, except a step that
    ends on a charger, which adds three. The episode is won when nobody is left to rescue and
    lost when the battery runs out.

    The rules are written once, as compiled functions on plain arrays: the step in
    ``dzenv.world`` and the episode around it (reset, termination, truncation, counters) in
    ``dzenv.episode``. This class is a thin Gymnasium shell around ``dzenv.episode``, and the
    vector environment, the compiled tabular learner and the two-level agent call the very same
    functions. Two rule sets exist, chosen by ``rules`` (see Version History).

    Grid codes (``dzenv.world``): 0 empty, 1 obstacle, 2 survivor, 3 charger. The agent is not
    stored in the grid; its position travels beside it. Map strings (``layout``,
    ``dzenv.layout.parse_map``) write the codes as ``.`` ``X`` ``S`` ``C`` and the agent's
    start as ``A`` (on an empty cell).

    ## Action Space
    ``Discrete(4)``, in the thesis's order:

    - 0: Up (row - 1)
    - 1: Down (row + 1)
    - 2: Left (column - 1)
    - 3: Right (column + 1)

    Python ints, NumPy integers and 0-d integer arrays are accepted; any other action raises
    ``ValueError``, and ``step`` before ``reset`` raises ``RuntimeError``. A move off the grid
    leaves the agent where it is and counts as entering its own cell. A move into an obstacle
    sets ``info["hit_obstacle"]``; under ``"v1"`` the agent stays where it is, under
    ``"thesis"`` it moves onto the obstacle cell, which stays an obstacle.

    ## Observation Space
    A ``Dict``:

    - ``"grid"``: ``Box(0, 3, (n_rows, n_cols), int8)``, the grid codes (rescued survivors'
      cells read 0).
    - ``"agent"``: ``Box([0, 0], [n_rows - 1, n_cols - 1], (2,), int64)``, the agent's
      (row, column).
    - ``"battery"``: ``Box(0, battery_cap, (1,), int64)``, the battery after the last step.
      ``battery_cap`` (``EnvConfig.battery_cap``) is ``max_battery`` under ``"v1"``; under
      ``"thesis"``, where charging has no cap, it is ``max_battery + 3 * max_steps``, or
      ``2**31 - 1`` with ``max_steps=None``.

    - ``"countdown"``, only where survivors have deadlines (``deadline_max > 0``):
      ``Box(0, deadline_max, (n_rows, n_cols), int64)``, on each survivor's cell the steps left
      before it is lost (at least 1 while it waits), 0 elsewhere.

    The observation holds the whole state but the steps taken (``steps_taken``,
    ``info["steps"]``), which matter only through the step limit. Views for other learners
    are the wrappers of ``dzenv.wrappers`` (``FlatObservation``, ``SymbolicObservation``,
    ``StateKeyObservation``, ``EgocentricObservation``); ``dzenv.make(view=...)`` applies one.

    ## Starting State
    Every episode starts with a full battery (``max_battery``) and 0 steps taken. The layout:

    - ``layout`` given: that map's grid and agent cell, in every episode.
    - ``start="random"`` (default): ``sample_layout`` draws distinct cells uniformly from
      ``self.np_random`` (a partial Fisher-Yates shuffle): the obstacles first, then the
      survivors, then the chargers, then the agent's start on one of the cells left over.
      ``reset(seed=s)`` gives the layout of ``sample_layout(np.random.default_rng(s), ...)``;
      a ``reset()`` without a seed continues the stream.
    - ``start="corner"``: the agent starts in the top-left cell (0, 0) and the elements are
      drawn uniformly from the other cells.

    Sampled layouts are not checked for reachability: under ``"v1"`` obstacles can wall
    survivors off from the agent, which at the default sizes caps the rescue rate of any
    policy at about 0.819 (``results/benchmarks/ceilings.md``, measured by ``python -m
    benchmarks.scripts.ceilings``). Under ``"thesis"`` the agent walks through obstacles.

    ## Rewards
    A step's reward is a base reward for the kind of move, minus the low-battery penalty
    ``max_battery - battery`` (the battery after the step):

    - moving into an obstacle: ``reward_obstacle`` (default -3);
    - entering a survivor's cell, a rescue: ``reward_rescue`` (default +4);
    - any other step, border bumps included: ``reward_move`` (default -2).

    The battery after the step: +3 if the agent's cell after the move is a charger (so a
    border bump while standing on a charger charges too, and under ``"v1"`` so does an
    obstacle bump), -1 otherwise. Charging is capped at ``max_battery`` under ``"v1"`` and
    uncapped under ``"thesis"``, where a battery above ``max_battery`` turns the penalty into
    a bonus.
    With ``max_battery=10``: a rescue from a full battery pays 4 - 1 = 3; stepping onto a
    charger from a full battery pays -2 under ``"v1"`` and -2 + 3 = 1 under ``"thesis"``.

    ## Episode End
    - Termination: no survivor is left, or ``battery <= 0``.
    - Truncation: ``steps >= max_steps``. The environment truncates on its own, so
      ``DisasterZone-v0`` is registered without a ``TimeLimit`` wrapper; with
      ``max_steps=None`` an episode is never truncated.

    Both can be true on the same step. Stepping on after the end is not defined (the battery
    can drop below 0): call ``reset``.

    ## Information
    ``reset`` and ``step`` return an ``info`` dict with:

    - ``agent_pos``: the agent's (row, column), a tuple of ints;
    - ``battery``: the battery, an int;
    - ``survivors_left``: survivors not yet rescued (nor lost);
    - ``survivors_lost``: survivors lost to their deadlines (0 without deadlines);
    - ``hit_obstacle``: whether this step moved into an obstacle (False after ``reset``);
    - ``rescued``: whether this step rescued a survivor (False after ``reset``);
    - ``steps``: steps taken since ``reset`` (also the ``steps_taken`` property).

    ## Arguments
    ```python
    DisasterZoneEnv(size=4, n_obstacles=5, n_survivors=4, n_chargers=2, max_battery=20,
                    max_steps=100, rules="v1", layout=None, reward_move=-2.0,
                    reward_obstacle=-3.0, reward_rescue=4.0, start="random", slip=0.0,
                    render_mode=None)
    ```
    The keyword arguments other than ``render_mode`` are ``dzenv.EnvConfig``'s fields, which
    checks them (available as ``self.config``); a bad value raises a one-line ``ValueError``
    naming it and what is allowed, an unknown name a ``TypeError``. Integer arguments take ints or
    NumPy integers (stored as int), never bools or floats.

    - ``size``: the side of the square grid, 2..32.
    - ``n_obstacles`` (at least 0), ``n_survivors`` (at least 1), ``n_chargers`` (at least 0):
      with the agent they need ``n_obstacles + n_survivors + n_chargers + 1 <= size * size``
      cells.
    - ``max_battery``: 1..10000, the battery at the start of every episode.
    - ``max_steps``: 1..1000000, or ``None`` for no step limit.
    - ``rules``: ``"v1"`` or ``"thesis"``.
    - ``layout``: ``None`` or a map string, one line per row with single spaces between
      cells, exactly one ``A`` and at least one ``S``. It fixes every episode's layout and
      sets the grid's shape (not necessarily square) and the element counts, so ``size`` and
      the counts are then ignored; it cannot be combined with ``start="corner"``.
    - ``reward_move``, ``reward_obstacle``, ``reward_rescue``: finite numbers within +-1e6
      (stored as floats).
    - ``start``: ``"random"`` or ``"corner"``; applies to sampled layouts only.
    - ``slip``: a number in [0, 1], the chance that a move slips to one of the two
      perpendicular directions, half each (``dzenv.world.move_outcomes``), drawn from
      ``np_random``; 0 by default.
    - ``deadline_min``, ``deadline_max``: survivor deadlines, both 0 (none) by default, else
      ``1 <= deadline_min <= deadline_max``: at reset each survivor gets a deadline drawn
      uniformly from that range (``np_random``, in row-major order after the layout); a
      survivor not rescued by the step that reaches its deadline is lost (its cell empties, it
      still counts among the survivors at the start) and ``info["survivors_lost"]`` counts it.
      The episode ends when nobody is left to rescue or lose.
    - ``render_mode``: ``None``, ``"ansi"`` (the map in its symbols, ``A`` over the agent's
      cell, then a battery and survivors line) or ``"rgb_array"`` (a ``uint8`` image).

    ## Version History
    - v0 (``DisasterZone-v0``): this project's first version, with two rule sets.
      ``rules="thesis"`` computes what the thesis's step listing computes: the agent walks
      onto obstacles and charging has no cap (the thesis had no step limit:
      ``max_steps=None``). ``rules="v1"``, the default, follows the thesis's prose: obstacles
      block and charging stops at ``max_battery``. Everything else is the same in both.

    ## Example
    >>> env = DisasterZoneEnv(layout="A S\n. C", max_battery=10)
    >>> obs, info = env.reset(seed=0)
    >>> obs["grid"].tolist(), obs["agent"].tolist(), obs["battery"].tolist()
    ([[0, 2], [0, 3]], [0, 0], [10])
    >>> obs, reward, terminated, truncated, info = env.step(3)  # Right, onto the survivor
    >>> reward, terminated, truncated, info["rescued"], info["survivors_left"]
    (3.0, True, False, True, 0)
    >>> for rules in ("v1", "thesis"):  # Right, onto a charger, from a full battery
    ...     env = DisasterZoneEnv(layout="A C\n. S", max_battery=10, rules=rules)
    ...     _ = env.reset(seed=0)
    ...     obs, reward, *_ = env.step(3)
    ...     print(rules, int(obs["battery"][0]), reward)
    v1 10 -2.0
    thesis 13 1.0
    """

    metadata = {"render_modes": ["ansi", "rgb_array"], "render_fps": 4}

    def __init__(self, render_mode: str | None = None, **config):
        # The environment's parameters are exactly ``EnvConfig``'s fields (listed above), so a
        # new one is declared once, there.
        self.config = EnvConfig(**config)
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"render_mode must be None, 'ansi' or 'rgb_array'; got {render_mode!r}"
            )
        self.render_mode = render_mode
        cfg = self.config
        self._world = make_world(cfg)
        self._packed = pack_world(self._world)
        self._draws = bool(needs_draw(self._world))
        parts = {
            "grid": spaces.Box(0, 3, shape=(cfg.n_rows, cfg.n_cols), dtype=np.int8),
            "agent": spaces.Box(np.zeros(2, dtype=np.int64),
                                np.array([cfg.n_rows - 1, cfg.n_cols - 1], dtype=np.int64),
                                dtype=np.int64),
            "battery": spaces.Box(0, cfg.battery_cap, shape=(1,), dtype=np.int64),
        }
        if cfg.deadlines:
            parts["countdown"] = spaces.Box(0, cfg.deadline_max, shape=(cfg.n_rows, cfg.n_cols),
                                            dtype=np.int64)
        self.observation_space = spaces.Dict(parts)
        self.action_space = spaces.Discrete(4)
        # The episode as ``dzenv.episode`` keeps it: the grid and the counters.
        self._grid = np.zeros((cfg.n_rows, cfg.n_cols), np.int8)
        self._ep = np.zeros(ep_length(cfg.n_rows, cfg.n_cols), np.int64)
        self._started = False

    # --- state access, for validators and planners -------------------------------------
    @property
    def steps_taken(self) -> int:
        """Steps since the last reset (views that show the time left read it)."""
        return int(self._ep[EP_STEPS])

    @property
    def _agent_pos(self) -> tuple[int, int]:
        return int(self._ep[EP_ROW]), int(self._ep[EP_COL])

    def get_state(self) -> DZState:
        if not self._started:
            raise RuntimeError("call reset() before get_state()")
        return DZState(self._grid.copy(), self._agent_pos, int(self._ep[EP_BATTERY]),
                       int(self._ep[EP_STEPS]),
                       self._countdown() if self.config.deadlines else None)

    def set_state(self, state: DZState) -> None:
        """Put the environment into ``state`` (a copy is taken)."""
        cfg = self.config
        grid = np.asarray(state.grid, dtype=np.int8)
        if grid.shape != (cfg.n_rows, cfg.n_cols):
            raise ValueError(f"grid shape {grid.shape} != ({cfg.n_rows}, {cfg.n_cols})")
        if grid.min() < 0 or grid.max() > 3:
            raise ValueError("grid codes must be 0 empty, 1 obstacle, 2 survivor, 3 charger")
        r, c = (int(v) for v in state.agent_pos)
        if not (0 <= r < cfg.n_rows and 0 <= c < cfg.n_cols):
            raise ValueError(f"agent_pos {state.agent_pos} lies off the grid")
        battery, steps = int(state.battery), int(state.steps)
        # Outside these bounds the observation would leave observation_space (or be clipped
        # and stop being Markov).
        if not 0 <= battery <= cfg.battery_cap:
            raise ValueError(f"battery must lie in 0..{cfg.battery_cap}, got {state.battery!r}")
        if steps < 0:
            raise ValueError(f"steps must be at least 0, got {state.steps!r}")
        countdown = None
        if cfg.deadlines:
            if state.countdown is None:
                raise ValueError("this world's survivors have deadlines: the state needs a "
                                 "countdown grid")
            countdown = np.asarray(state.countdown, dtype=np.int64)
            if countdown.shape != grid.shape or countdown.min() < 0 \
                    or countdown.max() > cfg.deadline_max:
                raise ValueError(f"countdown must be a {grid.shape} grid of 0..{cfg.deadline_max}")
        self._grid[:, :] = grid
        start_episode(self._world, self._grid, self._ep, r, c)
        self._ep[EP_BATTERY], self._ep[EP_STEPS] = battery, steps
        if countdown is not None:
            self._ep[EP_DEADLINES:] = deadlines_of(np.where(grid == SURVIVOR, countdown, 0),
                                                   steps).ravel()
        self._started = True

    # --- Gymnasium API -------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        reset_episode(self._world, self.np_random, self._grid, self._ep)
        self._started = True
        return self._obs(), self._info(hit=False, rescued=False)

    def step(self, action):
        if not self._started:
            raise RuntimeError("call reset() before step()")
        if not self.action_space.contains(action):
            raise ValueError(f"action must be 0 Up, 1 Down, 2 Left or 3 Right; got {action!r}")
        u = self.np_random.random() if self._draws else 0.0
        reward, terminated, truncated, hit, rescued = step_packed(
            self._packed, self._grid, self._ep, int(action), u)
        return (self._obs(), float(reward), bool(terminated), bool(truncated),
                self._info(hit, rescued))

    def render(self):
        if not self._started or self.render_mode is None:
            return None
        battery = int(self._ep[EP_BATTERY])
        if self.render_mode == "ansi":
            text = (f"{format_grid(self._grid, self._agent_pos)}\n"
                    f"battery {battery}/{self.config.max_battery}  "
                    f"survivors left {int(self._ep[EP_LEFT])}")
            if self.config.deadlines:
                count = self._countdown()
                waits = ", ".join(f"({r},{c}) {count[r, c]}" for r, c in np.argwhere(count > 0))
                text += f"  lost {int(self._ep[EP_LOST])}  steps left: {waits or '-'}"
            return text + "\n"
        return render_rgb(self._grid, self._agent_pos, battery, self.config.max_battery)

    def _countdown(self) -> np.ndarray:
        return countdown_of(self._ep[EP_DEADLINES:], int(self._ep[EP_STEPS]), self._grid.shape)

    def _obs(self) -> dict:
        obs = {
            "grid": self._grid.copy(),
            "agent": self._ep[[EP_ROW, EP_COL]].copy(),
            "battery": np.array([min(int(self._ep[EP_BATTERY]), self.config.battery_cap)],
                                dtype=np.int64),
        }
        if self.config.deadlines:
            obs["countdown"] = self._countdown()
        return obs

    def _info(self, hit: bool, rescued: bool) -> dict:
        return {
            "agent_pos": self._agent_pos,
            "battery": int(self._ep[EP_BATTERY]),
            "survivors_left": int(self._ep[EP_LEFT]),
            "survivors_lost": int(self._ep[EP_LOST]),
            "hit_obstacle": bool(hit),
            "rescued": bool(rescued),
            "steps": int(self._ep[EP_STEPS]),
        }
