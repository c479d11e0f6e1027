"""Decision-tree rules: CART on the agent's greedy actions over a vocabulary's features
(``dzenv.vocabularies``: ``symbolic`` unless ``vocabulary`` names another).

Each feature is one-hot encoded (a column per value), so every split reads ``feature = value``
or its negation and a root-to-leaf path becomes predicates ``feature in {values}``; ordinal codes
would split ``survivor <= 2.5``, grouping directions by their arbitrary numbering. One rule per
leaf; the leaves partition the feature space, so the largest leaf can become the fitted default
rule (``IF TRUE``) at the end of the list without changing a single decision: the rule count is
the leaf count, and the rules always decide.

Identical feature rows are fitted once with their count as ``sample_weight`` (an exact
equivalent for CART), so millions of Q-table states cost what a few thousand rows cost.

``viper=True``: VIPER's Q-DAgger (Bastani et al. 2018), see docs/rules.md. ``form="list"``: a
decision list grown rule by rule from partial trees (``extractors.rulelist``), the plain tree
one of its candidates.
"""

from __future__ import annotations

import numpy as np
from sklearn.tree import DecisionTreeClassifier

from dzenv.batch import StateBatch
from dzenv.plumbing.params import Int, IntList, OneOf, Real, declared
from dzenv.vocabularies import DEFAULT_VOCABULARY, VOCABULARIES, Vocabulary, vocabulary
from extractors.base import Experience, Extractor, agreement, importance
from extractors.experience import rollout, training_seeds
from extractors.rulelist import best_list
from extractors.ruleset import Predicate, Rule, RuleSet, with_default
from extractors.validator import VALID, classify_pairs

SYMBOLIC = vocabulary(DEFAULT_VOCABULARY)
VIPER_OFFSET = 10_000       # VIPER's rollout layouts sit after collect_experience's
VIPER_EVAL_OFFSET = 90_000  # and the layouts that pick the best iteration after those
_NO_SPLIT = 1.0             # a min_impurity_decrease above any Gini decrease: one leaf
LABELS = ("greedy", "valid")
WEIGHTINGS = ("count", "gap", "visits", "gap-visits")
FORMS = ("tree", "list")


def valid_actions(states: StateBatch, q: np.ndarray, env_config) -> np.ndarray:
    """Per state, the agent's best action among those the validator counts valid (a rescue, or
    a move that changes grid or position without hitting an obstacle: ``classify_pairs``), or
    its greedy action where none is. Where nothing is left to rescue, a return-maximising agent
    camps on a charger by bumping; these labels step off and back instead."""
    q = np.asarray(q, dtype=np.float64).reshape(-1, 4)
    keys = states.keys(1)
    cats = classify_pairs(np.repeat(keys, 4), np.tile(np.arange(4), len(keys)),
                          env_config.n_rows, env_config.n_cols, env_config.max_battery,
                          env_config.thesis, env_config=env_config).reshape(-1, 4)
    ok = cats == VALID
    best = np.argmax(np.where(ok, q, -np.inf), axis=1)
    return np.where(ok.any(axis=1), best, np.argmax(q, axis=1)).astype(np.int64)


def state_weights(experience: Experience, weighting: str) -> np.ndarray:
    """Each experience state's weight in the fit (``TreeExtractor``'s ``weighting``)."""
    n = len(experience.states)
    weights = np.ones(n)
    if weighting in ("visits", "gap-visits") and experience.transitions is not None:
        # The held-out states the rules are scored on count every visit; distinct states
        # weighed alike overweight the rare ones (a table's unvisited states weigh 0).
        visits = np.bincount(experience.transitions.state, minlength=n)[:n].astype(np.float64)
        weights = visits if visits.sum() > 0 else weights
    if weighting in ("gap", "gap-visits"):
        gap = importance(np.asarray(experience.q_values, dtype=np.float64))
        weights = weights * gap if (weights * gap).sum() > 0 else weights  # all ties: imitate
    return weights


def one_hot(features: np.ndarray, vocab: Vocabulary = SYMBOLIC) -> np.ndarray:
    return vocab.one_hot(features)


