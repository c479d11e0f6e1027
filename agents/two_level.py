"""Sun's two-level agent: tabular Q-learning below, RER rules (``extractors.rer_core``) on top.

Registered as ``two-level``: every ``qtable`` parameter (the bottom level) plus the top level's,
flat. Every step: observe x, choose an action (below), step, Q-update the bottom level (the same
update as ``agents.qtable_fast``, faithful or not, keyed on the agent's ``view``: the packed
state or the feature code), then feed the step to RER with the TD test computed from the
Q-values before the update. Action choice:

- with probability epsilon (the agent's schedule) a uniform random action: the bottom level's
  own exploration, drawn exactly as plain ``qtable`` draws it;
- otherwise, when no rule matches x, the bottom level's greedy action;
- ``mode="stochastic"``: the top level decides with probability ``p_rules`` (Boltzmann at
  ``temperature`` over the best success ratio (PM+1)/(PM+NM+2) of the matching rules of each
  action), else the bottom level's greedy action;
- ``mode="weighted"``: Boltzmann at ``temperature`` over
  ``w_bottom * Qn(x, a) + w_rules * R(a)``, with Qn the state's Q-values scaled to [0, 1] and
  R(a) as above (0 for actions no rule backs).

Layouts and exploration come from the agent's ``rng`` (so with ``p_rules = 0`` the Q-table is
bit for bit plain ``qtable``'s, ``zero_rows`` included); the top level's draws come from a
second generator seeded from the agent's seed, so that using the rules does not shift the layout
stream. The learnt rules stay on the agent: ``agent.rer_`` (the ``RuleStore``, it continues on
the next ``learn``) and ``agent.rer_rules_`` (a ``RuleSet``, read by the ``rer`` extractor's
online mode).

The loop is compiled (``agents.two_level_fast``: ``qtable``'s hash table, the episode of
``dzenv.episode`` and the rule store's indexed kernels in one numba function), about 5 us a
step on the thesis preset whatever the store's size; ``agents.two_level_reference`` is the
plain-Python loop it is tested against. ``learn(budget, trace=dzenv.episode.make_trace(n))``
records the first n steps.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
from tqdm.auto import tqdm

from agents import qtable_fast as qfast
from agents import two_level_fast
from agents.base import CURVE_COLUMNS, AgentFileError
from agents.qtable import _CHUNK, _FEATURE_RESERVE, QTableAgent
from agents.two_level_fast import Top
from dzenv.episode import Trace, make_world
from dzenv.features import FEATURE_NAMES
from dzenv.plumbing.files import atomic_write
from dzenv.plumbing.params import OneOf, Real, declared
from extractors.formats import RuleFormatError, read_rules_json, to_json
from extractors.rer import ORDERS, store_ruleset
from extractors.rer_core import RERThresholds, RuleStore

MODES = ("stochastic", "weighted")
TOP_LEVEL_SEED = 0x7E1  # the top level's generator: default_rng([seed, TOP_LEVEL_SEED])
RULES_FILE = "rer_rules.json"


@declared
class TwoLevelAgent(QTableAgent, RERThresholds):
    """``qtable`` with Sun's RER rule level on top (see the module docstring); every parameter
    of ``qtable`` plus the top level's: ``mode`` ("stochastic" | "weighted"), ``p_rules``,
    ``temperature``, ``w_bottom``, ``w_rules``, ``order`` (decision-list order of
    ``rer_rules_``, ``extractors.rer.ORDERS``) and RER's thresholds
    (``extractors.rer_core.RERThresholds``; the TD test discounts with the agent's own
    ``gamma``, as Sun's loop does)."""

    name = "two-level"
    constraints = {
        **QTableAgent.constraints,
        **RERThresholds.constraints,
        "mode": OneOf(*MODES), "p_rules": Real(0.0, 1.0),
        "temperature": Real(0.0, open_low=True), "w_bottom": Real(0.0, 1.0),
        "w_rules": Real(0.0, 1.0), "order": OneOf(*ORDERS)}
    mode: str = "stochastic"
    p_rules: float = 0.15      # stochastic: share of decisions the rules take when one matches
    temperature: float = 0.1   # Boltzmann temperature within a level
    w_bottom: float = 0.5      # weighted: weight of the scaled Q-values
    w_rules: float = 0.5       # weighted: weight of the rules' success ratios
    order: str = "ratio"

    def _validate(self) -> None:
        super()._validate()
        if self.with_concepts:
            # The compiled loop codes the rules' vocabulary, which RER's conditions are over.
            raise ValueError("two-level keys its table on the rules' vocabulary "
                             f"({', '.join(FEATURE_NAMES)}); key_features names a concept "
                             "(dzenv.concepts), which qtable alone supports")
        if self.lam > 0:
            # Its loop updates each step as it goes: the rules' TD test reads those values.
            raise ValueError(f"lam {self.lam}: two-level learns by one-step Q-learning only; "
                             "lam > 0 is qtable's alone (use lam=0)")

    def learn(self, budget: int, progress: bool = False,
              trace: Trace | None = None) -> pd.DataFrame:
        return learn_two_level(self, budget, progress, trace)

    def save_state(self, folder) -> None:
        """The Q-table, and ``rer_rules_`` (if any) beside it. The store's hidden statistics
        are not kept: a loaded agent's next ``learn`` starts RER afresh (its rules stay
        readable for the ``rer`` extractor)."""
        super().save_state(folder)
        rules = getattr(self, "rer_rules_", None)
        if rules is not None:
            atomic_write(Path(folder) / RULES_FILE, [to_json(rules)])

    def load_state(self, folder) -> None:
        super().load_state(folder)
        path = Path(folder) / RULES_FILE
        if not path.is_file():
            return
        try:
            self.rer_rules_ = read_rules_json(path)
        except (RuleFormatError, UnicodeDecodeError) as exc:
            raise AgentFileError(f"{path}: damaged rule file ({exc})") from exc


def learn_two_level(agent, budget: int, progress: bool = False,
                    trace: Trace | None = None) -> pd.DataFrame:
    """Train ``agent`` (a ``TwoLevelAgent``) for ``budget`` episodes with rules on top, in the
    compiled loop of ``agents.two_level_fast``; returns the learning curve
    (``agents.base.CURVE_COLUMNS``) and leaves the Q-table, ``rer_``, ``rer_rules_`` and
    ``top_level_share_`` on the agent. ``trace`` (``dzenv.episode.make_trace``) records the
    first steps."""
    agent._check_budget(budget)
    budget = int(budget)
    cfg, p = agent.env_config, agent.rates
    store, top_rng = start_top_level(agent)
    want = agent.n_states + budget * min(cfg.max_steps or 10_000, 10_000)
    features = agent.key_view == "features"
    agent._reserve(min(want, _FEATURE_RESERVE) if features else want)
    world = make_world(cfg)
    learner = qfast.Learner(
        key_view=qfast.VIEW_FEATURES if features else qfast.VIEW_STATE,
        n_battery=int(agent.n_battery), radix=agent.radix, faithful=bool(agent.is_faithful),
        zero_rows=bool(agent.zero_rows),
        **{k: p[k] for k in ("alpha", "gamma", "epsilon_decay", "epsilon_min", "alpha_decay",
                             "alpha_min")})
    top = Top(stochastic=agent.mode == "stochastic", p_rules=float(agent.p_rules),
              temperature=float(agent.temperature), w_bottom=float(agent.w_bottom),
              w_rules=float(agent.w_rules), t_pos=float(store.params.t_pos),
              gamma=float(store.params.gamma))
    out = (np.empty(budget), np.empty(budget, np.int64), np.empty(budget, np.int64),
           np.empty(budget, np.bool_))
    n_top = n_steps = 0
    step = _CHUNK if progress else max(budget, 1)
    bar = tqdm(total=budget, desc="two-level", disable=not progress, leave=False)
    for lo in range(0, budget, step):
        hi = min(budget, lo + step)
        table = qfast.Table(slots=agent._slots, keys=agent._keys, vals=agent._vals,
                            count=int(agent._count), shift=int(agent._shift))
        table, rates, top_i, steps_i = two_level_fast.train(
            agent.rng, top_rng, hi - lo, world, learner, top, table, store,
            qfast.Curve(*(a[lo:hi] for a in out)),
            qfast.Rates(epsilon=float(agent._epsilon), alpha=float(agent._alpha)),
            trace)
        agent._epsilon, agent._alpha = rates
        agent._slots, agent._keys, agent._vals = table.slots, table.keys, table.vals
        agent._count, agent._shift = int(table.count), int(table.shift)
        n_top, n_steps = n_top + top_i, n_steps + steps_i
        bar.update(hi - lo)
    bar.close()
    return finish_learning(agent, store, top_rng, budget, n_top, n_steps,
                           dict(zip(CURVE_COLUMNS[1:], out, strict=True)))


def start_top_level(agent, reference: bool = False) -> tuple[RuleStore, np.random.Generator]:
    """The agent's rule store (continued, unless its thresholds changed) and the top level's
    generator (continued, else seeded from the agent's seed). ``reference``: the store's
    Python methods scan instead of using the index (``agents.two_level_reference``)."""
    rer_params = agent.rer_params(agent.rates["gamma"])
    top_rng = getattr(agent, "_top_rng", None) or np.random.default_rng(
        [agent.seed, TOP_LEVEL_SEED])
    store = getattr(agent, "rer_", None)
    if store is None or store.params != rer_params:
        store = RuleStore(rer_params)
    store.reference = reference
    return store, top_rng


def finish_learning(agent, store, top_rng, budget, n_top, n_steps, columns) -> pd.DataFrame:
    """Leave the top level's state on the agent; the curve of ``columns`` (``CURVE_COLUMNS``
    but the episode) numbered on from the episodes trained before."""
    cfg = agent.env_config
    agent._top_rng = top_rng
    agent.rer_ = store
    agent.rer_rules_ = store_ruleset(
        store, cfg.n_rows, cfg.n_cols, cfg.max_battery, order=agent.order,
        meta={"extractor": "rer", "mode": "online", "top_level": agent.mode,
              "order": agent.order, "params": agent.get_params(),
              "episodes": int(agent.episodes_trained_ + budget)})
    agent.top_level_share_ = n_top / n_steps if n_steps else 0.0
    first = int(agent.episodes_trained_)
    agent.episodes_trained_ = first + int(budget)
    curve = pd.DataFrame(columns, columns=list(CURVE_COLUMNS[1:]))
    curve.insert(0, "episode", np.arange(first, first + len(curve)))
    return curve.astype({"return": np.float64, "rescued": np.int64, "steps": np.int64,
                         "battery_out": bool})
