"""What an extractor receives, what it must return, and the registry (entry points).

An extractor follows scikit-learn's conventions::

    @declared
    class MyExtractor(Extractor):
        name = "mine"
        constraints = {"depth": Int(1)}   # what each parameter may hold (dzenv.plumbing.params)
        depth: int = 3                    # every parameter a keyword field with its default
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
from typing import Any, ClassVar

import numpy as np

from dzenv.batch import StateBatch
from dzenv.config import EnvConfig
from dzenv.plumbing.params import Declared, declared
from dzenv.plumbing.plugins import UnknownPluginError, load_plugin, plugin_names
from extractors.ruleset import state_keys

ENTRY_POINT_GROUP = "dzrules.extractors"


class UnknownExtractorError(UnknownPluginError):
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
        return self.states.flat(self.env_config.max_battery, self.env_config.deadline_max)


@declared
class Extractor(Declared):
    """Base of every extractor: parameters declared as keyword-only fields with a
    ``constraints`` table (``dzenv.plumbing.params``); ``fit(experience)`` returns ``self`` with
    ``rules_`` (a ``RuleSet``) set."""

    name: ClassVar[str]

    def fit(self, experience: Experience) -> Extractor:
        raise NotImplementedError


def importance(action_values: np.ndarray) -> np.ndarray:
    """VIPER's l(s) for a greedy teacher: its best minus its worst action value. For PPO, whose
    action values are logits, this is the gap in log-probability (softmax shifts every logit
    by the same constant). States where every action is worth the same weigh nothing. Used by
    the validator's weighted fidelity and by the tree's and VIPER's sample weights."""
    q = np.asarray(action_values, dtype=np.float64).reshape(-1, 4)
    return q.max(axis=1) - q.min(axis=1) if len(q) else np.empty(0)


def agreement(a: np.ndarray, b: np.ndarray, weights: np.ndarray | None = None) -> float:
    """Share of states (weighted by ``weights``) where the two action arrays agree; NaN where
    there is nothing to weigh."""
    same = (np.asarray(a) == np.asarray(b)).astype(np.float64)
    if weights is None:
        return float(same.mean()) if len(same) else float("nan")
    w = np.asarray(weights, dtype=np.float64)
    return float((same * w).sum() / w.sum()) if w.sum() > 0 else float("nan")


def available_extractors() -> list[str]:
    return plugin_names(ENTRY_POINT_GROUP)


def extractor_class(name: str) -> type[Extractor]:
    return load_plugin(ENTRY_POINT_GROUP, name, "extractor", Extractor, UnknownExtractorError)


def make_extractor(name: str, **params) -> Extractor:
    cls = extractor_class(name)
    cls.check_names(params, "extractor")
    return cls(**params)
