"""``rer``: Sun's bottom-up rule learning (Rule Extraction and Refinement) as an extractor.

Two sources of rules:

- offline: replay ``experience.transitions`` (in episode order, at most ``max_transitions``)
  and judge each step with the trained agent's Q-values (TD test of ``extractors.rer_core``);
- online: take the rules a two-level agent (``agents.two_level``) learnt while it trained,
  found as ``experience.extra["rer_rules"]`` (``collect_experience`` puts the agent's
  ``rer_rules_`` there).

``mode="auto"`` uses the online rules when there are any, else replays. The rules are put in
decision-list order (``order``; by default greedily, by agreement with the agent), cut to
``max_rules - 1`` and closed by a fitted default rule, so they always decide. The algorithm,
its parameters and how to read the rules: ``docs/rer.md``.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from dzenv.features import FEATURES
from dzenv.plumbing.params import Int, OneOf, Real, declared
from extractors.base import Experience, Extractor
from extractors.rer_core import (
    N_VALUES,
    RER_CONSTRAINTS,
    LearnedRule,
    RERParams,
    RERThresholds,
    RuleStore,
    td_positive,
)
from extractors.ruleset import Predicate, Rule, RuleSet
from extractors.tree import fit_default

MODES = ("auto", "offline", "online")
ORDERS = ("ratio", "ig", "confidence", "greedy")


def order_rules(rules: list[LearnedRule], order: str = "ratio", support=None,
                agree=None) -> list[LearnedRule]:
    """Decision-list order for the first-match policy. ``"ratio"``: success ratio
    (PM+1)/(PM+NM+2) first, the rule most often followed by a better-than-expected outcome;
    ``"ig"``: IG against the action's match-all rule first; ``"confidence"`` (needs each rule's
    ``support`` and ``agree`` counts on the states to explain): the smoothed agreement with the
    agent (agree+1)/(support+2) first, then support, so rules that rarely fire or whose action
    the agent seldom takes sink. Ties go to the other keys, then to more specific rules, then
    to the store's slot order (stable sort)."""
    if order not in ORDERS:
        raise ValueError(f"order must be one of {', '.join(ORDERS)}; got {order!r}")
    n_free = [sum(int(m) == (1 << int(n)) - 1 for m, n in zip(r.masks, N_VALUES, strict=True))
              for r in rules]
    if order == "greedy":
        raise ValueError("order 'greedy' needs the states to explain: use greedy_order")
    if order == "confidence":
        if support is None or agree is None:
            raise ValueError("order 'confidence' needs the rules' support and agree counts")
        keys = [(-(g + 1) / (s + 2), -s, -r.ratio, f)
                for r, s, g, f in zip(rules, support, agree, n_free, strict=True)]
    elif order == "ratio":
        keys = [(-r.ratio, -r.ig, f) for r, f in zip(rules, n_free, strict=True)]
    else:
        keys = [(-r.ig, -r.ratio, f) for r, f in zip(rules, n_free, strict=True)]
    idx = sorted(range(len(rules)), key=keys.__getitem__)
    return [rules[i] for i in idx]


def to_rule(rule: LearnedRule, support: int = 0, confidence: float = 0.0) -> Rule:
    """A ``Rule`` of the shared model; features allowing every value are left out, so a rule
    that allows everything has no predicates (it fires everywhere)."""
    preds = []
    for feature, allowed in zip(FEATURES, rule.values(), strict=True):
        if len(allowed) < len(feature.values):
            preds.append(Predicate(feature.name, tuple(feature.values[v] for v in allowed)))
    return Rule(rule.action, predicates=tuple(preds), support=int(support),
                confidence=float(confidence),
                stats={"PM": rule.pm, "NM": rule.nm, "IG": rule.ig, "ratio": rule.ratio})


