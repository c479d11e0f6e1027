"""Decision lists grown rule by rule, PART-style (Frank and Witten 1998): fit a small CART tree
on the states no earlier rule covers, keep its best leaf as the next rule, drop the states it
covers, repeat; the last rule is the fitted default.

Why a list and not one tree: a tree that says "IF A AND B THEN x" must split every state that
fails A or B again below both branches, so a rule with c conditions costs up to c + 1 leaves;
in a list the states that fail it simply fall through to the next rule. On the thesis world
this is what a Q-table's camping on a charger needs: "on a charger with a wall above, bump up",
whatever the other neighbours are.

Two weightings play a part. The sub-trees are fitted with the extractor's ``weighting`` (for a
Q-table's distinct states "gap" generalises better than "gap-visits", which overweights the few
states a rollout loops in); each leaf is scored, and the candidate lists compared, by
``pick_weighting`` ("gap-visits" by default: the agent's own state distribution times its
stake, the way held-out fidelity weighs states). Several sub-tree sizes each grow one list, and
the plain tree is a candidate too; the candidate with the highest ``pick_weighting``-weighted
agreement on the training states is kept. Nothing of the held-out states is used.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from sklearn.tree import DecisionTreeClassifier

from extractors.base import agreement


@dataclass
class Grown:
    """One grown list: per rule the sub-tree, its leaf and action; ``rule_of`` is the rule that
    decides each training row (-1: the default), ``assigned`` its action there, ``score`` the
    list's pick-weighted agreement."""

    steps: list[tuple[DecisionTreeClassifier, int, int]]
    default: int
    rule_of: np.ndarray
    assigned: np.ndarray
    score: float
    leaves: int


def grow(x: np.ndarray, y: np.ndarray, w_fit: np.ndarray, w_pick: np.ndarray, max_rules: int,
         leaves: int, random_state: int | None = 0) -> Grown:
    """Grow a list of at most ``max_rules`` rules (the default included) over one-hot rows
    ``x`` with labels ``y``; each step's sub-tree has at most ``leaves`` leaves. A leaf's score
    is its pick-weighted agreement minus disagreement: the net number of decisions it gets
    right, by the weight that matters."""
    n = len(y)
    left = np.ones(n, dtype=bool)
    assigned = np.full(n, -1, dtype=np.int64)
    rule_of = np.full(n, -1, dtype=np.int64)
    steps: list[tuple[DecisionTreeClassifier, int, int]] = []
    while len(steps) < max_rules - 1:
        rows = np.flatnonzero(left)
        if len(rows) == 0 or len(np.unique(y[rows])) == 1:
            break  # the default takes what is left, and rightly
        if not w_fit[rows].sum() > 0:
            break  # what is left weighs nothing to fit on: the default takes it
        tree = DecisionTreeClassifier(max_leaf_nodes=max(2, int(leaves)),
                                      random_state=random_state)
        tree.fit(x[rows], y[rows], sample_weight=w_fit[rows])
        at = tree.apply(x[rows])
        best = None
        for leaf in np.unique(at):
            here = at == leaf
            counts = np.bincount(y[rows][here], weights=w_pick[rows][here], minlength=4)
            action = int(np.argmax(counts))
            net = 2.0 * counts[action] - counts.sum()
            if best is None or net > best[0]:
                best = (net, int(leaf), action, here)
        _, leaf, action, here = best
        if here.all():
            break  # a rule covering everything left is the default
        rule_of[rows[here]] = len(steps)
        steps.append((tree, leaf, action))
        assigned[rows[here]] = action
        left[rows[here]] = False
    rest = np.flatnonzero(left)
    counts = np.bincount(y[rest], weights=w_pick[rest], minlength=4) if len(rest) else None
    default = int(np.argmax(counts)) if counts is not None and counts.sum() > 0 else 0
    assigned[rest] = default
    return Grown(steps, default, rule_of, assigned, agreement(assigned, y, w_pick), int(leaves))


def best_list(x, y, w_fit, w_pick, max_rules: int, leaf_sizes, random_state=0
              ) -> tuple[Grown, list[dict]]:
    """Grow one list per sub-tree size; the best by pick-weighted agreement, and every
    candidate's score (for the rule set's meta)."""
    grown = [grow(x, y, w_fit, w_pick, max_rules, s, random_state) for s in leaf_sizes]
    best = max(grown, key=lambda g: (g.score, -g.leaves))
    return best, [{"leaves": g.leaves, "rules": len(g.steps) + 1, "pick_agreement": g.score}
                  for g in grown]
