"""The RuleValidator: one scorer for every agent and extractor.

- ``validity``: the thesis's measure (chapter 6). Each (rule, state) pair the rule covers is put
  into the world (battery full: the thesis's state is grid + position) and the rule's action
  applied once with ``dzenv.world.step_world``: a rescue is valid, an obstacle hit an obstacle
  violation, an unchanged grid and position a static violation, anything else valid.
- fidelity and coverage on held-out states (fresh layouts, the agent's own play);
- the rules as a policy, next to the agent;
- size and cost.

``RuleValidator.score`` returns all of it as one flat record. See docs/rules.md. The thesis's
chart of the triple is ``benchmarks.plots.plot_validity``.
"""

from __future__ import annotations

import math
from dataclasses import field

import numpy as np
from numba import njit

import dzenv
from dzenv.batch import StateBatch
from dzenv.config import EnvConfig
from dzenv.episode import make_world
from dzenv.evaluate import eval_seed, evaluate_agent, evaluate_policy
from dzenv.features import FEATURE_NAMES
from dzenv.keys import unpack_key
from dzenv.plumbing.params import Declared, Int, OneOf, Real, declared
from dzenv.rollout import episode_cap
from dzenv.world import DEFAULT_REWARDS, MAX_OUTCOMES, move_outcomes, step_world
from extractors.base import importance
from extractors.experience import rollout
from extractors.formats import text_lines
from extractors.ruleset import NO_RULE, RuleSet, state_keys

VALID, OBSTACLE, STATIC = 0, 1, 2
ORDERS = ("obstacle-first", "thesis")
FALLBACKS = ("random", "agent")
RECORD_KEYS = (
    "valid_pct", "obstacle_pct", "static_pct", "validity_pairs",
    "fidelity", "fidelity_all", "coverage", "heldout_states",
    "train_fidelity", "train_coverage",
    "rules_mean_return", "rules_rescue_rate", "rules_success_rate", "rules_fallback_pct",
    "agent_mean_return", "agent_rescue_rate", "agent_success_rate",
    "n_rules", "n_conditions", "text_lines", "extraction_seconds",
    # The thesis's triple in both check orders, whatever ``order`` the headline keys use: the
    # listing checks "state changed" first (a border bump while standing on an obstacle is
    # static there, an obstacle violation obstacle-first).
    "valid_pct_thesis_order", "obstacle_pct_thesis_order", "static_pct_thesis_order",
    "valid_pct_obstacle_first", "obstacle_pct_obstacle_first", "static_pct_obstacle_first",
    # The share of validity pairs held by the largest rule, and its action (0..3): one rule
    # holding nearly every state is what the thesis's collapse looks like.
    "largest_rule_share", "largest_rule_action",
    # Fidelity weighted by the agent's stake in each state (VIPER's l(s)); the rule policy's
    # steps decided by the default rule; the rule body with a random action where it is silent
    # (the pre-default figure); the agent's exploring policy (epsilon 0.05 or PPO's sampling).
    "fidelity_weighted", "rules_default_pct", "rules_fallback_rescue_rate",
    "agent_explore_rescue_rate",
    # Validity on the pairs whose state has a survivor left that a walk can reach. Where none is
    # left to reach, a return-maximising agent camps on a charger by bumping (each bump costs
    # the move penalty only, a step away and back more): a static violation by design.
    "valid_pct_reachable", "reachable_pairs_pct",
    # Simulatability: what a person reads to decide one held-out state by hand, going down
    # the list to the first rule that fires (every rule where none does).
    "rules_read_mean", "conditions_read_mean", "conditions_per_rule",
    # The agent's own validity on the same held-out states (``agent_validity``), all pairs and
    # where a survivor is reachable: what rules faithful to it would inherit.
    "agent_valid_pct", "agent_valid_pct_reachable",
    # The most weighted fidelity any rule set in this one's language (its vocabulary's feature
    # rows, or exact states) could have on these held-out states (``fidelity_ceiling``).
    "fidelity_ceiling",
)
# The keys that need episodes played (NaN with ``score(..., policy=False)``).
POLICY_KEYS = ("rules_mean_return", "rules_rescue_rate", "rules_success_rate",
               "rules_fallback_pct", "agent_mean_return", "agent_rescue_rate",
               "agent_success_rate", "rules_default_pct", "rules_fallback_rescue_rate",
               "agent_explore_rescue_rate")
