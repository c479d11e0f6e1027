"""One rule model for every extractor.

A ``Rule`` maps a condition to an action. The condition is either

- a set of exact states (the thesis's form): grid + agent position, packed with
  ``dzenv.keys.pack_key(..., n_battery=1)``, so the battery does not count; or
- a conjunction of ``Predicate``s over the named features of the rule set's vocabulary
  (``dzenv.vocabularies``; ``symbolic`` by default), each allowing a set of values (one value
  reads ``up = obstacle``, several ``up in {empty, charger}``).

A ``RuleSet`` is an ordered decision list: when several rules fire, the first one decides.
(K-means rules over exact states never overlap, so order only matters for predicate rules.)
Extractors end the list with a *default rule* (``IF TRUE THEN a``, marked ``stats["default"]``)
fitted on the states no other rule covers (``with_default``), so a rule policy always decides by
itself and never needs an outside fallback; ``RuleSet.body`` is the list without it.
Formats (thesis text, JSON, readable text) live in ``extractors.formats``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from dzenv.batch import StateBatch
from dzenv.vocabularies import DEFAULT_VOCABULARY, Vocabulary, feature, vocabulary

NO_RULE = -1


def state_keys(states: StateBatch) -> np.ndarray:
    """Grid + position keys (``states.keys(1)``): the thesis's notion of a state."""
    return states.keys(1)


@dataclass(frozen=True)
class Predicate:
    feature: str
    values: tuple[str, ...]

    def __post_init__(self):
        labels = feature(self.feature).values
        bad = [v for v in self.values if v not in labels]
        if bad or not self.values:
            raise ValueError(f"feature {self.feature!r} has no value {bad[0] if bad else ''!r};"
                             f" allowed: {', '.join(labels)}")
        # One canonical order, so that equal predicates compare and serialise equal.
        object.__setattr__(self, "values", tuple(v for v in labels if v in self.values))

    @property
    def codes(self) -> np.ndarray:
        labels = feature(self.feature).values
        return np.array([labels.index(v) for v in self.values], dtype=np.int64)

    def mask(self, features: np.ndarray, vocab: str | Vocabulary = DEFAULT_VOCABULARY
             ) -> np.ndarray:
        """Where it holds, over feature rows of ``vocab`` (a name or a ``Vocabulary``)."""
        vocab = vocabulary(vocab) if isinstance(vocab, str) else vocab
        return np.isin(features[:, vocab.index(self.feature)], self.codes)


@dataclass
class Rule:
    action: int
    predicates: tuple[Predicate, ...] | None = None
    states: np.ndarray | None = None  # int64 keys (grid + position), see module doc
    support: int = 0
    confidence: float = 0.0
    stats: dict = field(default_factory=dict)  # extractor-specific: PM, NM, IG, cluster, ...

    def __post_init__(self):
        if (self.predicates is None) == (self.states is None):
            raise ValueError("a rule has either predicates or exact states, not both or neither")
        if not 0 <= int(self.action) < 4:
            raise ValueError(f"rule action must be 0..3, got {self.action!r}")
        self.action = int(self.action)
        if self.states is not None:
            self.states = np.unique(np.asarray(self.states, dtype=np.int64))
        else:
            self.predicates = tuple(self.predicates)

    @property
    def is_exact(self) -> bool:
        return self.states is not None

    @property
    def is_default(self) -> bool:
        """A fitted default rule: no condition, marked as such by ``with_default``."""
        return not self.is_exact and not self.predicates and bool(self.stats.get("default"))

    @property
    def n_conditions(self) -> int:
        """Predicates in a conjunction; for exact-state rules, the number of states."""
        return len(self.states) if self.is_exact else len(self.predicates)

    def fires(self, keys: np.ndarray, features: np.ndarray,
              vocab: str | Vocabulary = DEFAULT_VOCABULARY) -> np.ndarray:
        """Boolean mask over a batch, given its ``n_battery=1`` keys and its features in
        ``vocab``."""
        if self.is_exact:
            return np.isin(keys, self.states)
        mask = np.ones(len(features), dtype=bool)
        for p in self.predicates:
            mask &= p.mask(features, vocab)
        return mask


