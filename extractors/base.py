"""What an extractor receives, what it must return, and the registry (entry points).

An extractor follows scikit-learn's conventions::

    class MyExtractor(Extractor):
        name = "mine"
        defaults = {"depth": 3}            # every parameter and its default
        def fit(self, experience):        # -> self, sets rules_ (a RuleSet)
            ...
            self.rules_ = RuleSet(...)
            return self

Built-in and third-party extractors are found through the entry-point group
``dzrules.extractors``; a name maps to ``module:Class``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from functools import cached_property
from importlib import metadata
from typing import Any, ClassVar

import numpy as np

from dzenv.batch import StateBatch
from dzenv.config import EnvConfig
from extractors.ruleset import RuleSet, state_keys

ENTRY_POINT_GROUP = "dzrules.extractors"


class UnknownExtractorError(ValueError):
    pass


class PluginLoadError(RuntimeError):
    pass


@dataclass
class Transitions:
    """Recorded steps, as indices into ``Experience.states``: x --action, reward--> y."""

    state: np.ndarray       # int64[T]
    action: np.ndarray      # int64[T]
    reward: np.ndarray      # float64[T]
    next_state: np.ndarray  # int64[T]
    terminated: np.ndarray  # bool[T]
    episode: np.ndarray     # int64[T], to know where episodes end


@dataclass
class Experience:
    """The agent's experience, in every view an extractor may want.

    ``states``: the states to explain (a Q-table's keys, or states visited in rollouts);
    ``q_values[N, 4]`` and ``actions[N]`` (greedy) of the agent on them; ``teacher`` labels new
    states (``teacher(StateBatch) -> float64[M, 4]`` action values); ``make_env()`` builds a
    fresh base environment for extractors that roll out; ``transitions`` are recorded steps.
    """

    env_config: EnvConfig
    states: StateBatch
    q_values: np.ndarray
    actions: np.ndarray
    teacher: Callable[[StateBatch], np.ndarray]
    make_env: Callable[[], Any]
    transitions: Transitions | None = None
    seed: int = 0
    extra: dict = field(default_factory=dict)

    @cached_property
    def symbolic(self) -> np.ndarray:
        return self.states.symbolic(self.env_config.max_battery)

    @cached_property
    def keys(self) -> np.ndarray:
        """Grid + position keys (``n_battery=1``), the thesis's notion of a state."""
        return state_keys(self.states)

    @cached_property
    def flat(self) -> np.ndarray:
        return self.states.flat(self.env_config.max_battery)


class Extractor:
    name: ClassVar[str]
    defaults: ClassVar[dict] = {}

    def __init__(self, **params):
        unknown = sorted(set(params) - set(self.defaults))
        if unknown:
            allowed = ", ".join(sorted(self.defaults)) or "none"
            raise ValueError(f"extractor {self.name!r} has no parameter {unknown[0]!r}; "
                             f"allowed: {allowed}")
        for key, value in {**self.defaults, **params}.items():
            setattr(self, key, value)
        self._check_params()

    def _check_params(self) -> None:  # noqa: B027 (optional hook, no-op default)
        """Raise a one-line ValueError naming a bad parameter value and what is allowed.
        Called by the constructor, so the harness checks every value before anything trains;
        subclasses override it (fit may check again)."""

    def get_params(self) -> dict:
        return {key: getattr(self, key) for key in self.defaults}

    def fit(self, experience: Experience) -> Extractor:
        raise NotImplementedError

    rules_: RuleSet


def importance(action_values: np.ndarray) -> np.ndarray:
    """VIPER's l(s) for a greedy teacher: its best minus its worst action value. For PPO, whose
    action values are logits, this is the gap in log-probability (softmax shifts every logit
    by the same constant). States where every action is worth the same weigh nothing. Used by
    the validator's weighted fidelity and by the tree's and VIPER's sample weights."""
    q = np.asarray(action_values, dtype=np.float64).reshape(-1, 4)
    return q.max(axis=1) - q.min(axis=1) if len(q) else np.empty(0)


def check_int(name: str, value, low: int, none_ok: bool = False) -> None:
    """A ValueError unless ``value`` is an integer >= ``low`` (or None where allowed)."""
    if value is None and none_ok:
        return
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < low:
        extra = " or null" if none_ok else ""
        raise ValueError(f"{name} must be an integer >= {low}{extra}, got {value!r}")


def check_number(name: str, value, low: float, high: float = float("inf"),
                 open_low: bool = False) -> None:
    """A ValueError unless ``value`` is a number in [low, high] ((low, high] if open_low)."""
    bad = isinstance(value, bool) or not isinstance(value, (int, float, np.number))
    if not bad:
        bad = not (low < value <= high if open_low else low <= value <= high)
    if bad:
        span = f"{'(' if open_low else '['}{low}, {high}]"
        raise ValueError(f"{name} must be a number in {span}, got {value!r}")


def check_choice(name: str, value, allowed) -> None:
    if isinstance(value, bool) and not any(isinstance(a, bool) for a in allowed) \
            or value not in allowed:
        shown = ", ".join(str(a).lower() if isinstance(a, bool) else str(a) for a in allowed)
        raise ValueError(f"{name} must be one of {shown}; got {value!r}")


def _entry_points() -> dict[str, metadata.EntryPoint]:
    return {ep.name: ep for ep in metadata.entry_points(group=ENTRY_POINT_GROUP)}


def available_extractors() -> list[str]:
    return sorted(_entry_points())


def extractor_class(name: str) -> type[Extractor]:
    eps = _entry_points()
    if name not in eps:
        raise UnknownExtractorError(
            f"unknown extractor {name!r}; allowed: {', '.join(sorted(eps)) or 'none installed'}"
        )
    try:
        cls = eps[name].load()
    except Exception as exc:  # a plugin may fail in any way; name it and say why
        raise PluginLoadError(
            f"extractor plugin {name!r} ({eps[name].value}) failed to load: "
            f"{type(exc).__name__}: {exc}"
        ) from exc
    if not (isinstance(cls, type) and issubclass(cls, Extractor)):
        raise PluginLoadError(f"extractor plugin {name!r} ({eps[name].value}) is not an "
                              "extractors.Extractor subclass")
    return cls


def make_extractor(name: str, **params) -> Extractor:
    return extractor_class(name)(**params)
