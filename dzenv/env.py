"""The Gymnasium environment: a thin shell around ``dzenv.world``."""

from __future__ import annotations

from dataclasses import dataclass

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from dzenv.config import EnvConfig
from dzenv.layout import format_grid, parse_map
from dzenv.render import render_rgb
from dzenv.world import (
    REWARD_MOVE,
    REWARD_OBSTACLE,
    REWARD_RESCUE,
    count_survivors,
    is_terminal,
    sample_layout,
    step_world,
)


@dataclass
class DZState:
    """Everything that determines the future: grid, agent position, battery, steps taken."""

    grid: np.ndarray
    agent_pos: tuple[int, int]
    battery: int
    steps: int = 0

    def copy(self) -> DZState:
        return DZState(self.grid.copy(), self.agent_pos, self.battery, self.steps)


class DisasterZoneEnv(gym.Env):
    """Search and rescue on a grid: rescue every survivor before the battery runs out.

    Actions: 0 Up, 1 Down, 2 Left, 3 Right. Observation: a dict of ``grid`` (codes 0 empty,
    1 obstacle, 2 survivor, 3 charger), ``agent`` (row, col) and ``battery``. The rules are in
    ``dzenv.world``; see the README for the two rule sets.
    """

    metadata = {"render_modes": ["ansi", "rgb_array"], "render_fps": 4}

    def __init__(
        self,
        size: int = 4,
        n_obstacles: int = 5,
        n_survivors: int = 4,
        n_chargers: int = 2,
        max_battery: int = 20,
        max_steps: int | None = 100,
        rules: str = "v1",
        layout: str | None = None,
        reward_move: float = REWARD_MOVE,
        reward_obstacle: float = REWARD_OBSTACLE,
        reward_rescue: float = REWARD_RESCUE,
        start: str = "random",
        render_mode: str | None = None,
    ):
        self.config = EnvConfig(
            size=size,
            n_obstacles=n_obstacles,
            n_survivors=n_survivors,
            n_chargers=n_chargers,
            max_battery=max_battery,
            max_steps=max_steps,
            rules=rules,
            layout=layout,
            reward_move=reward_move,
            reward_obstacle=reward_obstacle,
            reward_rescue=reward_rescue,
            start=start,
        )
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"render_mode must be None, 'ansi' or 'rgb_array'; got {render_mode!r}"
            )
        self.render_mode = render_mode
        cfg = self.config
        self._fixed = parse_map(layout) if layout is not None else None
        self.observation_space = spaces.Dict(
            {
                "grid": spaces.Box(0, 3, shape=(cfg.n_rows, cfg.n_cols), dtype=np.int8),
                "agent": spaces.Box(
                    np.zeros(2, dtype=np.int64),
                    np.array([cfg.n_rows - 1, cfg.n_cols - 1], dtype=np.int64),
                    dtype=np.int64,
                ),
                "battery": spaces.Box(0, cfg.battery_cap, shape=(1,), dtype=np.int64),
            }
        )
        self.action_space = spaces.Discrete(4)
        self._state: DZState | None = None
        self._survivors_left = 0

    # --- state access, for validators and planners -------------------------------------
    @property
    def steps_taken(self) -> int:
        """Steps since the last reset (views that show the time left read it)."""
        return 0 if self._state is None else self._state.steps

    def get_state(self) -> DZState:
        if self._state is None:
            raise RuntimeError("call reset() before get_state()")
        return self._state.copy()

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
        self._state = DZState(grid.copy(), (r, c), battery, steps)
        self._survivors_left = int(count_survivors(grid))

    # --- Gymnasium API -------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        cfg = self.config
        if self._fixed is not None:
            grid, (r, c) = self._fixed[0].copy(), self._fixed[1]
        else:
            grid, r, c = sample_layout(
                self.np_random, cfg.n_rows, cfg.n_cols,
                cfg.n_obstacles, cfg.n_survivors, cfg.n_chargers, cfg.corner,
            )
        self.set_state(DZState(grid, (int(r), int(c)), cfg.max_battery, 0))
        return self._obs(), self._info(hit=False, rescued=False)

    def step(self, action):
        if self._state is None:
            raise RuntimeError("call reset() before step()")
        if not self.action_space.contains(action):
            raise ValueError(f"action must be 0 Up, 1 Down, 2 Left or 3 Right; got {action!r}")
        cfg, s = self.config, self._state
        r, c, battery, reward, hit, rescued = step_world(
            s.grid, s.agent_pos[0], s.agent_pos[1], s.battery, int(action),
            cfg.max_battery, cfg.thesis, cfg.rewards,
        )
        s.agent_pos, s.battery, s.steps = (int(r), int(c)), int(battery), s.steps + 1
        self._survivors_left -= int(rescued)
        terminated = bool(is_terminal(self._survivors_left, s.battery))
        truncated = s.steps >= cfg.step_limit
        return self._obs(), float(reward), terminated, truncated, self._info(hit, rescued)

    def render(self):
        if self._state is None or self.render_mode is None:
            return None
        if self.render_mode == "ansi":
            s = self._state
            return (
                f"{format_grid(s.grid, s.agent_pos)}\n"
                f"battery {s.battery}/{self.config.max_battery}  "
                f"survivors left {self._survivors_left}\n"
            )
        return render_rgb(self._state.grid, self._state.agent_pos,
                          self._state.battery, self.config.max_battery)

    def _obs(self) -> dict:
        s = self._state
        return {
            "grid": s.grid.copy(),
            "agent": np.array(s.agent_pos, dtype=np.int64),
            "battery": np.array([min(s.battery, self.config.battery_cap)], dtype=np.int64),
        }

    def _info(self, hit: bool, rescued: bool) -> dict:
        s = self._state
        return {
            "agent_pos": s.agent_pos,
            "battery": s.battery,
            "survivors_left": self._survivors_left,
            "hit_obstacle": bool(hit),
            "rescued": bool(rescued),
            "steps": s.steps,
        }