def _aggregate(features: np.ndarray, labels: np.ndarray, weights: np.ndarray,
               vocab: Vocabulary = SYMBOLIC, *more: np.ndarray):
    """Unique (feature row, label) pairs with summed weights and counts; each array of
    ``more`` weights summed the same way follows the counts."""
    rows, row_labels, inv = vocab.unique_rows(features, np.asarray(labels, dtype=np.int64))
    return (rows, row_labels, np.bincount(inv, weights=weights),
            np.bincount(inv).astype(np.float64), *(np.bincount(inv, weights=m) for m in more))


def fit_default(body: RuleSet, states: StateBatch, features: np.ndarray, labels: np.ndarray,
                weights: np.ndarray | None = None) -> RuleSet:
    """``with_default`` for predicate rules, on one state per distinct (feature row, label),
    the rows in ``body``'s vocabulary: predicate rules read the features alone, so this is
    exact, and a Q-table of millions of states costs what a few thousand rows cost. The
    default's support counts states."""
    w = np.ones(len(features)) if weights is None else np.asarray(weights, dtype=np.float64)
    labels = np.asarray(labels, dtype=np.int64)
    _, pair_labels, inv = body.vocab.unique_rows(features, labels)
    first = np.unique(inv, return_index=True)[1]  # each pair's first state
    out = with_default(body, states[first], pair_labels, np.bincount(inv, weights=w))
    free = out.decided_by_default(states[first])
    out.default.support = int(np.bincount(inv, minlength=len(pair_labels))[free].sum())
    return out


def leaf_predicates(tree: DecisionTreeClassifier, vocab: Vocabulary = SYMBOLIC
                    ) -> dict[int, tuple[Predicate, ...]]:
    """Root-to-leaf paths as predicates, by leaf node id."""
    t = tree.tree_
    sizes = vocab.sizes
    columns = vocab.columns()
    out: dict[int, tuple[Predicate, ...]] = {}
    stack = [(0, tuple(frozenset(range(s)) for s in sizes))]
    while stack:
        node, allowed = stack.pop()
        if t.children_left[node] < 0:
            preds = tuple(Predicate(f.name, tuple(f.values[v] for v in sorted(allowed[j])))
                          for j, f in enumerate(vocab.features) if len(allowed[j]) < sizes[j])
            out[node] = preds
            continue
        j, v, ordinal = columns[t.feature[node]]
        # threshold 0.5 on a 0/1 column: left is "feature != value" ("feature < value" for an
        # ordinal feature), right "feature = value" ("feature >= value").
        above = frozenset(range(v, sizes[j])) if ordinal else frozenset({v})
        left = allowed[:j] + (allowed[j] - above,) + allowed[j + 1:]
        right = allowed[:j] + (allowed[j] & above,) + allowed[j + 1:]
        stack.append((t.children_right[node], right))
        stack.append((t.children_left[node], left))
    return out