EXPLORE_EPSILON = 0.05


@njit(cache=True)
def _classify_move(grid, row, col, direction, max_battery, thesis, state_first):
    """The class of one move in ``direction`` from (row, col) on ``grid`` (changed in place)."""
    before = grid.copy()
    r, c, _b, _rew, hit, rescued = step_world(grid, row, col, max_battery, direction,
                                              max_battery, thesis, DEFAULT_REWARDS)
    changed = r != row or c != col
    if not changed:
        for j in range(grid.shape[0]):
            for k in range(grid.shape[1]):
                if grid[j, k] != before[j, k]:
                    changed = True
    if state_first:
        # The thesis's listing: state change first, then rescue, then obstacle.
        if not changed:
            return STATIC
        return VALID if rescued or not hit else OBSTACLE
    if rescued:
        return VALID
    if hit:
        return OBSTACLE
    return STATIC if not changed else VALID


@njit(cache=True)
def _classify(world, keys, actions, n_rows, n_cols, state_first):
    """``float64[N, 3]``: per pair, the probability of each class (``VALID``, ``OBSTACLE``,
    ``STATIC``) over the outcomes of its action in the transition model
    (``dzenv.world.move_outcomes``); one class with probability 1 where moves are
    deterministic."""
    out = np.zeros((keys.size, 3))
    dirs, probs = np.zeros(MAX_OUTCOMES, np.int64), np.zeros(MAX_OUTCOMES)
    for i in range(keys.size):
        n = move_outcomes(world, actions[i], dirs, probs)
        for o in range(n):
            grid, row, col, _ = unpack_key(keys[i], n_rows, n_cols, 1)
            out[i, _classify_move(grid, row, col, dirs[o], world.max_battery, world.thesis,
                                  state_first)] += probs[o]
    return out


def validity_pairs(ruleset: RuleSet, states: StateBatch | None = None):
    """``(keys, actions, rule_index)`` of every (rule, state) pair to check.

    Exact-state rules: each of their states. Predicate rules: the distinct grid + position keys
    of ``states`` where that rule is the first to fire (``RuleSet.predict``'s choice).
    """
    keys, actions, owners = [], [], []
    for i, rule in enumerate(ruleset.rules):
        if rule.is_exact:
            keys.append(rule.states)
            actions.append(np.full(len(rule.states), rule.action, dtype=np.int64))
            owners.append(np.full(len(rule.states), i, dtype=np.int64))
    if any(not r.is_exact for r in ruleset.rules):
        if states is None:
            raise ValueError("predicate rules need evaluation states: pass states=StateBatch")
        which = ruleset.which_rule(states)
        pred = np.array([not r.is_exact for r in ruleset.rules] + [False])[which]
        # One pair per (rule, grid + position): the battery is not part of the thesis's state.
        pairs = np.unique(np.stack([which[pred], state_keys(states)[pred]], axis=1), axis=0)
        rule_actions = np.array([r.action for r in ruleset.rules], dtype=np.int64)
        owners.append(pairs[:, 0])
        keys.append(pairs[:, 1])
        actions.append(rule_actions[pairs[:, 0]])
    if not keys:
        empty = np.empty(0, dtype=np.int64)
        return empty, empty, empty
    return np.concatenate(keys), np.concatenate(actions), np.concatenate(owners)


def class_weights(keys, actions, n_rows: int, n_cols: int, env_config: EnvConfig,
                  order: str = "obstacle-first") -> np.ndarray:
    """``float64[N, 3]``: each pair's probability of being ``VALID``/``OBSTACLE``/``STATIC``
    under ``env_config``'s rules and transition model, compiled: millions of pairs in
    seconds. Where a move has several outcomes (slip), a pair counts by their probabilities:
    validity is then the expected share of valid moves."""
    if order not in ORDERS:
        raise ValueError(f"order must be one of {', '.join(ORDERS)}; got {order!r}")
    return _classify(make_world(env_config), np.asarray(keys, dtype=np.int64),
                     np.asarray(actions, dtype=np.int64), n_rows, n_cols, order == "thesis")


