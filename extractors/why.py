"""Why this action, and why not another: the rule that decided a state, and the smallest change
to the state's features under which the rules would choose another action.

A change is counted in features of the rule set's vocabulary (``dzenv.vocabularies``): "had
``battery`` been ``low`` instead of ``high``, rule 7 would have chosen Down". The search tries
every single-feature change, then every pair, up to ``max_changes``, and keeps the smallest
that works (the first of that size, in feature order). Features are changed one by one as if they
were free; some combinations no grid produces (a ``survivor_path`` of ``up`` with an obstacle
up): the answer says what the rules read, not what the world allows. Exact-state rules (the
thesis's k-means) read no features: a state they list has no feature to change.
"""

from __future__ import annotations

from dataclasses import dataclass
from itertools import combinations, product

import numpy as np

from dzenv.batch import StateBatch
from extractors.ruleset import NO_RULE, RuleSet

MAX_CANDIDATES = 2_000_000  # feature rows tried at one size, to bound the search's memory


class WhyError(ValueError):
    """A question the rules cannot answer (exact-state rules, a bad action)."""


@dataclass(frozen=True)
class Decision:
    rule: int            # index in the decision list, NO_RULE where none fires
    action: int          # NO_RULE where none fires
    features: dict       # the state's feature values, by name


@dataclass(frozen=True)
class WhyNot:
    action: int
    changes: tuple[tuple[str, str, str], ...] | None  # (feature, now, instead); None: not found
    rule: int | None    # the rule that would decide then


def decide(ruleset: RuleSet, states: StateBatch, i: int = 0) -> Decision:
    """The rule that decides state ``i`` and the feature values it read."""
    rule = int(ruleset.which_rule(states[i])[0])
    row = ruleset.features(states[i])[0]
    vocab = ruleset.vocab
    names = {f.name: f.values[int(v)] for f, v in zip(vocab.features, row, strict=True)}
    return Decision(rule, NO_RULE if rule == NO_RULE else ruleset.rules[rule].action, names)


def why_not(ruleset: RuleSet, states: StateBatch, i: int = 0, action: int | None = None,
            max_changes: int = 2) -> list[WhyNot]:
    """For ``action`` (every action the rules did not choose, when None), the smallest set of
    feature changes under which the first rule to fire takes it; ``changes`` None where no
    change of up to ``max_changes`` features gets there. A ``WhyError`` for exact-state rules
    or an action outside 0..3."""
    if any(r.is_exact for r in ruleset.rules):
        raise WhyError("exact-state rules list whole states and read no features: there is no "
                       "feature to change (k-means rules); ask a rule set of predicates")
    if action is not None and not (isinstance(action, (int, np.integer)) and 0 <= action < 4):
        raise WhyError(f"action must be 0..3 (Up, Down, Left, Right), got {action!r}")
    if max_changes < 1:
        raise WhyError(f"max_changes must be at least 1, got {max_changes}")
    row = ruleset.features(states[i])[0]
    rule_actions = np.array([r.action for r in ruleset.rules] + [NO_RULE], dtype=np.int64)
    now = rule_actions[ruleset.which_rule_of_rows(row)[0]]  # predicate rules: the row decides
    wanted = [action] if action is not None else [a for a in range(4) if a != now]
    found: dict[int, WhyNot] = {}
    for k in range(1, max_changes + 1):
        todo = [a for a in wanted if a not in found]
        if not todo:
            break
        rows, changed = _neighbours(ruleset, row, k)
        if not len(rows):
            break
        decided = ruleset.which_rule_of_rows(rows)
        acts = rule_actions[decided]
        for a in todo:
            hit = np.flatnonzero(acts == a)
            if len(hit):
                j = int(hit[0])
                found[a] = WhyNot(a, _describe(ruleset, row, rows[j], changed[j]),
                                  int(decided[j]))
    return [found.get(a, WhyNot(a, None, None)) for a in wanted]


def _neighbours(ruleset: RuleSet, row: np.ndarray, k: int):
    """Every feature row differing from ``row`` in exactly ``k`` features, with those features'
    indices; feature order (then value order) decides which comes first."""
    sizes = ruleset.vocab.sizes
    out, which = [], []
    total = 0
    for feats in combinations(range(len(row)), k):
        choices = [[v for v in range(int(sizes[f])) if v != row[f]] for f in feats]
        n = int(np.prod([len(c) for c in choices]))
        total += n
        if total > MAX_CANDIDATES:
            raise WhyError(f"{k} changes over {len(row)} features are more than "
                           f"{MAX_CANDIDATES:,} rows to try: ask for fewer (max_changes)")
        values = np.array(list(product(*choices)), dtype=np.int64).reshape(n, k)
        block = np.repeat(row[None, :], n, axis=0)
        block[:, list(feats)] = values
        out.append(block)
        which.extend([feats] * n)
    if not out:
        return np.zeros((0, len(row)), dtype=np.int64), []
    return np.concatenate(out), which


def _describe(ruleset, row, new, feats):
    vocab = ruleset.vocab
    return tuple((vocab.features[f].name, vocab.features[f].values[int(row[f])],
                  vocab.features[f].values[int(new[f])]) for f in feats)
