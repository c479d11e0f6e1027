"""``nearest``: the nearest-first baseline. It walks a shortest path around obstacles to the
nearest survivor it can reach (the symbolic feature ``survivor_path``, a breadth-first search
over the whole grid) and moves Up when none can be reached. A planner, not a learner: on the
thesis's world it is exactly rescue-optimal, and every world of the ladder reports it beside
the floor (random play) and the ceiling (the oracle)."""

from __future__ import annotations

import numpy as np
import pandas as pd

from agents.base import Agent
from dzenv.batch import StateBatch
from dzenv.features import DIRECTION_LABELS, FEATURE_NAMES
from dzenv.plumbing.params import declared

_PATH = FEATURE_NAMES.index("survivor_path")
# ``survivor_path`` codes (DIRECTION_LABELS) to actions: none and here -> Up (0).
_ACTION_OF_CODE = np.array([0, 0, 0, 1, 2, 3], dtype=np.int64)
assert DIRECTION_LABELS[2:] == ("up", "down", "left", "right")


@declared
class NearestAgent(Agent):
    """Follows ``survivor_path``, else Up. Its action values are 1 for its action and 0 for
    the others (every state weighs the same in weighted fidelity). Needs no training:
    ``learn(budget)`` plays ``budget`` episodes (seeds ``seed + i``) and returns their curve."""

    name = "nearest"
    budget_unit = "episodes"

    def action_values(self, states: StateBatch) -> np.ndarray:
        codes = states.symbolic(self.env_config.max_battery)[:, _PATH]
        out = np.zeros((len(states), 4))
        out[np.arange(len(states)), _ACTION_OF_CODE[codes]] = 1.0
        return out

    def learn(self, budget: int, progress: bool = False) -> pd.DataFrame:
        return self.play_greedy(budget, progress)