def classify_pairs(keys, actions, n_rows: int, n_cols: int, max_battery: int, thesis: bool,
                   order: str = "obstacle-first", env_config: EnvConfig | None = None
                   ) -> np.ndarray:
    """``VALID``/``OBSTACLE``/``STATIC`` per pair: its most likely class (its one class where
    moves are deterministic). ``env_config`` gives the transition model (deterministic moves
    under ``thesis``'s rules without it)."""
    cfg = env_config or EnvConfig(rules="thesis" if thesis else "v1", max_battery=max_battery)
    weights = class_weights(keys, actions, n_rows, n_cols, cfg, order)
    return np.argmax(weights, axis=1).astype(np.int8) if len(weights) else \
        np.empty(0, np.int8)


def validity_of(ruleset: RuleSet, *, rules: str = "v1", max_battery: int = 20,
                states: StateBatch | None = None, order: str = "obstacle-first",
                reachable: bool = True, env_config: EnvConfig | None = None) -> dict:
    """The thesis's triple for a rule set under rule set ``rules`` ("v1" or "thesis"), with
    validity where a survivor is reachable (``reachable=False`` skips it: the valid pairs are
    the same in both check orders, so a caller scoring both needs it once). ``env_config``,
    when given, supplies the rules, battery and transition model instead."""
    if rules not in ("v1", "thesis"):
        raise ValueError(f"rules must be one of v1, thesis; got {rules!r}")
    cfg = env_config or EnvConfig(rules=rules, max_battery=max_battery)
    keys, actions, _ = validity_pairs(ruleset, states)
    return pair_validity(keys, actions, ruleset.n_rows, ruleset.n_cols, cfg, order, reachable)


def agent_validity(states: StateBatch, actions: np.ndarray, env_config: EnvConfig,
                   order: str = "obstacle-first") -> dict:
    """The agent's own validity on ``states``: one pair per distinct (grid + position, its
    action), as rules are checked, so the two compare on the same states. Rules faithful to an
    agent that bumps bump too; this says how much of theirs is the agent's."""
    pairs = np.unique(np.stack([state_keys(states), np.asarray(actions, dtype=np.int64)],
                               axis=1), axis=0) if len(states) else np.zeros((0, 2), np.int64)
    return pair_validity(pairs[:, 0], pairs[:, 1], env_config.n_rows, env_config.n_cols,
                         env_config, order, True)


def pair_validity(keys, actions, n_rows: int, n_cols: int, cfg: EnvConfig,
                  order: str = "obstacle-first", reachable: bool = True) -> dict:
    """``validity_of``'s record for (grid + position key, action) pairs."""
    max_battery = cfg.max_battery
    weights = class_weights(keys, actions, n_rows, n_cols, cfg, order)
    counts = weights.sum(axis=0) if len(weights) else np.zeros(3)
    n = len(weights)
    pct = (lambda k: 100.0 * counts[k] / n) if n else (lambda k: math.nan)
    out = {"valid_pct": float(pct(VALID)), "obstacle_pct": float(pct(OBSTACLE)),
           "static_pct": float(pct(STATIC)), "n_pairs": n}
    if reachable:
        reach = _survivor_reachable(keys, n_rows, n_cols, max_battery)
        n_reach = int(reach.sum())
        out["valid_pct_reachable"] = 100.0 * float(weights[reach, VALID].mean()) if n_reach \
            else math.nan
        out["reachable_pairs_pct"] = 100.0 * n_reach / n if n else math.nan
    return out


def _survivor_reachable(keys, n_rows: int, n_cols: int, max_battery: int) -> np.ndarray:
    """Per grid + position key: does a walk around obstacles reach a survivor (the symbolic
    feature ``survivor_path`` is not "none")?"""
    if len(keys) == 0:
        return np.zeros(0, dtype=bool)
    states = StateBatch.from_keys(np.asarray(keys, dtype=np.int64), n_rows, n_cols, 1)
    return states.symbolic(max_battery)[:, FEATURE_NAMES.index("survivor_path")] != 0


