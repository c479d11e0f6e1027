"""Named vocabularies: the features a rule set (or a tabular key) may read, each marked as
perceived or planned.

- ``symbolic`` (the default, and every rule set written before vocabularies had names): the
  four neighbours and the agent's cell, the beacon directions to the nearest survivor and
  charger, the battery level, and two planned features, ``survivor_path`` and
  ``charger_path``.
- ``perception``: only what the agent could sense: the four neighbours and its own cell, the
  straight-line (Manhattan) direction to the nearest survivor and charger as a beacon gives it
  (through obstacles), the battery level and the time left before the step limit as levels.
  Nothing here is computed around obstacles, so a rule over it that never bumps has learnt not
  to, rather than copied a path.
- ``concepts``: ``perception`` plus every planned feature of ``dzenv.features`` and
  ``dzenv.concepts`` (path first moves, the affordable survivor, the battery to spare, ...).
- ``window``: the deep agents' own input, read as cells: each cell of the 7x7 window centred on
  the agent (``wall`` off the grid; the four neighbours and the agent's cell keep their
  ``symbolic`` names), the battery level and the time left. Perceived.
- ``perception-plus``: ``perception`` and what the agent sees farther off, still nothing
  computed around obstacles: per direction, the survivors in that half of the grid
  (``survivors_up``: the rows above the agent) and in that direction's quarter
  (``survivors_cone_up``: cells at least as far up as they are to either side), the chargers
  in that half, the free cells in a straight line (``run_up``) and what ends the line
  (``sight_up``: wall, obstacle, survivor or charger); and the battery in eighths of a full
  charge (``battery_eighths``). Counts stop at 3+. A deep agent sees the whole grid at
  once, and a rule over neighbours and beacons alone cannot weigh several survivors
  against each other.

Counts, runs and the eighths are *ordinal*: a tree splits them at a threshold ("at least
2"), so a rule reads ``survivors_up in {2, 3+}``.

Where survivors have deadlines, no vocabulary yet perceives them (the concepts'
``urgent_path`` and ``timely_path`` plan with them).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from dzenv.concepts import CONCEPTS, KEY_NAMES, KEY_VOCABULARY, key_vector_batch
from dzenv.features import CELL_LABELS, FEATURE_NAMES, FEATURES, WALL, Feature
from dzenv.world import CHARGER, EMPTY, SURVIVOR

DEFAULT_VOCABULARY = "symbolic"
WINDOW_RADIUS = 3  # the egocentric view's default (agents.sb3's ``radius``)


@dataclass(frozen=True)
class Vocabulary:
    name: str
    features: tuple[Feature, ...]
    # ``(states, max_battery, step_limit) -> int64[N, len(features)]``: value indices.
    compute_fn: Callable[..., np.ndarray]

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(f.name for f in self.features)

    @property
    def sizes(self) -> np.ndarray:
        return np.array([len(f.values) for f in self.features], dtype=np.int64)

    @property
    def planned(self) -> tuple[str, ...]:
        return tuple(f.name for f in self.features if f.planned)

    def index(self, name: str) -> int:
        try:
            return self.names.index(name)
        except ValueError:
            raise ValueError(f"vocabulary {self.name!r} has no feature {name!r}; its features: "
                             f"{', '.join(self.names)}") from None

    def compute(self, states, max_battery: int, step_limit: int = 0) -> np.ndarray:
        """The features of a ``dzenv.batch.StateBatch``, one row per state."""
        if len(states) == 0:
            return np.zeros((0, len(self.features)), dtype=np.int64)
        return np.ascontiguousarray(self.compute_fn(states, max_battery, step_limit),
                                    dtype=np.int64)

    def one_hot(self, features: np.ndarray) -> np.ndarray:
        """0/1 columns in feature order (``columns``): one per value of a categorical feature
        (``feature = value``), one per threshold of an ordinal one (``feature >= value``,
        values 1 and up)."""
        features = np.asarray(features, dtype=np.int64)
        n = len(features)
        out = np.zeros((n, len(self.columns())), dtype=np.float32)
        at = 0
        for j, f in enumerate(self.features):
            if f.ordinal:
                k = len(f.values) - 1
                out[:, at:at + k] = features[:, j, None] >= np.arange(1, k + 1)
                at += k
            else:
                out[np.arange(n), at + features[:, j]] = 1.0
                at += len(f.values)
        return out

    def columns(self) -> tuple[tuple[int, int, bool], ...]:
        """``one_hot``'s columns as (feature index, value index, ordinal): ``ordinal`` columns
        read ``feature >= value``, the others ``feature = value``."""
        return tuple((j, v, f.ordinal) for j, f in enumerate(self.features)
                     for v in (range(1, len(f.values)) if f.ordinal else range(len(f.values))))

    def unique_rows(self, features: np.ndarray, extra: np.ndarray | None = None):
        """Distinct rows of ``features`` (with an ``extra`` int column in 0..3, a label, when
        given): ``(rows, extra_of_rows, inverse)``. Millions of states share a few thousand
        rows, so what depends on the features alone is computed once per row."""
        features = np.asarray(features, dtype=np.int64)
        table = features if extra is None else np.column_stack([features, extra])
        if float(np.prod(self.sizes.astype(np.float64))) * 4 < 2.0**62:
            # Mixed radix, the first feature lowest, the label below all: the order in which
            # rows reach a tree decides its ties, and rule sets published before vocabularies
            # were fitted in this order.
            radix = np.concatenate([[1], np.cumprod(self.sizes)[:-1]])
            codes = features @ radix
            codes = codes if extra is None else codes * 4 + np.asarray(extra, dtype=np.int64)
            _, first, inv = np.unique(codes, return_index=True, return_inverse=True)
            rows = table[first]
        else:  # the window's codes overflow an int64: compare rows instead
            rows, inv = np.unique(table, axis=0, return_inverse=True)
        inv = np.asarray(inv).ravel()
        if extra is None:
            return rows, None, inv
        return rows[:, :-1], rows[:, -1], inv


def _symbolic(states, max_battery, step_limit):
    return states.symbolic(max_battery)


def time_left_levels(steps: np.ndarray, step_limit: int) -> np.ndarray:
    """``dzenv.concepts``' ``time_left``, vectorised: the steps left as a fraction of the limit
    in the battery's four levels; ``high`` without a limit."""
    if step_limit <= 0:
        return np.full(len(steps), 3, dtype=np.int64)
    left = np.maximum(step_limit - np.asarray(steps, dtype=np.int64), 0)
    return np.select([4 * left <= step_limit, 2 * left <= step_limit,
                      4 * left <= 3 * step_limit], [0, 1, 2], 3).astype(np.int64)


