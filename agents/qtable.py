"""``qtable``: tabular Q-learning, compiled (``agents.qtable_fast``).

Two keys (``view``): "state", the thesis's packed full state (``dzenv.keys``), and "features",
the mixed-radix code of the symbolic features (``dzenv.features.feature_codes``), which many
states share and which carries over to layouts never seen in training. ``faithful`` reproduces
the thesis's listing on the state key: no battery in the key, and the update made on the
post-step state for both the updated and the bootstrapped row (its ``env.step`` returned the
very grid array it mutates, so ``state`` and ``next_state`` alias). See ``docs/agents.md``. The
generic path for other Gymnasium environments is ``agents.tabular.TabularQ``; the plain-Python
reference is ``agents.qtable_reference``.
"""

from __future__ import annotations

import zipfile
from pathlib import Path

import numpy as np
import pandas as pd
from tqdm.auto import tqdm

import dzenv
from agents import qtable_fast as fast
from agents.base import CURVE_COLUMNS, Agent, AgentFileError
from agents.tabular import rate_constraints
from dzenv.batch import StateBatch
from dzenv.concepts import KEY_NAMES, KEY_VOCABULARY, key_vector, key_vector_batch
from dzenv.episode import NO_DEADLINES, deadlines_of, make_world
from dzenv.evaluate import EVAL_SEED_BASE
from dzenv.features import (
    FEATURE_NAMES,
    FEATURES,
    code_space,
    feature_code,
    feature_codes,
    feature_radix,
    symbolic_features,
    symbolic_features_batch,
)
from dzenv.keys import key_space_size, pack_key, pack_keys
from dzenv.plumbing.files import atomic_path
from dzenv.plumbing.params import AutoOr, Int, Names, OneOf, Real, check_int, declared
from dzenv.rollout import episode_cap, rollout
from dzenv.vocabularies import vocabulary

FAITHFUL_MODES = ("auto", True, False)
VIEWS = ("auto", "state", "features")
TABLE_FILE = "q_table.npz"
_CHUNK = 20_000  # episodes per compiled call when a progress bar is shown
# The layouts that pick the kept table (``select_every``): run ``seed``'s training-side seeds
# ``seed * 100_000 + 95_000 + i``, which no held-out layout, experience sample or VIPER rollout
# uses (extractors.experience.training_seeds: 0, 10_000 and 90_000 onwards).
SELECT_OFFSET, SELECT_MAX = 95_000, 5_000
_VIEW_CODES = {"state": fast.VIEW_STATE, "features": fast.VIEW_FEATURES}
# A feature table holds thousands of rows: reserve little and let it double when it must.
_FEATURE_RESERVE = 1 << 16

# The feature view's key by default: every symbolic feature but the Manhattan directions to
# the nearest survivor and charger, which the path directions supersede. On the thesis preset
# (v1, 1,000,500 episodes) the smaller key (360,000 codes instead of 12,960,000) learns a
# policy of higher return and rescue: results/benchmarks/qtable_features.md.
# Vocabularies (dzenv.vocabularies) a table may key on by name: every feature a table can code.
KEY_VOCABULARIES = ("perception", "concepts")
KEY_FEATURES = ("up", "down", "left", "right", "here", "battery", "survivor_path",
                "charger_path")
# The thesis's learner: the rates of the state view (the faithful baseline).
STATE_RATES = {"alpha": 0.1, "gamma": 0.99, "epsilon": 0.1, "epsilon_decay": 1.0,
               "epsilon_min": 0.0, "alpha_decay": 1.0, "alpha_min": 0.0}
# The feature view's rates (results/benchmarks/qtable_features.md has the sweep). A code
# stands for many states, so constant rates keep its greedy action flipping: epsilon 0.2 and
# alpha 0.1 decay to 0.01 over about 700,000 episodes of the thesis preset's 1,000,500, and
# gamma 0.95 (0.99 and 0.8 rescued less, the former unstable).
FEATURE_RATES = {"alpha": 0.1, "gamma": 0.95, "epsilon": 0.2, "epsilon_decay": 0.9999957,
                 "epsilon_min": 0.01, "alpha_decay": 0.99999671, "alpha_min": 0.01}