def validity(ruleset: RuleSet, env_config: EnvConfig, states: StateBatch | None = None,
             order: str = "obstacle-first", reachable: bool = True) -> dict:
    """``valid_pct, obstacle_pct, static_pct, n_pairs`` (percentages NaN when there are no
    pairs), and with ``reachable`` ``valid_pct_reachable, reachable_pairs_pct``.
    ``order="thesis"`` classifies as the thesis's listing does (state change first)."""
    if (ruleset.n_rows, ruleset.n_cols) != (env_config.n_rows, env_config.n_cols):
        raise ValueError(f"rules are for {ruleset.n_rows}x{ruleset.n_cols} grids, the "
                         f"environment is {env_config.n_rows}x{env_config.n_cols}")
    return validity_of(ruleset, rules=env_config.rules, states=states, order=order,
                       reachable=reachable, env_config=env_config)


def largest_rule(ruleset: RuleSet, states: StateBatch | None = None) -> dict:
    """``largest_rule_share``: the share of the validity pairs (see ``validity_pairs``) that
    belong to the rule with most of them; ``largest_rule_action``: its action (NaN without
    pairs)."""
    _, _, owners = validity_pairs(ruleset, states)
    if not len(owners):
        return {"largest_rule_share": math.nan, "largest_rule_action": math.nan}
    counts = np.bincount(owners, minlength=len(ruleset))
    top = int(np.argmax(counts))
    return {"largest_rule_share": float(counts[top] / counts.sum()),
            "largest_rule_action": float(ruleset.rules[top].action)}


def simulatability(ruleset: RuleSet, states: StateBatch) -> dict:
    """``rules_read_mean``: the rules a reader goes through, in order, to the one that decides a
    state (all of them where none fires), averaged over ``states``; ``conditions_read_mean``:
    the conditions of those rules (each read in full, an upper bound: a reader may stop at a
    conjunction's first false condition); ``conditions_per_rule``: ``n_conditions / n_rules``.
    An exact-state rule counts its states as conditions. NaN without rules or states."""
    n_rules = len(ruleset)
    if not n_rules:
        return dict.fromkeys(("rules_read_mean", "conditions_read_mean",
                              "conditions_per_rule"), math.nan)
    per_rule = np.array([r.n_conditions for r in ruleset.rules], dtype=np.float64)
    out = {"conditions_per_rule": float(per_rule.mean())}
    if not len(states):
        return {**out, "rules_read_mean": math.nan, "conditions_read_mean": math.nan}
    first = ruleset.which_rule(states)
    read = np.where(first == NO_RULE, n_rules, first + 1)  # rules read, the deciding one too
    upto = np.concatenate([[0.0], np.cumsum(per_rule)])
    return {**out, "rules_read_mean": float(read.mean()),
            "conditions_read_mean": float(upto[read].mean())}


def fidelity_coverage(ruleset: RuleSet, states: StateBatch, agent_actions: np.ndarray,
                      weights: np.ndarray | None = None) -> dict:
    """``fidelity``: agreement with the agent where the rule set decides (its default rule
    included); ``fidelity_weighted``: the same, each state weighted by ``weights`` (the agent's
    ``importance``; NaN without weights); ``fidelity_all``: agreement counting states where no
    rule decides as disagreement; ``coverage``: share of states where a rule other than the
    default fires (so 1 - coverage is what the default decides)."""
    pred = ruleset.predict(states)
    fires = pred != NO_RULE
    agree = pred == np.asarray(agent_actions)
    n = len(states)
    body = fires & ~ruleset.decided_by_default(states)
    out = {
        "fidelity": float(agree[fires].mean()) if fires.any() else math.nan,
        "fidelity_all": float(agree.mean()) if n else math.nan,
        "coverage": float(body.mean()) if n else math.nan,
        "fidelity_weighted": math.nan,
    }
    if weights is not None and fires.any():
        w = np.asarray(weights, dtype=np.float64)[fires]
        if w.sum() > 0:
            out["fidelity_weighted"] = float((w * agree[fires]).sum() / w.sum())
    return out


