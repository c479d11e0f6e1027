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
bit for bit plain ``qtable``'s); the top level's draws come from a second generator seeded from
the agent's seed, so that using the rules does not shift the layout stream. The learnt rules
stay on the agent: ``agent.rer_`` (the ``RuleStore``, it continues on the next ``learn``) and
``agent.rer_rules_`` (a ``RuleSet``, read by the ``rer`` extractor's online mode).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
from tqdm.auto import tqdm

from agents.base import CURVE_COLUMNS, AgentFileError
from agents.qtable import QTableAgent
from dzenv.features import feature_code, symbolic_features
from dzenv.layout import parse_map
from dzenv.params import OneOf, Real, declared
from dzenv.world import count_survivors, is_terminal, sample_layout, step_world
from extractors.formats import RuleFormatError, atomic_write, read_json, to_json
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

    def learn(self, budget: int, progress: bool = False) -> pd.DataFrame:
        return learn_two_level(self, budget, progress)

    def _save_state(self, folder) -> None:
        """The Q-table, and ``rer_rules_`` (if any) beside it. The store's hidden statistics
        are not kept: a loaded agent's next ``learn`` starts RER afresh (its rules stay
        readable for the ``rer`` extractor)."""
        super()._save_state(folder)
        rules = getattr(self, "rer_rules_", None)
        if rules is not None:
            atomic_write(Path(folder) / RULES_FILE, [to_json(rules)])

    def _load_state(self, folder) -> None:
        super()._load_state(folder)
        path = Path(folder) / RULES_FILE
        if not path.is_file():
            return
        try:
            self.rer_rules_ = read_json(path)
        except (RuleFormatError, UnicodeDecodeError) as exc:
            raise AgentFileError(f"{path}: damaged rule file ({exc})") from exc


def _boltzmann(values: np.ndarray, allowed: np.ndarray, temperature: float,
               rng: np.random.Generator) -> int:
    v = np.where(allowed, values / temperature, -np.inf)
    w = np.exp(v - v.max())
    return int(np.searchsorted(np.cumsum(w), rng.random() * w.sum(), side="right").clip(0, 3))


def _argmax(row) -> int:
    # Ties to the lowest action, as np.argmax and the compiled learner.
    best = 0
    for a in range(1, 4):
        if row[a] > row[best]:
            best = a
    return best


def learn_two_level(agent, budget: int, progress: bool = False) -> pd.DataFrame:
    """Train ``agent`` (a ``QTableAgent``) for ``budget`` episodes with rules on top; returns
    the learning curve (``agents.base.CURVE_COLUMNS``) and leaves the Q-table, ``rer_`` and
    ``rer_rules_`` on the agent."""
    agent._check_budget(budget)
    mode, rer_params = agent.mode, agent.rer_params(agent.rates["gamma"])
    cfg, p = agent.env_config, agent.rates
    gamma = p["gamma"]
    eps_decay, eps_min = p["epsilon_decay"], p["epsilon_min"]
    alpha_decay, alpha_min = p["alpha_decay"], p["alpha_min"]
    epsilon, alpha = float(agent._epsilon), float(agent._alpha)
    on_features = agent.key_view == "features"
    faithful = bool(agent.is_faithful)
    rng = agent.rng
    top_rng = getattr(agent, "_top_rng", None) or np.random.default_rng(
        [agent.seed, TOP_LEVEL_SEED])
    store = getattr(agent, "rer_", None)
    if store is None or store.params != rer_params:
        store = RuleStore(rer_params)
    q = {k: list(v) for k, v in zip(agent.table_keys().tolist(),
                                    agent.table_q_values().tolist(), strict=True)}
    fixed = parse_map(cfg.layout) if cfg.layout is not None else None
    cap = cfg.battery_cap
    rows = []
    n_top = n_steps = 0
    for _ in tqdm(range(int(budget)), desc="two-level", disable=not progress, leave=False):
        if fixed is not None:
            grid, (row, col) = fixed[0].copy(), fixed[1]
        else:
            grid, row, col = sample_layout(rng, cfg.n_rows, cfg.n_cols, cfg.n_obstacles,
                                           cfg.n_survivors, cfg.n_chargers, cfg.corner)
        battery, steps, total = cfg.max_battery, 0, 0.0
        left = start = int(count_survivors(grid))
        key = agent.key_of(grid, row, col, battery)
        codes = symbolic_features(grid, row, col, battery, cfg.max_battery)
        while True:
            qx = q.get(key)
            if rng.random() < epsilon:
                action = int(rng.integers(0, 4))
            else:
                action, used_top = _choose(agent, store, codes, qx, top_rng)
                n_top += used_top
            row, col, battery, reward, _, rescued = step_world(
                grid, row, col, battery, action, cfg.max_battery, cfg.thesis, cfg.rewards)
            steps += 1
            left -= int(rescued)
            total += reward
            terminated = bool(is_terminal(left, battery))
            truncated = steps >= cfg.step_limit
            # Under v1 the battery never exceeds the cap, and above max_battery every level
            # reads "high": the features of the clipped battery are the features of the true one.
            codes2 = symbolic_features(grid, row, col, battery, cfg.max_battery)
            key2 = int(feature_code(codes2, agent.radix)) if on_features else \
                agent.key_of(grid, row, col, min(battery, cap))
            qy = q.get(key2)
            # RER's TD test on the values before this step's update, as Sun's loop orders it.
            q_xa = 0.0 if qx is None else qx[action]
            max_qy = 0.0 if qy is None else max(qy)
            store.observe(codes, action,
                          bool(store.is_positive(reward, q_xa, max_qy, terminated)))
            _q_update(q, key, key2, action, reward, terminated, alpha, gamma, faithful)
            key, codes = key2, codes2
            if terminated or truncated:
                break
        n_steps += steps
        store.end_episode()
        rows.append((total, start - left, steps, battery <= 0))
        epsilon = max(eps_min, epsilon * eps_decay)
        alpha = max(alpha_min, alpha * alpha_decay)

    keys = np.fromiter(q.keys(), dtype=np.int64, count=len(q))
    agent.set_q_table(keys, np.array(list(q.values()), dtype=np.float64).reshape(-1, 4))
    agent._epsilon = epsilon
    agent._alpha = alpha
    agent._top_rng = top_rng
    agent.rer_ = store
    agent.rer_rules_ = store_ruleset(
        store, cfg.n_rows, cfg.n_cols, cfg.max_battery, order=agent.order,
        meta={"extractor": "rer", "mode": "online", "top_level": mode, "order": agent.order,
              "params": agent.get_params(), "episodes": int(agent.episodes_trained_ + budget)})
    agent.top_level_share_ = n_top / n_steps if n_steps else 0.0
    first = int(agent.episodes_trained_)
    agent.episodes_trained_ = first + int(budget)
    curve = pd.DataFrame(rows, columns=list(CURVE_COLUMNS[1:]))
    curve.insert(0, "episode", np.arange(first, first + len(rows)))
    return curve.astype({"rescued": np.int64, "steps": np.int64, "battery_out": bool})


def _choose(agent, store, codes, qx, top_rng) -> tuple[int, int]:
    """Exploitation step: ``(action, 1 if the rules took part else 0)``."""
    qrow = np.zeros(4) if qx is None else np.asarray(qx)
    hit, ratio = store.match_actions(codes)
    if not hit.any():
        return _argmax(qrow), 0
    if agent.mode == "stochastic":
        if top_rng.random() >= agent.p_rules:
            return _argmax(qrow), 0
        return _boltzmann(ratio, hit, agent.temperature, top_rng), 1
    span = qrow.max() - qrow.min()
    qn = (qrow - qrow.min()) / span if span > 0 else np.full(4, 0.5)
    value = agent.w_bottom * qn + agent.w_rules * np.where(hit, ratio, 0.0)
    return _boltzmann(value, np.ones(4, dtype=bool), agent.temperature, top_rng), 1


def _q_update(q, key, key2, action, reward, terminated, alpha, gamma, faithful) -> None:
    """The update of ``agents.qtable_fast.train``, on a dict of 4-lists."""
    if faithful:
        # The thesis's listing updates the post-step state's row, bootstrapping from it too.
        row = q.get(key2)
        if row is None:
            row = q[key2] = [0.0, 0.0, 0.0, 0.0]
        target = reward if terminated else reward + gamma * max(row)
        row[action] += alpha * (target - row[action])
        return
    boot = 0.0
    if not terminated:
        nxt = q.get(key2)
        if nxt is not None:
            boot = max(nxt)
    row = q.get(key)
    if row is None:
        row = q[key] = [0.0, 0.0, 0.0, 0.0]
    row[action] += alpha * (reward + gamma * boot - row[action])