@dataclass
class RuleSet:
    """``vocabulary``: the name of the ``dzenv.vocabularies`` vocabulary its predicates read;
    ``step_limit``: the episodes' step limit (``EnvConfig.step_limit``; 0: none), which the
    ``time_left`` feature reads."""

    rules: list[Rule]
    n_rows: int
    n_cols: int
    max_battery: int
    meta: dict = field(default_factory=dict)  # extractor name, parameters, ...
    vocabulary: str = DEFAULT_VOCABULARY
    step_limit: int = 0

    def __post_init__(self):
        vocab = self.vocab  # an unknown name fails here
        for i, r in enumerate(self.rules):
            for p in r.predicates or ():
                if p.feature not in vocab.names:
                    raise ValueError(f"rule {i} reads {p.feature!r}, which vocabulary "
                                     f"{vocab.name!r} does not have; its features: "
                                     f"{', '.join(vocab.names)}")

    @property
    def vocab(self) -> Vocabulary:
        return vocabulary(self.vocabulary)

    def features(self, states: StateBatch) -> np.ndarray:
        """The states' feature rows in this rule set's vocabulary."""
        return self.vocab.compute(states, self.max_battery, self.step_limit)

    def with_rules(self, rules: list[Rule], meta: dict | None = None) -> RuleSet:
        """Other rules over the same world and vocabulary (``meta`` copied unless given)."""
        return RuleSet(list(rules), self.n_rows, self.n_cols, self.max_battery,
                       dict(self.meta) if meta is None else meta, self.vocabulary,
                       self.step_limit)

    def __len__(self) -> int:
        return len(self.rules)

    @property
    def default(self) -> Rule | None:
        """The trailing default rule, or None."""
        return self.rules[-1] if self.rules and self.rules[-1].is_default else None

    @property
    def body(self) -> list[Rule]:
        """The rules before the default rule (all of them when there is none)."""
        return self.rules[:-1] if self.default is not None else list(self.rules)

    @property
    def exact_body(self) -> bool:
        """Whether every rule but the default lists exact states (the thesis's text format)."""
        return bool(self.body) and all(r.is_exact for r in self.body)

    def decided_by_default(self, states: StateBatch) -> np.ndarray:
        """Where the default rule, and no rule before it, decides."""
        if self.default is None:
            return np.zeros(len(states), dtype=bool)
        return self.which_rule(states) == len(self.rules) - 1

    @property
    def n_conditions(self) -> int:
        return sum(r.n_conditions for r in self.rules)

    def which_rule(self, states: StateBatch) -> np.ndarray:
        """Index of the first rule that fires for each state, ``NO_RULE`` (-1) where none."""
        n_rules = len(self.rules)
        first = np.full(len(states), n_rules, dtype=np.int64)  # n_rules: no rule fires
        if not len(states) or not n_rules:
            return np.full(len(states), NO_RULE, dtype=np.int64)
        exact = [i for i, r in enumerate(self.rules) if r.is_exact]
        if exact:
            # All exact rules in one sorted lookup: twenty np.isin calls over millions of keys
            # cost seconds each. The lowest rule index per key is the first rule that fires.
            found = _lookup(self._exact_index(exact), state_keys(states))
            first = np.where(found >= 0, found, first)
        if any(not r.is_exact for r in self.rules):
            # Predicate rules read the features alone, and millions of states share a few
            # thousand feature rows: decide once per distinct row (RER keeps thousands of rules).
            rows, _, row_of = self.vocab.unique_rows(self.features(states))
            row_first = self.which_rule_of_rows(rows)
            first = np.minimum(first, np.where(row_first == NO_RULE, n_rules, row_first)[row_of])
        return np.where(first == n_rules, NO_RULE, first)

    def which_rule_of_rows(self, rows: np.ndarray) -> np.ndarray:
        """Index of the first predicate rule that fires on each feature row (of this rule
        set's vocabulary), ``NO_RULE`` where none: exact-state rules need a state, and are
        skipped."""
        n_rules = len(self.rules)
        predicate = [i for i, r in enumerate(self.rules) if not r.is_exact]
        rows = np.asarray(rows, dtype=np.int64).reshape(-1, len(self.vocab.features))
        if not predicate:
            return np.full(len(rows), NO_RULE, dtype=np.int64)
        first = _first_predicate_rule(self._predicate_table(predicate), rows, n_rules)
        return np.where(first == n_rules, NO_RULE, first)

    def _exact_index(self, exact: list[int]) -> tuple[np.ndarray, np.ndarray]:
        # Sorting millions of keys takes a second; a rule policy asks once per step, so the
        # index is kept until the rules (or their state arrays) change.
        signature = tuple((i, id(self.rules[i].states)) for i in exact)
        cached = getattr(self, "_index_cache", None)
        if cached is None or cached[0] != signature:
            cached = (signature, _exact_index(self.rules, exact))
            self._index_cache = cached
        return cached[1]

    def _predicate_table(self, predicate: list[int]) -> tuple[np.ndarray, np.ndarray]:
        # A rule policy asks once per step for a handful of states; looping over thousands of
        # rules there costs more than the episode, so every conjunction is one boolean table.
        signature = (self.vocabulary,) + tuple((i, id(self.rules[i].predicates))
                                               for i in predicate)
        cached = getattr(self, "_table_cache", None)
        if cached is None or cached[0] != signature:
            vocab = self.vocab
            allowed = np.ones((len(predicate), len(vocab.features), int(vocab.sizes.max())),
                              bool)
            for k, i in enumerate(predicate):
                for p in self.rules[i].predicates:
                    f = vocab.index(p.feature)
                    allowed[k, f, :] = False
                    allowed[k, f, p.codes] = True
            cached = (signature, (np.array(predicate, dtype=np.int64), allowed))
            self._table_cache = cached
        return cached[1]

    def predict(self, states: StateBatch) -> np.ndarray:
        """The action of the first rule that fires, ``NO_RULE`` (-1) where none fires."""
        idx = self.which_rule(states)
        actions = np.array([r.action for r in self.rules] + [NO_RULE], dtype=np.int64)
        return actions[idx]  # idx -1 picks the trailing NO_RULE