@declared
class TreeExtractor(Extractor):
    """Parameters: ``max_rules`` (None: ``max_leaf_nodes`` decides; set, it replaces
    ``max_leaf_nodes``: rules = leaves, the default rule included), ``weighting`` ("count":
    every state weighs 1; "gap": each state weighs the agent's gap max - min of its action
    values, as VIPER weighs, so near-ties hardly count; "visits": each state weighs how often
    the experience's rollouts stood in it, the agent's own state distribution, which the
    held-out states follow; "gap-visits": both; VIPER always uses the gap on its rollouts),
    ``max_depth`` (None),
    ``max_leaf_nodes`` (32), ``ccp_alpha`` (0.0), ``min_weight_fraction_leaf`` (0.0),
    ``random_state`` (0); ``labels`` ("greedy": the agent's greedy action; "valid": its best
    action among those the thesis's validity counts valid, ``valid_actions``; fidelity is
    still measured against the greedy action); ``viper`` (False) with ``viper_iterations`` (5),
    ``viper_episodes`` (20 rollouts per iteration) and ``viper_eval_episodes`` (50 layouts, none
    of the rollouts', to pick the best iteration); ``vocabulary`` ("symbolic"; "perception",
    "concepts", "window" or "perception-plus", ``dzenv.vocabularies``): the features the rules
    may read; ``form`` ("tree": one rule per leaf; "list": a decision list grown from partial
    trees of ``list_leaves`` leaves each, (4, 8, 16, 32, 64), the candidate lists and the plain
    tree compared by their ``pick_weighting``-weighted agreement on the training states,
    "gap-visits" by default; ``extractors.rulelist``)."""

    name = "tree"
    constraints = {
        "max_rules": Int(1, none_ok=True), "weighting": OneOf(*WEIGHTINGS),
        "max_depth": Int(1, none_ok=True), "max_leaf_nodes": Int(2, none_ok=True),
        "ccp_alpha": Real(0.0), "min_weight_fraction_leaf": Real(0.0, 0.5),
        "random_state": Int(0, none_ok=True), "viper": OneOf(True, False),
        "viper_iterations": Int(1), "viper_episodes": Int(1), "viper_eval_episodes": Int(1),
        "labels": OneOf(*LABELS), "vocabulary": OneOf(*VOCABULARIES), "form": OneOf(*FORMS),
        "list_leaves": IntList(2), "pick_weighting": OneOf(*WEIGHTINGS)}
    max_rules: int | None = None
    weighting: str = "count"
    labels: str = "greedy"
    max_depth: int | None = None
    max_leaf_nodes: int | None = 32
    ccp_alpha: float = 0.0
    min_weight_fraction_leaf: float = 0.0
    random_state: int | None = 0
    viper: bool = False
    viper_iterations: int = 5
    viper_episodes: int = 20
    viper_eval_episodes: int = 50
    vocabulary: str = DEFAULT_VOCABULARY
    form: str = "tree"
    list_leaves: tuple[int, ...] = (4, 8, 16, 32, 64)
    pick_weighting: str = "gap-visits"

    def _validate(self) -> None:
        super()._validate()
        if isinstance(self.list_leaves, list):
            self.list_leaves = tuple(self.list_leaves)  # JSON gives lists
        if self.form == "list" and self.viper:
            raise ValueError("form='list' grows its own rules; VIPER's iterations fit trees "
                             "(use form='tree' with viper=True)")
        room = VIPER_EVAL_OFFSET - VIPER_OFFSET
        if self.viper_iterations * self.viper_episodes > room:
            raise ValueError(f"viper_iterations * viper_episodes must be at most {room} (the "
                             f"rollout layouts would reach the selection layouts), got "
                             f"{self.viper_iterations * self.viper_episodes}")

    def _tree(self) -> DecisionTreeClassifier:
        leaves = self.max_leaf_nodes if self.max_rules is None else self.max_rules
        one_leaf = leaves == 1  # scikit-learn wants max_leaf_nodes >= 2: forbid every split
        return DecisionTreeClassifier(
            max_depth=self.max_depth, max_leaf_nodes=None if one_leaf else leaves,
            min_impurity_decrease=_NO_SPLIT if one_leaf else 0.0,
            ccp_alpha=float(self.ccp_alpha),
            min_weight_fraction_leaf=float(self.min_weight_fraction_leaf),
            random_state=self.random_state)

    @property
    def vocab(self) -> Vocabulary:
        return vocabulary(self.vocabulary)

    def _fit_tree(self, features, labels, weights):
        rows, u_labels, w, _ = _aggregate(features, labels, weights, self.vocab)
        tree = self._tree()
        tree.fit(self.vocab.one_hot(rows), u_labels, sample_weight=w)
        return tree

    def fit(self, experience: Experience) -> TreeExtractor:
        if len(experience.states) == 0:
            raise ValueError("the experience holds no states to fit a tree on")
        states = experience.states
        cfg = experience.env_config
        features = self.vocab.compute(states, cfg.max_battery, cfg.step_limit)
        q = np.asarray(experience.q_values, dtype=np.float64)
        labels = np.asarray(experience.actions, dtype=np.int64)
        if self.labels == "valid":
            labels = valid_actions(states, q, experience.env_config)
        weights = state_weights(experience, self.weighting)
        history: list = []
        if self.viper:
            tree, states, features, labels, weights, history = self._viper(experience)
        else:
            tree = self._fit_tree(features, labels, weights)
        self.tree_ = tree
        meta = {"extractor": self.name, "params": self.get_params(),
                "n_leaves": int(tree.get_n_leaves()), "depth": int(tree.get_depth()),
                "viper": history}
        if self.form == "list":
            out = self._fit_list(experience, features, labels, weights, tree, meta)
            if out is not None:
                self.rules_ = out
                return self
        rules = self._rules(tree, features, labels)
        # The largest leaf becomes the default rule: the other leaves are the body, and the
        # default, fitted on the states they leave (exactly that leaf's), takes its action.
        body = RuleSet(rules[1:], cfg.n_rows, cfg.n_cols, cfg.max_battery, meta=meta,
                       vocabulary=self.vocabulary, step_limit=cfg.step_limit)
        out = fit_default(body, states, features, labels, weights)
        # A float tie between the leaf's weighted counts and the refit's could pick another
        # action; the tree's own choice is the one that keeps every decision unchanged.
        out.default.action = rules[0].action
        out.default.stats["leaf"] = rules[0].stats["leaf"]
        self.rules_ = out
        return self

    def _fit_list(self, experience, features, labels, weights, tree, meta) -> RuleSet | None:
        """The best decision list, or None where the plain tree agrees at least as well (by
        ``pick_weighting``) and stays the rule set; ``meta["list"]`` says which and why."""
        leaves = self.max_leaf_nodes if self.max_rules is None else self.max_rules
        if leaves is None:  # no rule budget: a list has no size to match the tree at
            meta["list"] = {"chosen": "tree", "why": "no rule budget (max_rules and "
                                                     "max_leaf_nodes None)"}
            return None
        cfg = experience.env_config
        pick = state_weights(experience, self.pick_weighting)
        rows, u_labels, w_fit, counts, w_pick = _aggregate(features, labels, weights,
                                                           self.vocab, pick)
        x = self.vocab.one_hot(rows)
        grown, candidates = best_list(x, u_labels, w_fit, w_pick, int(leaves),
                                      self.list_leaves, self.random_state)
        tree_score = agreement(tree.predict(x), u_labels, w_pick)
        meta["list"] = {"candidates": candidates, "tree_pick_agreement": tree_score,
                        "chosen": "list" if grown.score > tree_score else "tree",
                        "list_leaves": grown.leaves}
        if grown.score <= tree_score:
            return None
        paths = {id(t): leaf_predicates(t, self.vocab) for t, _, _ in grown.steps}
        rules = []
        for i, (sub, leaf, action) in enumerate(grown.steps):
            here = grown.rule_of == i
            support = float(counts[here].sum())
            rules.append(Rule(action=action, predicates=paths[id(sub)][leaf],
                              support=int(support),
                              confidence=float(counts[here & (u_labels == action)].sum())
                              / support if support else 0.0, stats={"list_step": i}))
        body = RuleSet(rules, cfg.n_rows, cfg.n_cols, cfg.max_battery, meta=meta,
                       vocabulary=self.vocabulary, step_limit=cfg.step_limit)
        out = fit_default(body, experience.states, features, labels, pick)
        out.default.action = grown.default  # the list's own choice, whatever a float tie says
        return out

    def _rules(self, tree, features, labels) -> list[Rule]:
        """One rule per leaf: support = training states reaching it, confidence = the share of
        them whose label is the leaf's action (its purity, by state counts)."""
        rows, u_labels, _, counts = _aggregate(features, labels, np.ones(len(features)), self.vocab)
        leaves = tree.apply(self.vocab.one_hot(rows))
        paths = leaf_predicates(tree, self.vocab)
        rules = []
        for leaf, preds in paths.items():
            action = int(tree.classes_[int(np.argmax(tree.tree_.value[leaf, 0]))])
            here = leaves == leaf
            support = int(counts[here].sum())
            agree = float(counts[here & (u_labels == action)].sum())
            rules.append(Rule(action=action, predicates=preds, support=support,
                              confidence=agree / support if support else 0.0,
                              stats={"leaf": int(leaf)}))
        rules.sort(key=lambda r: (-r.support, r.stats["leaf"]))
        return rules

    # --- VIPER -------------------------------------------------------------------------------
    def _student_policy(self, tree, cfg):
        vocab = self.vocab

        def policy(states: StateBatch) -> np.ndarray:
            rows = vocab.compute(states, cfg.max_battery, cfg.step_limit)
            return tree.predict(vocab.one_hot(rows)).astype(np.int64)
        return policy

    def _viper(self, experience: Experience):
        """Q-DAgger: roll out the current policy (the teacher first), label the visited states
        with the teacher's greedy action, weight them by its gap max - min of the action
        values (VIPER's l(s); for a policy-gradient teacher whose ``action_values`` are logits,
        such as PPO, max - min of the logits is exactly the gap between the log-probabilities
        of its likeliest and least likely actions, the substitute Bastani et al. suggest),
        aggregate, refit. Each tree is scored on ``viper_eval_episodes`` selection layouts that
        no rollout of the dataset uses: the mean return of the tree's own play there, and its
        plain and weighted fidelity on the teacher's states there. The kept iteration has the
        best mean return; iterations within one standard error of it count as tied, and the
        most faithful of those (weighted fidelity) wins."""
        mb = experience.env_config.max_battery
        teacher = experience.teacher

        def teacher_policy(states):
            return np.argmax(teacher(states), axis=1).astype(np.int64)

        rng = np.random.default_rng([experience.seed, 0x71BE])
        n_ep = int(self.viper_episodes)
        eval_seeds = training_seeds(experience.seed, int(self.viper_eval_episodes),
                                    VIPER_EVAL_OFFSET)
        sel = rollout(experience.make_env, eval_seeds, teacher_policy).states
        sel_q = np.asarray(teacher(sel), dtype=np.float64)
        sel_label = np.argmax(sel_q, axis=1)
        sel_w = importance(sel_q)
        all_states, all_labels, all_w = [], [], []
        fits, history = [], []
        policy = teacher_policy
        for it in range(int(self.viper_iterations)):
            seeds = training_seeds(experience.seed, n_ep, VIPER_OFFSET + it * n_ep)
            ro = rollout(experience.make_env, seeds, policy, rng=rng)
            q = np.asarray(teacher(ro.states), dtype=np.float64)
            all_states.append(ro.states)
            all_labels.append(valid_actions(ro.states, q, experience.env_config)
                              if self.labels == "valid" else
                              np.argmax(q, axis=1).astype(np.int64))
            all_w.append(importance(q))
            states = StateBatch.concat(all_states)
            features = self.vocab.compute(states, mb, experience.env_config.step_limit)
            labels = np.concatenate(all_labels)
            w = np.concatenate(all_w)
            # States where every action is worth the same teach nothing; if all are such, fall
            # back to plain imitation rather than fit on zero weight.
            w = w if w.sum() > 0 else np.ones_like(w)
            tree = self._fit_tree(features, labels, w)
            policy = self._student_policy(tree, experience.env_config)
            played = rollout(experience.make_env, eval_seeds, policy)
            agree = policy(sel) == sel_label
            returns = played.returns
            history.append({
                "iteration": it, "mean_return": float(returns.mean()),
                "se_return": float(returns.std(ddof=1) / np.sqrt(len(returns)))
                if len(returns) > 1 else 0.0,
                "rescue_rate": float((played.rescued / played.survivors).mean()),
                "fidelity": float(agree.mean()),
                "weighted_fidelity": float((agree * sel_w).sum() / sel_w.sum())
                if sel_w.sum() > 0 else float(agree.mean()),
                "n_states": int(len(features)), "n_leaves": int(tree.get_n_leaves())})
            fits.append((tree, states, features, labels, w))
        top = max(history, key=lambda h: h["mean_return"])
        tied = [h for h in history if h["mean_return"] >= top["mean_return"] - top["se_return"]]
        pick = max(tied, key=lambda h: (h["weighted_fidelity"], h["mean_return"],
                                        -h["iteration"]))["iteration"]
        for h in history:
            h["chosen"] = h["iteration"] == pick
        return (*fits[pick], history)


@declared
class ViperExtractor(TreeExtractor):
    """``tree`` with ``viper=True`` (Q-DAgger), under its own name for side-by-side studies."""

    name = "viper"
    viper: bool = True
