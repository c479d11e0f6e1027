"""``qtable``: the thesis's tabular Q-learner, compiled (``agents.qtable_fast``).

Epsilon-greedy (0.1), alpha 0.1, gamma 0.99, Q initialised to 0, one Q-vector per packed state
key (``dzenv.keys``). ``faithful`` reproduces the thesis's listing: the key without the battery,
and the update made on the post-step state for both the updated and the bootstrapped row (its
``env.step`` returned the very grid array it mutates, so ``state`` and ``next_state`` alias).
See ``docs/agents.md``. The generic path for other Gymnasium environments is
``agents.tabular.TabularQ``; the plain-Python reference is ``agents.qtable_reference``.
"""

from __future__ import annotations

import zipfile
from pathlib import Path

import numpy as np
import pandas as pd
from numba import njit
from tqdm.auto import tqdm

from agents import qtable_fast as fast
from agents.base import CURVE_COLUMNS, Agent, AgentFileError, register_agent
from agents.tabular import check_rates
from dzenv.batch import StateBatch
from dzenv.keys import key_space_size, pack_key
from dzenv.layout import parse_map

FAITHFUL_MODES = ("auto", True, False)
TOP_LEVELS = ("off", "stochastic", "weighted")
TABLE_FILE = "q_table.npz"
_CHUNK = 20_000  # episodes per compiled call when a progress bar is shown


@njit(cache=True)
def _pack_many(grids, rows, cols, batteries, n_battery):
    out = np.empty(rows.size, dtype=np.int64)
    for i in range(rows.size):
        out[i] = pack_key(grids[i], rows[i], cols[i], batteries[i], n_battery)
    return out