def in_sample_bound(groups: np.ndarray, actions: np.ndarray, weights: np.ndarray) -> float:
    """The weighted majority action of each group of states (``groups``: a group index per
    state), as a weighted fidelity: what a policy that can only tell the groups apart reaches
    at best on these states."""
    weights = np.asarray(weights, dtype=np.float64)
    if len(groups) == 0 or weights.sum() <= 0:
        return math.nan
    table = np.zeros((int(groups.max()) + 1, 4))
    np.add.at(table, (groups, np.asarray(actions)), weights)
    return float(table.max(axis=1).sum() / weights.sum())


def fidelity_ceiling(ruleset: RuleSet, states: StateBatch, agent_actions: np.ndarray,
                     weights: np.ndarray | None) -> float:
    """The fidelity ceiling of ``ruleset``'s language on these states: states it cannot tell
    apart (the same feature row of its vocabulary; for exact-state rules, the same grid and
    position) must share an action, so no rule set deciding every state in that language
    agrees with the agent on more weight than each group's majority action holds."""
    if weights is None or len(states) == 0:
        return math.nan
    if ruleset.exact_body:
        _, groups = np.unique(state_keys(states), return_inverse=True)
    else:
        groups = ruleset.vocab.unique_rows(ruleset.features(states))[2]
    return in_sample_bound(np.asarray(groups).ravel(), agent_actions, weights)


def heldout_seeds(seed: int, n: int) -> list[int]:
    """Held-out layouts, as ``dzenv.evaluate``: ``EVAL_SEED_BASE + seed * 100_000 + i``."""
    return [eval_seed(int(seed), i) for i in range(n)]


def heldout_states(agent, env_config: EnvConfig, n_episodes: int = 50, seed: int = 0,
                   epsilon: float = 0.1, max_episode_steps: int | None = None) -> StateBatch:
    """States the agent visits on fresh layouts (never used in fitting), greedy with
    ``epsilon`` exploration for variety; as visited (revisits count), so that fidelity weighs
    states as the agent's own play does. Episodes stop at ``dzenv.rollout.episode_cap``."""
    ro = rollout(lambda: dzenv.make(env_config), heldout_seeds(seed, n_episodes), agent.predict,
                 epsilon=epsilon, rng=np.random.default_rng([int(seed), 0xE7A1]),
                 max_episode_steps=episode_cap(env_config, max_episode_steps))
    return ro.states