def with_default(ruleset: RuleSet, states: StateBatch, actions: np.ndarray,
                 weights: np.ndarray | None = None) -> RuleSet:
    """``ruleset`` with its default rule (re)fitted: the most frequent of the agent's
    ``actions`` (weighted by ``weights``) among the ``states`` that no other rule covers, or
    among all of them when the rules cover every state. Support counts the uncovered states,
    confidence is the share of them (by weight) whose action the default takes."""
    body = ruleset.with_rules(ruleset.body)
    actions = np.asarray(actions, dtype=np.int64)
    if len(actions) != len(states):
        raise ValueError(f"{len(actions)} actions for {len(states)} states")
    w = np.ones(len(actions)) if weights is None else np.asarray(weights, dtype=np.float64)
    free = body.which_rule(states) == NO_RULE if len(body) else np.ones(len(states), bool)
    pool = free if free.any() else np.ones(len(states), dtype=bool)
    counts = np.bincount(actions[pool], weights=w[pool], minlength=4)
    action = int(np.argmax(counts)) if counts.sum() > 0 else 0
    rule = Rule(action, predicates=(), support=int(free.sum()),
                confidence=float(counts[action] / counts.sum()) if counts.sum() > 0 else 0.0,
                stats={"default": True, "fitted_on": "uncovered" if free.any() else "all"})
    return body.with_rules(body.rules + [rule], body.meta)


def _first_predicate_rule(table, rows: np.ndarray, n_rules: int) -> np.ndarray:
    """For each feature row, the first predicate rule that fires (its RuleSet index), or
    ``n_rules``; ``table`` = (rule indices, allowed[rule, feature, value])."""
    ids, allowed = table
    out = np.full(len(rows), n_rules, dtype=np.int64)
    chunk = max(1, (1 << 24) // max(len(ids), 1))  # bound the rules x rows table
    for lo in range(0, len(rows), chunk):
        block = rows[lo:lo + chunk]
        fires = np.ones((len(ids), len(block)), dtype=bool)
        for f in range(block.shape[1]):
            fires &= allowed[:, f, block[:, f]]
        hit = fires.any(axis=0)
        out[lo:lo + chunk] = np.where(hit, ids[fires.argmax(axis=0)], n_rules)
    return out


def _exact_index(rules, exact) -> tuple[np.ndarray, np.ndarray]:
    """Every exact-state key, sorted, with the lowest index among the rules holding it."""
    all_keys = np.concatenate([rules[i].states for i in exact])
    owner = np.concatenate([np.full(len(rules[i].states), i, dtype=np.int64) for i in exact])
    order = np.lexsort((owner, all_keys))  # by key, then by rule index
    all_keys, owner = all_keys[order], owner[order]
    first = np.ones(len(all_keys), dtype=bool)
    first[1:] = all_keys[1:] != all_keys[:-1]
    return all_keys[first], owner[first]


def _lookup(index: tuple[np.ndarray, np.ndarray], keys: np.ndarray) -> np.ndarray:
    """For each key, the first exact-state rule holding it, or NO_RULE."""
    all_keys, owner = index
    out = np.full(len(keys), NO_RULE, dtype=np.int64)
    if not len(all_keys):
        return out
    pos = np.minimum(np.searchsorted(all_keys, keys), len(all_keys) - 1)
    found = all_keys[pos] == keys
    out[found] = owner[pos[found]]
    return out