def store_ruleset(store: RuleStore, n_rows: int, n_cols: int, max_battery: int, *,
                  order: str = "ratio", min_ig: float | None = None,
                  codes: np.ndarray | None = None, actions: np.ndarray | None = None,
                  meta: dict | None = None) -> RuleSet:
    """The store's active rules as an ordered ``RuleSet``.

    With ``codes`` (feature codes of states to explain) and ``actions`` (the agent's greedy
    action there), each rule's ``support`` is the number of those states it fires on and its
    ``confidence`` the share of them where the agent picks the rule's action; without, the
    support is the rule's (decayed) match count PM + NM, rounded, and the confidence its
    success ratio."""
    learned = store.rules()
    if min_ig is not None:
        learned = [r for r in learned if r.ig >= min_ig]
    if codes is not None and len(learned):
        support, agree = rule_support(learned, codes, actions)
        if order == "greedy":
            pick = greedy_order(learned, support, agree, codes, actions)
            learned = [learned[i] for i in pick]
        else:
            idx = {id(r): i for i, r in enumerate(learned)}
            learned = order_rules(learned, order, support, agree)
            pick = np.array([idx[id(r)] for r in learned], dtype=np.int64)
        rules = [to_rule(r, s, (g / s) if s else 0.0)
                 for r, s, g in zip(learned, support[pick], agree[pick], strict=True)]
    else:
        learned = order_rules(learned, "ratio" if order == "greedy" else order)
        rules = [to_rule(r, round(r.pm + r.nm), r.ratio) for r in learned]
    return RuleSet(rules, n_rows, n_cols, max_battery, meta=dict(meta or {}))


@njit(cache=True)
def _support(masks, rule_actions, codes, counts, agree_counts):
    n_rules = masks.shape[0]
    support = np.zeros(n_rules, dtype=np.int64)
    agree = np.zeros(n_rules, dtype=np.int64)
    for u in range(codes.shape[0]):
        for i in range(n_rules):
            ok = True
            for d in range(codes.shape[1]):
                if (masks[i, d] >> codes[u, d]) & 1 == 0:
                    ok = False
                    break
            if ok:
                support[i] += counts[u]
                agree[i] += agree_counts[u, rule_actions[i]]
    return support, agree


def rule_support(rules: list[LearnedRule], codes: np.ndarray, actions: np.ndarray):
    """Per rule: states fired on, and how many of those the agent gives the rule's action.
    States are grouped by feature vector first (a Q-table's millions of states have far fewer
    distinct feature vectors)."""
    codes = np.asarray(codes, dtype=np.int64)
    radix = np.concatenate([[1], np.cumprod(N_VALUES[:-1])]).astype(np.int64)
    flat = codes @ radix
    uniq, first, inverse = np.unique(flat, return_index=True, return_inverse=True)
    counts = np.bincount(inverse, minlength=len(uniq)).astype(np.int64)
    per_action = np.zeros((len(uniq), 4), dtype=np.int64)
    np.add.at(per_action, (inverse, np.asarray(actions, dtype=np.int64)), 1)
    masks = np.array([r.masks for r in rules], dtype=np.int64)
    acts = np.array([r.action for r in rules], dtype=np.int64)
    return _support(masks, acts, np.ascontiguousarray(codes[first]), counts, per_action)