_PERCEIVED_SYMBOLIC = [i for i, f in enumerate(FEATURES) if not f.planned]


def _perception(states, max_battery, step_limit):
    return np.column_stack([states.symbolic(max_battery)[:, _PERCEIVED_SYMBOLIC],
                            time_left_levels(states.known_steps(), step_limit)])


_TIME_LEFT = CONCEPTS[[c.name for c in CONCEPTS].index("time_left")]
_CONCEPT_NAMES = tuple(FEATURE_NAMES[i] for i in _PERCEIVED_SYMBOLIC) + ("time_left",) + tuple(
    f.name for f in KEY_VOCABULARY if f.planned)


def _concepts(states, max_battery, step_limit):
    vectors = key_vector_batch(states.grids, states.rows, states.cols,
                               states.known_batteries(max_battery), max_battery,
                               states.known_steps(), step_limit, states.deadline_cells())
    return vectors[:, [KEY_NAMES.index(n) for n in _CONCEPT_NAMES]]


def _offset_name(dr: int, dc: int) -> str:
    named = {(-1, 0): "up", (1, 0): "down", (0, -1): "left", (0, 1): "right", (0, 0): "here"}
    if (dr, dc) in named:
        return named[(dr, dc)]
    parts = ([f"up{-dr}"] if dr < 0 else [f"down{dr}"] if dr > 0 else []) + (
        [f"left{-dc}"] if dc < 0 else [f"right{dc}"] if dc > 0 else [])
    return "_".join(parts)


WINDOW_OFFSETS = tuple((dr, dc) for dr in range(-WINDOW_RADIUS, WINDOW_RADIUS + 1)
                       for dc in range(-WINDOW_RADIUS, WINDOW_RADIUS + 1))


def _window(states, max_battery, step_limit):
    r = WINDOW_RADIUS
    padded = np.pad(states.grids, ((0, 0), (r, r), (r, r)), constant_values=WALL)
    n = len(states)
    cells = np.empty((n, len(WINDOW_OFFSETS)), dtype=np.int64)
    for k, (dr, dc) in enumerate(WINDOW_OFFSETS):
        cells[:, k] = padded[np.arange(n), states.rows + r + dr, states.cols + r + dc]
    level = states.symbolic(max_battery)[:, FEATURE_NAMES.index("battery")]
    return np.column_stack([cells, level, time_left_levels(states.known_steps(), step_limit)])


COUNT_LABELS = ("0", "1", "2", "3+")
SIGHT_LABELS = ("wall", "obstacle", "survivor", "charger")  # the cell codes modulo 4
EIGHTH_LABELS = tuple(f"{k}/8" for k in range(8))
_DIRECTIONS = (("up", -1, 0), ("down", 1, 0), ("left", 0, -1), ("right", 0, 1))
_PLUS_FEATURES = tuple(
    [Feature(f"survivors_{d}", COUNT_LABELS, ordinal=True) for d, _, _ in _DIRECTIONS]
    + [Feature(f"survivors_cone_{d}", COUNT_LABELS, ordinal=True) for d, _, _ in _DIRECTIONS]
    + [Feature(f"chargers_{d}", COUNT_LABELS, ordinal=True) for d, _, _ in _DIRECTIONS]
    + [Feature(f"run_{d}", COUNT_LABELS, ordinal=True) for d, _, _ in _DIRECTIONS]
    + [Feature(f"sight_{d}", SIGHT_LABELS) for d, _, _ in _DIRECTIONS]
    + [Feature("battery_eighths", EIGHTH_LABELS, ordinal=True)])