@declared
class RuleValidator(Declared):
    """Scores a rule set against the agent it explains; ``score`` gives one flat record.

    ``env_config`` and ``seed`` (which held-out layouts) are its context, positional; the rest
    are declared parameters. ``fallback``: what the rule policy does where no rule fires:
    "random" (default: a uniform random action, so the record measures the rules themselves;
    coverage and ``rules_fallback_pct`` say how often that happened) or "agent" (the agent's
    own action: the rules as a patch on the agent). ``order`` is the check order of the
    headline ``valid_pct, obstacle_pct, static_pct``; both orders are recorded besides.
    Episodes stop after ``max_episode_steps`` (default: the config's ``max_steps``,
    ``dzenv.rollout.ROLLOUT_CAP`` without one).
    """

    constraints = {"n_heldout_episodes": Int(1), "n_policy_episodes": Int(1),
                   "fallback": OneOf(*FALLBACKS), "heldout_epsilon": Real(0.0, 1.0),
                   "order": OneOf(*ORDERS), "max_episode_steps": Int(1, none_ok=True)}

    env_config: EnvConfig = field(kw_only=False)
    seed: int = field(default=0, kw_only=False)
    n_heldout_episodes: int = 50
    n_policy_episodes: int = 200
    fallback: str = "random"
    heldout_epsilon: float = 0.1
    order: str = "obstacle-first"
    max_episode_steps: int | None = None

    def _validate(self) -> None:
        self.seed = int(self.seed)
        super()._validate()
        # The cached held-out states and evaluations depend on every parameter: a change
        # (``set_params``) starts afresh.
        self._cache: dict[int, tuple] = {}

    @property
    def step_cap(self) -> int:
        """Where episodes stop: ``dzenv.rollout.episode_cap`` of ``max_episode_steps``."""
        return episode_cap(self.env_config, self.max_episode_steps)

    def _agent_data(self, agent, need_eval: bool):
        """Held-out states, the agent's actions and importance weights there, and its own
        evaluation (greedy, plus its exploring policy), once per agent."""
        hit = self._cache.get(id(agent))
        if hit is None or hit[0] is not agent:
            states = heldout_states(agent, self.env_config, self.n_heldout_episodes, self.seed,
                                    self.heldout_epsilon, self.step_cap)
            weights = importance(agent.action_values(states)) if len(states) else np.empty(0)
            hit = (agent, states, np.asarray(agent.predict(states), dtype=np.int64), weights,
                   None)
        if need_eval and hit[4] is None:
            ev = evaluate_agent(agent, self.env_config, self.n_policy_episodes, self.seed,
                                self.step_cap)
            ev["explore_rescue_rate"] = self._explore_rescue(agent)
            hit = hit[:4] + (ev,)
        self._cache[id(agent)] = hit
        return hit[1], hit[2], hit[3], hit[4]

    def _explore_rescue(self, agent) -> float:
        """The agent's exploring policy (``sample_actions``: epsilon-greedy 0.05, or PPO's own
        sampling) on the same held-out episodes, seeded by the evaluation seed."""
        sample = getattr(agent, "sample_actions", None)
        if sample is None:
            return math.nan
        rng = np.random.default_rng([self.seed, 0x5A3])
        res = evaluate_policy(lambda states: sample(states, rng), self.env_config,
                              n_episodes=self.n_policy_episodes, seed=self.seed,
                              max_episode_steps=self.step_cap)
        return float(res["rescue_rate"])

    def heldout(self, agent) -> tuple[StateBatch, np.ndarray, np.ndarray]:
        """The held-out states the validator scores rules on for ``agent`` (cached), the agent's
        actions there and its importance weights: what ``score`` compares rules against."""
        return self._agent_data(agent, need_eval=False)[:3]

    def agent_evaluation(self, agent) -> dict:
        """``evaluate_agent`` on the same held-out episodes as the rule policy (cached), so the
        rules and the agent they explain are compared episode for episode. Besides
        ``evaluate_agent``'s greedy figures, ``explore_rescue_rate``: its exploring policy."""
        return dict(self._agent_data(agent, need_eval=True)[3])

    def rule_policy(self, ruleset: RuleSet, agent, n_episodes: int | None = None) -> dict:
        """``evaluate_policy`` of the rules alone, plus the share of decisions no rule made
        (``fallback_pct``: played by the fallback, none when the set ends in a default rule)
        and the share the default rule made (``default_pct``)."""
        counts = [0, 0, 0]
        default = len(ruleset) - 1 if ruleset.default is not None else None
        # Rule index -> action; index -1 (no rule) picks the trailing NO_RULE.
        actions = np.array([r.action for r in ruleset.rules] + [NO_RULE], dtype=np.int64)

        def policy(states: StateBatch) -> np.ndarray:
            which = ruleset.which_rule(states)
            counts[0] += int((which == NO_RULE).sum())
            counts[1] += len(which)
            if default is not None:
                counts[2] += int((which == default).sum())
            return actions[which]

        fallback = agent.predict if self.fallback == "agent" else None
        res = evaluate_policy(policy, self.env_config,
                              n_episodes=n_episodes or self.n_policy_episodes, seed=self.seed,
                              fallback=fallback, max_episode_steps=self.step_cap)
        res = dict(res)
        res["fallback_pct"] = 100.0 * counts[0] / counts[1] if counts[1] else math.nan
        res["default_pct"] = 100.0 * counts[2] / counts[1] if counts[1] else math.nan
        return res

    def body_policy(self, ruleset: RuleSet, n_episodes: int | None = None) -> dict:
        """The rules without their default, a uniform random action where none fires: the
        figure a rule set earned before it had to decide everywhere (random play alone rescues
        about half the survivors on the thesis layouts, so it flatters rules that rarely
        fire; reported beside the rules alone, never instead)."""
        body = ruleset.with_rules(ruleset.body, {})
        return evaluate_policy(body.predict, self.env_config,
                               n_episodes=n_episodes or self.n_policy_episodes, seed=self.seed,
                               max_episode_steps=self.step_cap)

    def score(self, ruleset: RuleSet, agent, experience=None,
              extraction_seconds: float | None = None, *, policy: bool = True,
              agent_policy: bool = True, body_policy: bool = True) -> dict:
        """One flat record (``RECORD_KEYS``, str -> float/int). ``policy=False`` skips the
        episode evaluations (their keys are then NaN), for quick looks; ``agent_policy=False``
        skips the agent's own (its ``agent_*`` keys NaN), for a caller that has them;
        ``body_policy=False`` skips the rules without their default
        (``rules_fallback_rescue_rate`` NaN where the set has a default)."""
        states, agent_actions, weights, agent_eval = self._agent_data(
            agent, need_eval=policy and agent_policy)
        if agent_eval is None:
            agent_eval = dict.fromkeys(("mean_return", "rescue_rate", "success_rate",
                                        "explore_rescue_rate"), math.nan)
        both = {o: validity(ruleset, self.env_config, states=states, order=o,
                            reachable=o == self.order) for o in ORDERS}
        v = both[self.order]
        fc = fidelity_coverage(ruleset, states, agent_actions, weights)
        rec = {"valid_pct": v["valid_pct"], "obstacle_pct": v["obstacle_pct"],
               "static_pct": v["static_pct"], "validity_pairs": v["n_pairs"],
               **fc, "heldout_states": len(states),
               "valid_pct_reachable": v["valid_pct_reachable"],
               "reachable_pairs_pct": v["reachable_pairs_pct"]}
        for order, suffix in (("thesis", "thesis_order"), ("obstacle-first", "obstacle_first")):
            for name in ("valid_pct", "obstacle_pct", "static_pct"):
                rec[f"{name}_{suffix}"] = both[order][name]
        own = agent_validity(states, agent_actions, self.env_config, self.order)
        rec["agent_valid_pct"] = own["valid_pct"]
        rec["agent_valid_pct_reachable"] = own["valid_pct_reachable"]
        rec.update(largest_rule(ruleset, states))
        rec.update(simulatability(ruleset, states))
        rec["fidelity_ceiling"] = fidelity_ceiling(ruleset, states, agent_actions, weights)
        if experience is not None and len(experience.states):
            tr = fidelity_coverage(ruleset, experience.states, experience.actions)
            tr.pop("fidelity_weighted")
            rec["train_fidelity"], rec["train_coverage"] = tr["fidelity"], tr["coverage"]
        else:
            rec["train_fidelity"] = rec["train_coverage"] = math.nan
        nan = math.nan
        if policy:
            rp = self.rule_policy(ruleset, agent)
            rec.update(rules_mean_return=rp["mean_return"], rules_rescue_rate=rp["rescue_rate"],
                       rules_success_rate=rp["success_rate"],
                       rules_fallback_pct=rp["fallback_pct"],
                       rules_default_pct=rp["default_pct"],
                       rules_fallback_rescue_rate=(
                           (self.body_policy(ruleset)["rescue_rate"] if body_policy else nan)
                           if ruleset.default is not None else rp["rescue_rate"]),
                       agent_mean_return=agent_eval["mean_return"],
                       agent_rescue_rate=agent_eval["rescue_rate"],
                       agent_success_rate=agent_eval["success_rate"],
                       agent_explore_rescue_rate=agent_eval["explore_rescue_rate"])
        else:
            rec.update(dict.fromkeys(POLICY_KEYS, nan))
        rec.update(n_rules=len(ruleset), n_conditions=int(ruleset.n_conditions),
                   text_lines=int(text_lines(ruleset)),
                   extraction_seconds=nan if extraction_seconds is None
                   else float(extraction_seconds))
        return {k: (rec[k] if isinstance(rec[k], int) else float(rec[k])) for k in RECORD_KEYS}
