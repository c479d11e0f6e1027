"""A batch of states as a struct of arrays, the one currency between agents and extractors."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dzenv.episode import deadlines_of
from dzenv.features import symbolic_features_batch
from dzenv.keys import pack_keys, unpack_keys
from dzenv.wrappers import flat_encode, flat_size


@dataclass
class StateBatch:
    """``grids[N,H,W]`` int8, ``rows[N]``, ``cols[N]``, ``batteries[N]``, ``steps[N]`` (int64).

    A battery of -1 means unknown (states recovered from a key without battery, as the thesis's
    Q-table); views then read it as ``max_battery``. ``steps`` counts the steps taken in the
    episode so far (the time left is ``max_steps - steps``); -1 means unknown (states from a
    table, or made by hand), which planners read as the start of an episode. Every rollout
    fills it. ``countdowns[N,H,W]`` (int64), in worlds whose survivors have deadlines: each
    survivor's steps left before it is lost (0: no survivor, or none with a deadline); None
    elsewhere.
    """

    grids: np.ndarray
    rows: np.ndarray
    cols: np.ndarray
    batteries: np.ndarray
    steps: np.ndarray | None = None
    countdowns: np.ndarray | None = None

    def __post_init__(self):
        self.grids = np.ascontiguousarray(self.grids, dtype=np.int8)
        self.rows = np.asarray(self.rows, dtype=np.int64)
        self.cols = np.asarray(self.cols, dtype=np.int64)
        self.batteries = np.asarray(self.batteries, dtype=np.int64)
        n = len(self.grids)
        self.steps = (np.full(n, -1, dtype=np.int64) if self.steps is None
                      else np.asarray(self.steps, dtype=np.int64))
        if not (len(self.rows) == len(self.cols) == len(self.batteries) == len(self.steps)
                == n):
            raise ValueError("StateBatch arrays must have the same length")
        if self.countdowns is not None:
            self.countdowns = np.ascontiguousarray(self.countdowns, dtype=np.int64)
            if self.countdowns.shape != self.grids.shape:
                raise ValueError(f"StateBatch countdowns must have the grids' shape "
                                 f"{self.grids.shape}, got {self.countdowns.shape}")

    def __len__(self) -> int:
        return len(self.grids)

    def __getitem__(self, idx) -> StateBatch:
        idx = np.atleast_1d(np.arange(len(self))[idx])
        return StateBatch(self.grids[idx], self.rows[idx], self.cols[idx], self.batteries[idx],
                          self.steps[idx],
                          None if self.countdowns is None else self.countdowns[idx])

    @classmethod
    def from_observations(cls, observations, steps=None) -> StateBatch:
        """From base-environment observations (dicts of grid, agent, battery) and, where known,
        the steps taken before each (``info["steps"]``)."""
        obs = list(observations)
        countdowns = None
        if obs and "countdown" in obs[0]:
            countdowns = np.array([o["countdown"] for o in obs], dtype=np.int64)
        return cls(
            np.array([o["grid"] for o in obs], dtype=np.int8).reshape(
                (len(obs),) + (obs[0]["grid"].shape if obs else (0, 0))
            ),
            np.array([int(o["agent"][0]) for o in obs], dtype=np.int64),
            np.array([int(o["agent"][1]) for o in obs], dtype=np.int64),
            np.array([int(o["battery"][0]) for o in obs], dtype=np.int64),
            None if steps is None else np.asarray(steps, dtype=np.int64),
            countdowns,
        )

    @classmethod
    def from_maps(cls, maps, batteries) -> StateBatch:
        """From map strings (``dzenv.layout.parse_map``), one battery each (or one for all)."""
        from dzenv.layout import parse_map

        parsed = [parse_map(m) for m in maps]
        batteries = np.broadcast_to(np.asarray(batteries, dtype=np.int64), (len(parsed),))
        return cls(np.array([g for g, _ in parsed], dtype=np.int8),
                   [pos[0] for _, pos in parsed], [pos[1] for _, pos in parsed], batteries)

    @classmethod
    def from_keys(cls, keys, n_rows: int, n_cols: int, n_battery: int) -> StateBatch:
        return cls(*unpack_keys(np.asarray(keys, dtype=np.int64), n_rows, n_cols, n_battery))

    @classmethod
    def concat(cls, batches) -> StateBatch:
        batches = list(batches)
        timed = [b.countdowns is not None for b in batches]
        if any(timed) and not all(timed):
            raise ValueError("StateBatch.concat: batches with and without countdowns")
        fields = ("grids", "rows", "cols", "batteries", "steps") + (
            ("countdowns",) if batches and all(timed) else ())
        return cls(*(np.concatenate([getattr(b, f) for b in batches]) for f in fields))

    def known_batteries(self, max_battery: int) -> np.ndarray:
        return np.where(self.batteries < 0, max_battery, self.batteries)

    def known_steps(self) -> np.ndarray:
        """Steps taken, unknown (-1) read as 0: the start of an episode."""
        return np.maximum(self.steps, 0)

    def deadline_cells(self) -> np.ndarray:
        """``int64[N, H*W]``: each survivor's deadline as a step count (``steps`` plus its
        countdown, unknown steps read as 0), 0 where none: what ``dzenv.episode`` keeps."""
        n = len(self)
        if self.countdowns is None:
            return np.zeros((n, self.grids[0].size if n else 0), dtype=np.int64)
        return deadlines_of(self.countdowns.reshape(n, -1), self.known_steps()[:, None])

    def observation(self, i: int) -> dict:
        """The base-environment observation of state ``i``."""
        obs = {
            "grid": self.grids[i].copy(),
            "agent": np.array([self.rows[i], self.cols[i]], dtype=np.int64),
            "battery": np.array([self.batteries[i]], dtype=np.int64),
        }
        if self.countdowns is not None:
            obs["countdown"] = self.countdowns[i].copy()
        return obs

    def symbolic(self, max_battery: int) -> np.ndarray:
        return symbolic_features_batch(self.grids, self.rows, self.cols,
                                       self.known_batteries(max_battery), max_battery)

    def flat(self, max_battery: int, deadline_max: int = 0) -> np.ndarray:
        """``FlatObservation``'s vectors (with the countdown plane where ``deadline_max``)."""
        b = self.known_batteries(max_battery)
        if len(self) == 0:  # np.stack refuses an empty list
            n_rows, n_cols = self.grids.shape[1:]
            return np.zeros((0, flat_size(n_rows, n_cols, max_battery, deadline_max)),
                            dtype=np.float32)
        counts = self.countdowns if self.countdowns is not None else [None] * len(self)
        return np.stack([flat_encode(self.grids[i], (self.rows[i], self.cols[i]), b[i],
                                     max_battery, counts[i], deadline_max)
                         for i in range(len(self))])

    def keys(self, n_battery: int) -> np.ndarray:
        """Packed keys; ``n_battery=1`` keys the grid and position only (the thesis's state)."""
        return pack_keys(self.grids, self.rows, self.cols, self.batteries, n_battery)