@register_agent
class QTableAgent(Agent):
    """Tabular Q-learning; budget in episodes.

    Parameters: ``alpha=0.1, gamma=0.99, epsilon=0.1, epsilon_decay=1.0`` (per episode; 1 = off),
    ``epsilon_min=0.0, faithful="auto"`` (True/False; auto = faithful iff rules == "thesis"),
    ``top_level="off"`` ("stochastic" | "weighted": Sun's two-level agent, delegated to
    ``agents.two_level.learn_two_level(agent, budget, progress)``), ``two_level={}`` (overrides
    of ``agents.two_level.TWO_LEVEL_DEFAULTS``: rule-level probability, temperature, weights and
    the RER thresholds).

    Q-table access from Python (what the two-level learner and extractors use):

    - ``n_battery``: battery values in the key (1 when the key holds no battery);
      ``key_of(grid, row, col, battery)`` packs one state;
    - ``table_keys()``, ``table_q_values()`` (same order), ``q_table_dict()`` (key -> Q-vector),
      all copies; ``visited_states()`` the keys as a ``StateBatch`` (battery -1 without one);
    - ``set_q_table(keys, values)`` replaces the whole table;
    - ``q_values_of_keys(keys)``: Q-vectors, zeros for keys not in the table;
    - ``rng``: the generator that drives training (from ``seed``; learning continues it).
    """

    name = "qtable"
    budget_unit = "episodes"
    defaults = {"alpha": 0.1, "gamma": 0.99, "epsilon": 0.1, "epsilon_decay": 1.0,
                "epsilon_min": 0.0, "faithful": "auto", "top_level": "off",
                # Overrides of agents.two_level.TWO_LEVEL_DEFAULTS (used when top_level != off).
                "two_level": {}}

    def __init__(self, env_config, seed=0, **params):
        super().__init__(env_config, seed=seed, **params)
        p = self.params
        check_rates(p["alpha"], p["gamma"], p["epsilon"], p["epsilon_decay"], p["epsilon_min"])
        if not (isinstance(p["faithful"], bool) or p["faithful"] == "auto"):
            raise ValueError(f"faithful must be 'auto', true or false; got {p['faithful']!r}")
        if p["top_level"] not in TOP_LEVELS:
            raise ValueError(f"top_level must be one of {', '.join(TOP_LEVELS)}; "
                             f"got {p['top_level']!r}")
        cfg = env_config
        self.faithful = cfg.thesis if p["faithful"] == "auto" else bool(p["faithful"])
        self.n_battery = 1 if self.faithful else cfg.battery_cap + 1
        self.key_space = key_space_size(cfg.n_rows, cfg.n_cols, self.n_battery)
        self._epsilon = float(p["epsilon"])
        self._rng: np.random.Generator | None = None
        self.episodes_trained_ = 0
        self._set_arrays(np.empty(16, np.int64), np.empty((16, 4)), 0)

    # --- the table ------------------------------------------------------------------------
    def _set_arrays(self, keys, vals, count):
        self._keys, self._vals, self._count = keys, vals, int(count)
        self._slots, self._shift = fast.build(keys, vals, self._count)

    @property
    def rng(self) -> np.random.Generator:
        if self._rng is None:
            self._rng = np.random.default_rng(self.seed)
        return self._rng

    @property
    def n_states(self) -> int:
        return self._count

    def key_of(self, grid, row, col, battery) -> int:
        grid = np.ascontiguousarray(grid, dtype=np.int8)
        battery = min(max(int(battery), 0), self.env_config.battery_cap)
        return int(pack_key(grid, int(row), int(col), battery, self.n_battery))

    def table_keys(self) -> np.ndarray:
        return self._keys[:self._count].copy()

    def table_q_values(self) -> np.ndarray:
        return self._vals[:self._count].copy()

    def q_table_dict(self) -> dict[int, np.ndarray]:
        return {int(k): self._vals[i].copy() for i, k in enumerate(self._keys[:self._count])}

    def set_q_table(self, keys, values) -> None:
        keys = np.ascontiguousarray(keys, dtype=np.int64).ravel()
        values = np.array(values, dtype=np.float64).reshape(-1, 4) if len(keys) else \
            np.empty((0, 4))
        self._check_table(keys, values, "set_q_table")
        self._set_arrays(keys.copy(), values.copy(), len(keys))

    def _check_table(self, keys, values, where):
        if values.shape != (len(keys), 4):
            raise ValueError(f"{where}: values must have shape ({len(keys)}, 4), "
                             f"got {values.shape}")
        if len(keys) and (keys.min() < 0 or keys.max() >= self.key_space):
            raise ValueError(f"{where}: keys must lie in [0, {self.key_space}) for this "
                             f"environment (n_battery={self.n_battery})")
        if len(np.unique(keys)) != len(keys):
            raise ValueError(f"{where}: keys must be distinct")
        if not np.isfinite(values).all():
            raise ValueError(f"{where}: Q-values must be finite")

    def q_values_of_keys(self, keys) -> np.ndarray:
        keys = np.ascontiguousarray(keys, dtype=np.int64)
        return fast.lookup_many(self._slots, self._keys, self._vals, self._shift, keys)

    def state_keys(self, states: StateBatch) -> np.ndarray:
        # A battery of -1 (unknown) reads as max_battery, as in every other view.
        b = np.clip(states.known_batteries(self.env_config.max_battery), 0,
                    self.env_config.battery_cap)
        return _pack_many(states.grids, states.rows, states.cols, b, self.n_battery)

    def action_values(self, states: StateBatch) -> np.ndarray:
        return self.q_values_of_keys(self.state_keys(states))

    def visited_states(self) -> StateBatch:
        cfg = self.env_config
        return StateBatch.from_keys(self.table_keys(), cfg.n_rows, cfg.n_cols, self.n_battery)

    # --- learning -------------------------------------------------------------------------
    def learn(self, budget: int, progress: bool = False) -> pd.DataFrame:
        if self.params["top_level"] != "off":
            from agents.two_level import learn_two_level

            return learn_two_level(self, budget, progress)
        from agents.evaluate import EVAL_SEED_BASE

        if isinstance(budget, bool) or not isinstance(budget, (int, np.integer)) or budget < 0:
            raise ValueError(f"budget must be a whole number of episodes >= 0, got {budget!r}")
        if not 0 <= self.seed < EVAL_SEED_BASE:
            raise ValueError(f"seed must lie in [0, {EVAL_SEED_BASE}) (higher seeds are "
                             f"held-out evaluation layouts), got {self.seed}")
        cfg, p = self.env_config, self.params
        budget = int(budget)
        self._reserve(self._count + budget * min(cfg.step_limit, 10_000))
        if cfg.layout is not None:
            grid, (row, col) = parse_map(cfg.layout)
        else:
            grid, row, col = np.zeros((cfg.n_rows, cfg.n_cols), np.int8), 0, 0
        out = (np.empty(budget), np.empty(budget, np.int64), np.empty(budget, np.int64),
               np.empty(budget, np.bool_))
        step = _CHUNK if progress else max(budget, 1)
        bar = tqdm(total=budget, desc="qtable", disable=not progress, leave=False)
        for lo in range(0, budget, step):
            hi = min(budget, lo + step)
            (self._slots, self._keys, self._vals, self._count, self._shift,
             self._epsilon) = fast.train(
                self.rng, hi - lo, grid, row, col, cfg.layout is not None,
                cfg.n_obstacles, cfg.n_survivors, cfg.n_chargers, cfg.max_battery,
                cfg.step_limit, cfg.thesis, cfg.rewards, cfg.corner, cfg.battery_cap,
                self.n_battery, self.faithful,
                float(p["alpha"]), float(p["gamma"]), self._epsilon, float(p["epsilon_decay"]),
                float(p["epsilon_min"]), self._slots, self._keys, self._vals, self._count,
                self._shift, *(a[lo:hi] for a in out))
            bar.update(hi - lo)
        bar.close()
        episodes = np.arange(self.episodes_trained_, self.episodes_trained_ + budget)
        curve = pd.DataFrame(dict(zip(CURVE_COLUMNS, (episodes, *out), strict=True)))
        self.episodes_trained_ += budget
        return curve

    def _reserve(self, n_states: int) -> None:
        """Reserve dense room for ``n_states`` (capped); see ``agents.qtable_fast``."""
        want = min(n_states, self.key_space, fast.MAX_RESERVE)
        if want <= self._keys.size:
            return
        try:
            keys, vals = np.empty(want, np.int64), np.empty((want, 4))
        except MemoryError:  # strict overcommit: grow on demand instead
            return
        keys[:self._count] = self._keys[:self._count]
        vals[:self._count] = self._vals[:self._count]
        self._keys, self._vals = keys, vals

    # --- persistence ----------------------------------------------------------------------
    def _layout_meta(self) -> np.ndarray:
        cfg = self.env_config
        return np.array([cfg.n_rows, cfg.n_cols, self.n_battery], dtype=np.int64)

    def _save_state(self, folder: Path) -> None:
        tmp = folder / (TABLE_FILE + ".tmp")
        with open(tmp, "wb") as f:
            np.savez(f, keys=self.table_keys(), values=self.table_q_values(),
                     shape=self._layout_meta())
        tmp.replace(folder / TABLE_FILE)
        if self.params["top_level"] != "off":
            from agents.two_level import save_top_level

            save_top_level(self, folder)

    def _load_state(self, folder: Path) -> None:
        path = folder / TABLE_FILE
        try:
            with open(path, "rb") as f, np.load(f, allow_pickle=False) as npz:
                names = set(npz.files)
                if names != {"keys", "values", "shape"}:
                    raise AgentFileError(f"{path}: not a dzrules Q-table (arrays "
                                         f"{sorted(names)}; expected keys, values, shape)")
                keys, values, shape = npz["keys"], npz["values"], npz["shape"]
        except FileNotFoundError as exc:
            raise AgentFileError(f"{folder}: no {TABLE_FILE}, the saved Q-table is missing") \
                from exc
        except (zipfile.BadZipFile, ValueError, OSError, EOFError, KeyError) as exc:
            if isinstance(exc, AgentFileError):
                raise
            raise AgentFileError(f"{path}: damaged or not an npz file ({exc})") from exc
        if keys.dtype != np.int64 or values.dtype != np.float64 or shape.dtype != np.int64:
            raise AgentFileError(f"{path}: wrong dtypes (keys {keys.dtype}, values "
                                 f"{values.dtype}); expected int64 keys, float64 values")
        if keys.ndim != 1 or shape.shape != (3,):
            raise AgentFileError(f"{path}: keys must be one-dimensional, shape of 3")
        if not np.array_equal(shape, self._layout_meta()):
            raise AgentFileError(
                f"{path}: table for a {shape[0]}x{shape[1]} grid with n_battery={shape[2]}, "
                f"but agent.json describes {self._layout_meta().tolist()}")
        try:
            self._check_table(keys, values, str(path))
        except ValueError as exc:
            raise AgentFileError(str(exc)) from exc
        self._set_arrays(keys.copy(), values.copy(), len(keys))
        if self.params["top_level"] != "off":
            from agents.two_level import load_top_level

            load_top_level(self, folder)