def _lines(grids: np.ndarray, rows: np.ndarray, cols: np.ndarray):
    """Per direction, the free cells in a straight line from the agent and the code of the
    cell that ends it (``WALL`` past the border)."""
    n, h, w = grids.shape
    pad = max(h, w)
    padded = np.pad(grids, ((0, 0), (pad, pad), (pad, pad)), constant_values=WALL)
    runs = np.zeros((n, 4), dtype=np.int64)
    ends = np.zeros((n, 4), dtype=np.int64)
    idx = np.arange(n)
    for a, (_, dr, dc) in enumerate(_DIRECTIONS):
        open_ = np.ones(n, dtype=bool)
        for k in range(1, pad + 1):  # every line meets the padding's wall by k = pad
            cell = padded[idx, rows + pad + k * dr, cols + pad + k * dc].astype(np.int64)
            stop = open_ & (cell != EMPTY)
            ends[stop, a] = cell[stop]
            open_ &= ~stop
            runs[open_, a] += 1
    return runs, ends


def _perception_plus(states, max_battery, step_limit):
    n, h, w = states.grids.shape
    dr = np.arange(h)[None, :, None] - states.rows[:, None, None]
    dc = np.arange(w)[None, None, :] - states.cols[:, None, None]
    half = {"up": dr < 0, "down": dr > 0, "left": dc < 0, "right": dc > 0}
    cone = {"up": -dr >= np.abs(dc), "down": dr >= np.abs(dc),
            "left": -dc >= np.abs(dr), "right": dc >= np.abs(dr)}
    survivors, chargers = states.grids == SURVIVOR, states.grids == CHARGER

    def count(mask):
        return np.minimum(mask.reshape(n, -1).sum(axis=1), len(COUNT_LABELS) - 1)

    names = [d for d, _, _ in _DIRECTIONS]
    runs, ends = _lines(states.grids, states.rows, states.cols)
    battery = states.known_batteries(max_battery)
    eighths = np.clip(8 * battery // max(int(max_battery), 1), 0, 7)
    return np.column_stack(
        [_perception(states, max_battery, step_limit)]
        + [count(survivors & half[d]) for d in names]
        + [count(survivors & half[d] & cone[d]) for d in names]
        + [count(chargers & half[d]) for d in names]
        + [np.minimum(runs, len(COUNT_LABELS) - 1), ends % 4, eighths])


def _by_name(name: str) -> Feature:
    return next(f for f in KEY_VOCABULARY if f.name == name)


_WINDOW_FEATURES = tuple(
    # The agent's own cell is never a wall: it keeps ``here``'s four values.
    _by_name("here") if (dr, dc) == (0, 0) else Feature(_offset_name(dr, dc), CELL_LABELS)
    for dr, dc in WINDOW_OFFSETS) + (_by_name("battery"), _TIME_LEFT)

VOCABULARIES = {
    "symbolic": Vocabulary("symbolic", FEATURES, _symbolic),
    "perception": Vocabulary("perception", tuple(FEATURES[i] for i in _PERCEIVED_SYMBOLIC)
                             + (_TIME_LEFT,), _perception),
    "concepts": Vocabulary("concepts", tuple(_by_name(n) for n in _CONCEPT_NAMES), _concepts),
    "window": Vocabulary("window", _WINDOW_FEATURES, _window),
    "perception-plus": Vocabulary(
        "perception-plus", tuple(FEATURES[i] for i in _PERCEIVED_SYMBOLIC) + (_TIME_LEFT,)
        + _PLUS_FEATURES, _perception_plus),
}


def _registry() -> dict[str, Feature]:
    out: dict[str, Feature] = {}
    for vocab in VOCABULARIES.values():
        for f in vocab.features:
            if out.setdefault(f.name, f) != f:
                raise AssertionError(f"feature {f.name!r} means two things")
    return out


# Every feature any vocabulary names, by name: one meaning per name, whichever vocabulary.
ALL_FEATURES = _registry()


def vocabulary(name: str) -> Vocabulary:
    """The vocabulary called ``name``; a ``ValueError`` lists the known ones."""
    try:
        return VOCABULARIES[name]
    except (KeyError, TypeError):
        raise ValueError(f"unknown vocabulary {name!r}; known: "
                         f"{', '.join(VOCABULARIES)}") from None


def feature(name: str) -> Feature:
    """Any vocabulary's feature ``name``; a ``ValueError`` lists the known ones."""
    try:
        return ALL_FEATURES[name]
    except (KeyError, TypeError):
        raise ValueError(f"unknown feature {name!r}; allowed: "
                         f"{', '.join(ALL_FEATURES)}") from None