def greedy_order(rules: list[LearnedRule], support, agree, codes: np.ndarray,
                 actions: np.ndarray, limit: int | None = None) -> np.ndarray:
    """Indices of ``rules`` in a greedily built decision list: each step appends the rule that,
    on the experience states no earlier rule decides, picks the agent's greedy action on the
    most states beyond those where it picks another (right minus wrong), until no rule gains
    or ``limit`` rules are placed; the rest follow in ``"confidence"`` order. A decision list
    cut after k rules is then the best this greedy choice finds for k rules."""
    base = order_rules(rules, "confidence", support, agree)
    pos = {id(r): i for i, r in enumerate(rules)}
    base_idx = np.array([pos[id(r)] for r in base], dtype=np.int64)
    codes = np.asarray(codes, dtype=np.int64)
    radix = np.concatenate([[1], np.cumprod(N_VALUES[:-1])]).astype(np.int64)
    uniq, first, inverse = np.unique(codes @ radix, return_index=True, return_inverse=True)
    rows = codes[first]
    per_action = np.zeros((len(uniq), 4))
    np.add.at(per_action, (inverse.ravel(), np.asarray(actions, dtype=np.int64)), 1.0)
    margin = 2.0 * per_action - per_action.sum(axis=1, keepdims=True)  # right - wrong, per row
    masks = np.array([rules[i].masks for i in base_idx], dtype=np.int64)
    acts = np.array([rules[i].action for i in base_idx], dtype=np.int64)
    fires = np.ones((len(base_idx), len(rows)), dtype=bool)
    for d in range(rows.shape[1]):
        fires &= ((masks[:, d][:, None] >> rows[:, d][None, :]) & 1).astype(bool)
    gain = _margin_sums(fires, margin, acts)
    placed = np.zeros(len(base_idx), dtype=bool)
    out = []
    n_max = len(base_idx) if limit is None else min(limit, len(base_idx))
    while len(out) < n_max:
        g = np.where(placed, -np.inf, gain)
        k = int(np.argmax(g))  # ties: the earlier rule in confidence order
        if not g[k] > 0:
            break
        out.append(k)
        placed[k] = True
        newly = np.flatnonzero(fires[k])
        if len(newly):
            gain -= _margin_sums(fires[:, newly], margin[newly], acts)
            fires[:, newly] = False
    rest = [k for k in range(len(base_idx)) if not placed[k]]
    return base_idx[np.array(out + rest, dtype=np.int64)]