@declared
class QTableAgent(Agent):
    """Tabular Q-learning; budget in episodes.

    Parameters: ``view="auto"`` ("state" | "features"; auto = "state" in faithful mode, else
    "features"), ``key_features="auto"`` (the feature view's key: a list of feature names;
    "auto" is ``KEY_FEATURES``, None all ten, "perception" or "concepts" the features of that
    vocabulary (``dzenv.vocabularies``); states that differ only in features left out share a
    row),
    ``faithful="auto"`` (True/False; auto = faithful iff rules == "thesis" and the view is not
    "features"), the rates ``alpha, gamma, epsilon, epsilon_decay, epsilon_min,
    alpha_decay, alpha_min`` (decays per episode; 1 = off), None by default: ``rates`` then
    takes ``STATE_RATES`` (the thesis's) on the state view and ``FEATURE_RATES`` on the feature
    view; ``zero_rows=False`` (faithful only: store the all-zero row of a state acted on
    greedily before it was in the table, as the listing's ``_get_q`` did). Sun's two-level
    agent on this table is its own agent, ``two-level`` (``agents.two_level``).
    ``select_every=0`` (episodes; 0 = off): every that many training episodes the greedy table
    plays ``select_episodes`` (300) selection layouts of its own (never held out), and ``learn``
    ends with the table that earned the most mean return there, as SB3's ``EvalCallback``
    keeps its best model: an aliased feature key keeps the greedy policy flipping late in
    training. ``selection_`` records every check.

    Q-table access from Python (what the two-level learner and extractors use):

    - ``key_view`` ("state" | "features", the view resolved), ``is_faithful``, ``rates``;
      ``n_battery``: battery values in a state key (1 when the key holds no battery;
      1 on the feature view); ``key_of(grid, row, col, battery, steps=0)`` keys one state;
    - ``table_keys()``, ``table_q_values()`` (same order), ``q_table_dict()`` (key -> Q-vector),
      all copies; ``visited_states()`` the keys as a ``StateBatch`` (battery -1 without one),
      None on the feature view (a code stands for many states; extractors roll out instead);
    - ``set_q_table(keys, values)`` replaces the whole table;
    - ``q_values_of_keys(keys)``: Q-vectors, zeros for keys not in the table;
    - ``rng``: the generator that drives training (from ``seed``; learning continues it).
    """

    name = "qtable"
    budget_unit = "episodes"
    constraints = {"view": OneOf(*VIEWS), "key_features": AutoOr(Names(KEY_NAMES),
                                                                  ("auto",) + KEY_VOCABULARIES),
                   "faithful": OneOf(*FAITHFUL_MODES),
                   "zero_rows": OneOf(True, False), "lam": Real(0.0, 1.0),
                   "select_every": Int(0), "select_episodes": Int(1, SELECT_MAX),
                   **rate_constraints(none_ok=True)}
    view: str = "auto"
    # The feature view's key: these features only ("auto": KEY_FEATURES; None: all ten).
    key_features: str | tuple[str, ...] | None = "auto"
    faithful: str | bool = "auto"
    zero_rows: bool = False
    # The rates; None takes the view's (``STATE_RATES`` or ``FEATURE_RATES``): see ``rates``.
    alpha: float | None = None
    gamma: float | None = None
    epsilon: float | None = None
    epsilon_decay: float | None = None
    epsilon_min: float | None = None
    alpha_decay: float | None = None
    alpha_min: float | None = None
    # 0: one-step Q-learning. Above 0 (either view, not faithful): each episode's steps are
    # updated at its end towards Peng's lambda-return, which bootstraps less from the next
    # row's value, on the feature view an average over the states a code merges
    # (agents.qtable_fast._lambda_updates).
    lam: float = 0.0
    select_every: int = 0
    select_episodes: int = 300

    def _validate(self) -> None:
        super()._validate()
        cfg = self.env_config
        if self.faithful is True and self.view == "features":
            raise ValueError("faithful=True reproduces the thesis's full-state table; it needs "
                             "view 'state' or 'auto', got view 'features'")
        self.is_faithful = (cfg.thesis and self.view != "features") if self.faithful == "auto" \
            else bool(self.faithful)
        self.key_view = self.view if self.view != "auto" else \
            ("state" if self.is_faithful else "features")
        if self.key_view == "state" and cfg.deadlines:
            raise ValueError("view 'state' keys the packed grid, cell and battery, which cannot "
                             "hold survivor deadlines; use view 'features' (with the "
                             "deadline-aware concepts, e.g. key_features=['urgent_path', ...])")
        if self.lam > 0 and (self.is_faithful or cfg.max_steps is None):
            raise ValueError(f"lam {self.lam} needs the unfaithful learner and a step limit "
                             "(the episode's steps wait for its end); use lam=0 here")
        if self.zero_rows and not self.is_faithful:
            raise ValueError("zero_rows applies to the thesis-faithful mode only "
                             "(faithful=True, or 'auto' under rules='thesis')")
        if isinstance(self.key_features, list):
            self.key_features = tuple(self.key_features)  # JSON gives lists
        if self.key_features != "auto" and self.key_view != "features":
            raise ValueError("key_features chooses the feature view's key; the view here is "
                             f"{self.key_view!r} (set view='features', or leave key_features "
                             "'auto')")
        # The named vocabulary keyed on, if one was named.
        self.key_vocabulary = (self.key_features if self.key_features in KEY_VOCABULARIES
                               else None)
        names = (KEY_FEATURES if self.key_features == "auto" else
                 vocabulary(self.key_vocabulary).names if self.key_vocabulary
                 else self.key_features)
        # A key naming a concept (dzenv.concepts) codes the longer vector; one over the rules'
        # vocabulary alone keeps its codes, so tables saved before concepts existed still load.
        self.with_concepts = names is not None and any(n not in FEATURE_NAMES for n in names)
        self.vocabulary = KEY_VOCABULARY if self.with_concepts else FEATURES
        self.radix = feature_radix(names, self.vocabulary)
        if self.key_view == "features":
            self.n_battery = 1
            self.key_space = code_space(self.radix, self.vocabulary)
        else:
            self.n_battery = 1 if self.is_faithful else cfg.battery_cap + 1
            self.key_space = key_space_size(cfg.n_rows, cfg.n_cols, self.n_battery)

    @property
    def rates(self) -> dict:
        """The learning rates in force: those given, the view's defaults for the rest."""
        view = STATE_RATES if self.key_view == "state" else FEATURE_RATES
        return {k: view[k] if getattr(self, k) is None else float(getattr(self, k))
                for k in STATE_RATES}

    def __post_init__(self):
        super().__post_init__()
        self._epsilon = self.rates["epsilon"]
        self._alpha = self.rates["alpha"]
        self._rng: np.random.Generator | None = None
        self.episodes_trained_ = 0
        self.selection_: list[dict] = []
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

    def key_of(self, grid, row, col, battery, steps: int = 0, countdown=None) -> int:
        """The table key of one state (``countdown``: its survivors' steps left, where they
        have deadlines)."""
        grid = np.ascontiguousarray(grid, dtype=np.int8)
        battery = min(max(int(battery), 0), self.env_config.battery_cap)
        if self.key_view == "features":
            cfg = self.env_config
            steps = max(int(steps), 0)
            deadlines = NO_DEADLINES if countdown is None else \
                deadlines_of(countdown, steps).ravel()
            vector = (key_vector(grid, int(row), int(col), battery, cfg.max_battery, steps,
                                 cfg.step_limit, deadlines) if self.with_concepts
                      else symbolic_features(grid, int(row), int(col), battery,
                                             cfg.max_battery))
            return int(feature_code(vector, self.radix))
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
        if self.key_view == "features":
            cfg = self.env_config
            vectors = (key_vector_batch(states.grids, states.rows, states.cols, b,
                                        cfg.max_battery, states.known_steps(), cfg.step_limit,
                                        states.deadline_cells())
                       if self.with_concepts else
                       symbolic_features_batch(states.grids, states.rows, states.cols, b,
                                               cfg.max_battery))
            return feature_codes(vectors, self.radix)
        return pack_keys(states.grids, states.rows, states.cols, b, self.n_battery)

    def action_values(self, states: StateBatch) -> np.ndarray:
        return self.q_values_of_keys(self.state_keys(states))

    def visited_states(self) -> StateBatch | None:
        if self.key_view == "features":
            # A feature code stands for many states and names none of them.
            return None
        cfg = self.env_config
        return StateBatch.from_keys(self.table_keys(), cfg.n_rows, cfg.n_cols, self.n_battery)

    # --- learning -------------------------------------------------------------------------
    def learn(self, budget: int, progress: bool = False, *, trace=None) -> pd.DataFrame:
        """Train for ``budget`` episodes; ``trace`` (``dzenv.episode.Trace``) records the
        first steps played, for tests that replay them through another player. With
        ``select_every``, the table kept is the best of the checks (see the class)."""
        self._check_budget(budget)
        if not self.select_every or not budget:
            return self._learn(budget, progress, trace)
        curves, checks, best = [], [], None
        for lo in range(0, int(budget), int(self.select_every)):
            curves.append(self._learn(min(int(self.select_every), int(budget) - lo), progress,
                                      trace if lo == 0 else None))
            checks.append({"episodes": self.episodes_trained_, **self._selection_play()})
            # Ties go to the later table: it has learnt more.
            if best is None or checks[-1]["mean_return"] >= best[0]["mean_return"]:
                best = (checks[-1], self.table_keys(), self.table_q_values())
        for check in checks:  # this call's checks; an earlier call's keep their marks
            check["kept"] = check is best[0]
        self.selection_ += checks
        self._set_arrays(best[1], best[2], len(best[1]))
        return pd.concat(curves, ignore_index=True)

    def _selection_play(self) -> dict:
        from extractors.experience import training_seeds

        cfg = self.env_config
        seeds = training_seeds(self.seed, int(self.select_episodes), SELECT_OFFSET)
        ro = rollout(lambda: dzenv.make(cfg), seeds, self.predict,
                     max_episode_steps=episode_cap(cfg))
        return {"mean_return": float(ro.returns.mean()),
                "rescue_rate": float((ro.rescued / ro.survivors).mean())}

    def _learn(self, budget: int, progress: bool, trace) -> pd.DataFrame:
        cfg, rates = self.env_config, self.rates
        budget = int(budget)
        want = self._count + budget * min(cfg.max_steps or 10_000, 10_000)
        self._reserve(min(want, _FEATURE_RESERVE) if self.key_view == "features" else want)
        world = make_world(cfg)
        learner = fast.Learner(
            key_view=_VIEW_CODES[self.key_view], n_battery=int(self.n_battery),
            radix=self.radix,
            faithful=bool(self.is_faithful), zero_rows=bool(self.zero_rows),
            lam=float(self.lam),
            **{k: rates[k] for k in ("alpha", "gamma", "epsilon_decay", "epsilon_min",
                                     "alpha_decay", "alpha_min")})
        out = (np.empty(budget), np.empty(budget, np.int64), np.empty(budget, np.int64),
               np.empty(budget, np.bool_))
        step = _CHUNK if progress else max(budget, 1)
        bar = tqdm(total=budget, desc="qtable", disable=not progress, leave=False)
        for lo in range(0, budget, step):
            hi = min(budget, lo + step)
            table = fast.Table(slots=self._slots, keys=self._keys, vals=self._vals,
                               count=int(self._count), shift=int(self._shift))
            curve = fast.Curve(*(a[lo:hi] for a in out))
            table, rates = fast.train(
                self.rng, hi - lo, world, learner, table, curve,
                fast.Rates(epsilon=float(self._epsilon), alpha=float(self._alpha)), trace)
            self._epsilon, self._alpha = rates
            self._slots, self._keys, self._vals, self._count, self._shift = table
            self._count, self._shift = int(self._count), int(self._shift)
            bar.update(hi - lo)
        bar.close()
        episodes = np.arange(self.episodes_trained_, self.episodes_trained_ + budget)
        curve = pd.DataFrame(dict(zip(CURVE_COLUMNS, (episodes, *out), strict=True)))
        self.episodes_trained_ += budget
        return curve

    def _check_budget(self, budget) -> None:
        check_int("budget", budget, 0)
        if self.seed >= EVAL_SEED_BASE:
            raise ValueError(f"seed must lie in [0, {EVAL_SEED_BASE}) (higher seeds are "
                             f"held-out evaluation layouts), got {self.seed}")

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

    def save_state(self, folder: Path) -> None:
        with atomic_path(folder / TABLE_FILE) as tmp, open(tmp, "wb") as f:
            # ``view``: what the keys mean (a fixed-width string, loadable without pickle).
            np.savez(f, keys=self.table_keys(), values=self.table_q_values(),
                     shape=self._layout_meta(), view=np.array(self.key_view))

    def load_state(self, folder: Path) -> None:
        path = folder / TABLE_FILE
        try:
            with open(path, "rb") as f, np.load(f, allow_pickle=False) as npz:
                names = set(npz.files)
                if names not in ({"keys", "values", "shape"},
                                 {"keys", "values", "shape", "view"}):
                    raise AgentFileError(f"{path}: not a dzrules Q-table (arrays "
                                         f"{sorted(names)}; expected keys, values, shape, "
                                         "view)")
                keys, values, shape = npz["keys"], npz["values"], npz["shape"]
                # Tables saved before the feature view existed hold state keys.
                view = str(npz["view"]) if "view" in names else "state"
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
        if view != self.key_view:
            raise AgentFileError(f"{path}: a table keyed on view {view!r}, but agent.json "
                                 f"describes view {self.key_view!r}")
        if not np.array_equal(shape, self._layout_meta()):
            raise AgentFileError(
                f"{path}: table for a {shape[0]}x{shape[1]} grid with n_battery={shape[2]}, "
                f"but agent.json describes {self._layout_meta().tolist()}")
        try:
            self._check_table(keys, values, str(path))
        except ValueError as exc:
            raise AgentFileError(str(exc)) from exc
        self._set_arrays(keys.copy(), values.copy(), len(keys))
