"""The environment's parameters, validated once for the environment, the fast path and presets."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np

from dzenv.layout import parse_map
from dzenv.plumbing.params import check_choice, check_int, check_number
from dzenv.world import (
    CHARGE,
    CHARGER,
    OBSTACLE,
    REWARD_MOVE,
    REWARD_OBSTACLE,
    REWARD_RESCUE,
    RULE_SETS,
    START_MODES,
    SURVIVOR,
)

# The step limit, spelt one way: ``max_steps`` is an int or None (no limit); compiled code
# reads ``step_limit``, an int that is ``NO_STEP_LIMIT`` where there is none.
NO_STEP_LIMIT = 0
# The largest grid side a study may ask for: tabular keys and planners hold 4**cells values.
MAX_SIZE = 32


@dataclass(frozen=True)
class EnvConfig:
    size: int = 4
    n_obstacles: int = 5
    n_survivors: int = 4
    n_chargers: int = 2
    max_battery: int = 20
    max_steps: int | None = 100
    rules: str = "v1"
    layout: str | None = None
    reward_move: float = REWARD_MOVE
    reward_obstacle: float = REWARD_OBSTACLE
    reward_rescue: float = REWARD_RESCUE
    start: str = "random"
    # Dynamics: the chance that a move slips to one of the two perpendicular directions.
    slip: float = 0.0
    # The reward of every step left when the battery runs flat with survivors still to rescue
    # (0: none). Running flat otherwise ends the low-battery penalty early, so a reward-
    # maximising agent may prefer it to charging; -(max_battery - reward_move) makes it cost
    # what sitting flat until the step limit would.
    reward_flat_step: float = 0.0
    # Survivor deadlines: each survivor is lost once this many steps have passed, a number
    # drawn uniformly from deadline_min..deadline_max with the layout (both 0: no deadlines).
    deadline_min: int = 0
    deadline_max: int = 0
    # Derived from ``layout`` (or ``size``); not constructor arguments.
    n_rows: int = field(init=False)
    n_cols: int = field(init=False)

    def __post_init__(self):
        # NumPy integers pass validation but would break ``json.dumps(config.kwargs())``.
        for name in ("size", "n_obstacles", "n_survivors", "n_chargers", "max_battery",
                     "max_steps", "deadline_min", "deadline_max"):
            value = getattr(self, name)
            if isinstance(value, np.integer):
                object.__setattr__(self, name, int(value))
        check_choice("rules", self.rules, RULE_SETS)
        check_choice("start", self.start, START_MODES)
        for name in ("reward_move", "reward_obstacle", "reward_rescue", "reward_flat_step"):
            check_number(name, getattr(self, name), -1e6, 1e6)
            object.__setattr__(self, name, float(getattr(self, name)))
        check_number("slip", self.slip, 0.0, 1.0)
        object.__setattr__(self, "slip", float(self.slip))
        check_int("max_battery", self.max_battery, 1, 10_000)
        # None: no step limit.
        check_int("max_steps", self.max_steps, 1, 1_000_000, none_ok=True)
        check_int("deadline_max", self.deadline_max, 0, 1_000_000)
        check_int("deadline_min", self.deadline_min, 0, 1_000_000)
        if self.deadline_max and not 1 <= self.deadline_min <= self.deadline_max:
            raise ValueError(f"deadline_min must be an integer in 1..{self.deadline_max} (the "
                             f"deadline_max), got {self.deadline_min!r}")
        if self.deadline_min and not self.deadline_max:
            raise ValueError(f"deadline_min={self.deadline_min} needs a deadline_max of at "
                             "least as much (deadline_max=0: no deadlines)")
        if self.layout is not None:
            grid, _ = parse_map(self.layout)
            set_ = object.__setattr__
            set_(self, "n_rows", grid.shape[0])
            set_(self, "n_cols", grid.shape[1])
            set_(self, "n_obstacles", int((grid == OBSTACLE).sum()))
            set_(self, "n_survivors", int((grid == SURVIVOR).sum()))
            set_(self, "n_chargers", int((grid == CHARGER).sum()))
            if self.n_survivors < 1:
                raise ValueError("layout must hold at least one survivor 'S'")
            if self.start == "corner":
                raise ValueError("start='corner' applies to sampled layouts; a fixed layout "
                                 "places the agent itself ('A')")
            return
        check_int("size", self.size, 2, MAX_SIZE)
        check_int("n_obstacles", self.n_obstacles, 0)
        check_int("n_survivors", self.n_survivors, 1)
        check_int("n_chargers", self.n_chargers, 0)
        n_items = self.n_obstacles + self.n_survivors + self.n_chargers + 1
        if n_items > self.size * self.size:
            raise ValueError(
                f"{self.n_obstacles} obstacles + {self.n_survivors} survivors + "
                f"{self.n_chargers} chargers + the agent need {n_items} cells; a "
                f"{self.size}x{self.size} grid has {self.size * self.size}"
            )
        object.__setattr__(self, "n_rows", self.size)
        object.__setattr__(self, "n_cols", self.size)

    @property
    def thesis(self) -> bool:
        return self.rules == "thesis"

    @property
    def corner(self) -> bool:
        return self.start == "corner"

    @property
    def deadlines(self) -> bool:
        """Whether survivors have deadlines (``deadline_max > 0``)."""
        return self.deadline_max > 0

    @property
    def step_limit(self) -> int:
        """``max_steps`` as an integer for compiled code (``NO_STEP_LIMIT``, 0, without one)."""
        return NO_STEP_LIMIT if self.max_steps is None else self.max_steps

    @property
    def rewards(self) -> tuple[float, float, float]:
        """``(move, obstacle, rescue)``, as ``dzenv.world.step_world`` takes them."""
        return (self.reward_move, self.reward_obstacle, self.reward_rescue)

    @property
    def battery_cap(self) -> int:
        """The highest battery an episode can reach (uncapped charging under thesis rules;
        without a step limit there, the largest battery an int32 holds)."""
        if not self.thesis:
            return self.max_battery
        if self.max_steps is None:
            return 2**31 - 1
        return self.max_battery + CHARGE * self.max_steps

    def kwargs(self) -> dict:
        """Constructor arguments, ready for ``gymnasium.make`` or JSON."""
        d = asdict(self)
        d.pop("n_rows")
        d.pop("n_cols")
        return d

    def replace(self, **changes) -> EnvConfig:
        return EnvConfig(**{**self.kwargs(), **changes})