def _margin_sums(fires: np.ndarray, margin: np.ndarray, acts: np.ndarray) -> np.ndarray:
    """Per rule r: the sum of ``margin[u, acts[r]]`` over the rows u it fires on, in blocks of
    rules so that the float table stays small (thousands of rules x a Q-table's rows)."""
    out = np.zeros(len(acts))
    step = max(1, (1 << 22) // max(margin.shape[0], 1))
    for lo in range(0, len(acts), step):
        block = slice(lo, lo + step)
        out[block] = (fires[block] * margin[:, acts[block]].T).sum(axis=1)
    return out


def online_rules(experience: Experience) -> RuleSet | None:
    """The rules a two-level agent learnt, if the experience leads to any."""
    found = experience.extra.get("rer_rules")
    if found is None or isinstance(found, RuleSet):
        return found
    from extractors.formats import from_json  # a JSON document, e.g. read from a results file

    return from_json(found)


def replay_arrays(experience: Experience, params: RERParams, max_transitions: int | None):
    """Feature codes, actions, positive flags and episode ends of the transitions to replay."""
    tr = experience.transitions
    if tr is None or len(tr.action) == 0:
        raise ValueError("rer offline mode needs experience.transitions (recorded steps); "
                         "collect them with extractors.experience.collect_experience")
    order = np.argsort(np.asarray(tr.episode), kind="stable")
    if max_transitions is not None:
        order = order[:max_transitions]
    s, ns = np.asarray(tr.state)[order], np.asarray(tr.next_state)[order]
    a = np.asarray(tr.action, dtype=np.int64)[order]
    q = np.asarray(experience.q_values, dtype=np.float64)
    if q.shape != (len(experience.states), 4):
        q = np.asarray(experience.teacher(experience.states), dtype=np.float64)
    positive = td_positive(params, np.asarray(tr.reward)[order],
                                          q[s, a], q[ns].max(axis=1),
                                          np.asarray(tr.terminated, dtype=bool)[order])
    episode = np.asarray(tr.episode)[order]
    ends = np.ones(len(order), dtype=bool)
    ends[:-1] = episode[1:] != episode[:-1]
    return experience.symbolic[s], a, positive, ends


@declared
class RERExtractor(Extractor, RERThresholds):
    """Sun's RER rules over the named symbolic features; see ``docs/rer.md``."""

    name = "rer"
    # RERParams holds the spec's thresholds (t_gen 4, t_shrink 1). With them a rule's IG
    # against its action's match-all rule, at most -log2 of that action's positive share (about
    # 3.2 bits here), never reaches t_gen: rules stay exact and cover a sixth of unseen states.
    # The extractor's defaults generalise and build the decision list greedily from agreement
    # with the agent (results/benchmarks/rer_generalisation.md has the sweep); the spec's are
    # one setting away.
    constraints = {**RERThresholds.constraints, "gamma": RER_CONSTRAINTS["gamma"],
                   "mode": OneOf(*MODES), "max_transitions": Int(1, none_ok=True),
                   "order": OneOf(*ORDERS), "min_ig": Real(none_ok=True),
                   "max_rules": Int(1, none_ok=True)}
    mode: str = "auto"
    gamma: float = 0.99          # the TD test's discount (offline: the agent's is unknown)
    t_gen: float = 1.0
    t_shrink: float = 0.0
    max_transitions: int | None = 100_000
    order: str = "greedy"
    min_ig: float | None = None
    max_rules: int | None = None

    def fit(self, experience: Experience) -> RERExtractor:
        self._validate()
        params = self.rer_params(self.gamma)
        cfg = experience.env_config
        found = online_rules(experience) if self.mode != "offline" else None
        if self.mode == "online" and found is None:
            raise ValueError("rer mode 'online' needs the rules the 'two-level' agent learns; "
                             "this experience has none: use mode 'offline' or 'auto'")
        meta = {"extractor": self.name, "params": self.get_params()}
        if found is not None:
            self.rules_ = self._finish(self._rescore(found, experience, meta), experience)
            return self
        codes, actions, positive, ends = replay_arrays(experience, params, self.max_transitions)
        store = RuleStore(params)
        store.replay(codes, actions, positive, ends)
        self.store_ = store
        meta.update(mode="offline", n_transitions=int(len(actions)),
                    positive_share=float(positive.mean()), order=self.order)
        self.rules_ = self._finish(
            store_ruleset(store, cfg.n_rows, cfg.n_cols, cfg.max_battery, order=self.order,
                          min_ig=self.min_ig, codes=experience.symbolic,
                          actions=experience.actions, meta=meta), experience)
        return self

    def _finish(self, ordered: RuleSet, experience: Experience) -> RuleSet:
        """The first ``max_rules - 1`` rules of the decision list, then the default rule: the
        agent's most frequent greedy action on the experience states none of them covers."""
        body = ordered.body
        n_learned = len(body)
        if self.max_rules is not None:
            body = body[:self.max_rules - 1]
        meta = {**ordered.meta, "n_learned_rules": n_learned}
        kept = ordered.with_rules(body, meta)
        return fit_default(kept, experience.states, experience.symbolic,
                           np.asarray(experience.actions, dtype=np.int64))

    def _rescore(self, found: RuleSet, experience: Experience, meta: dict) -> RuleSet:
        """The online rules, with support and confidence measured on this experience."""
        rules = [r for r in found.body
                 if self.min_ig is None or r.stats.get("IG", np.inf) >= self.min_ig]
        learned = [_learned_of(r) for r in rules]
        if learned:
            support, agree = rule_support(learned, experience.symbolic, experience.actions)
        else:
            support = agree = []
        out = [Rule(r.action, predicates=r.predicates, support=int(s),
                    confidence=(g / s) if s else 0.0, stats=dict(r.stats))
               for r, s, g in zip(rules, support, agree, strict=True)]
        order = found.meta.get("order", "ratio")
        if self.order in ("confidence", "greedy") and learned:
            # The agent's own order ranks by its success ratios; re-rank by agreement here.
            if self.order == "greedy":
                pick = greedy_order(learned, support, agree, experience.symbolic,
                                    experience.actions)
            else:
                ranked = order_rules(learned, "confidence", support, agree)
                pos = {id(r): i for i, r in enumerate(learned)}
                pick = [pos[id(r)] for r in ranked]
            out = [out[i] for i in pick]
            order = self.order
        meta.update(mode="online", order=order, learned_meta=found.meta)
        return found.with_rules(out, meta)


def _learned_of(rule: Rule) -> LearnedRule:
    names = [f.name for f in FEATURES]
    masks = [(1 << len(f.values)) - 1 for f in FEATURES]
    for p in rule.predicates:
        masks[names.index(p.feature)] = int(sum(1 << int(c) for c in p.codes))
    st = rule.stats
    return LearnedRule(rule.action, tuple(masks), float(st.get("PM", 0.0)),
                       float(st.get("NM", 0.0)), float(st.get("IG", 0.0)))
