"""The plain-Python reference of the ``two-level`` learner: the Gymnasium environment, a dict of
Q-rows and RER's rule store on its scanning kernels (``RuleStore(reference=True)``).

This is the two-level agent's loop as it was before ``agents.two_level_fast`` compiled it,
driven through ``DisasterZoneEnv`` as ``agents.qtable_reference`` drives the plain learner. The
compiled loop must give the very same Q-table, rules, curve and generator states from the same
seed (``tests/test_two_level.py``). About 30 microseconds a step, and the store's scans grow
with it: tiny and small presets only.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from agents.two_level import finish_learning, start_top_level
from dzenv.env import DisasterZoneEnv
from dzenv.features import feature_code, symbolic_features


def learn_reference(agent, budget: int) -> pd.DataFrame:
    """``agents.two_level.learn_two_level`` in plain Python: trains ``agent`` (a
    ``TwoLevelAgent``) for ``budget`` episodes and leaves the same state on it."""
    agent._check_budget(budget)
    cfg, p = agent.env_config, agent.rates
    gamma = p["gamma"]
    epsilon, alpha = float(agent._epsilon), float(agent._alpha)
    on_features = agent.key_view == "features"
    faithful = bool(agent.is_faithful)
    rng = agent.rng
    store, top_rng = start_top_level(agent, reference=True)
    q = {k: list(v) for k, v in zip(agent.table_keys().tolist(),
                                    agent.table_q_values().tolist(), strict=True)}
    env = DisasterZoneEnv(**cfg.kwargs())
    env.unwrapped.np_random = rng
    rows = []
    n_top = n_steps = 0
    for _ in range(int(budget)):
        obs, info = env.reset()
        start = info["survivors_left"]
        total = 0.0
        grid, (row, col), battery = obs["grid"], obs["agent"], int(obs["battery"][0])
        codes = symbolic_features(grid, row, col, battery, cfg.max_battery)
        key = agent.key_of(grid, row, col, battery)
        while True:
            qx = q.get(key)
            if rng.random() < epsilon:
                action = int(rng.integers(0, 4))
            else:
                if qx is None and agent.zero_rows:
                    qx = q[key] = [0.0, 0.0, 0.0, 0.0]
                action, used_top = _choose(agent, store, codes, qx, top_rng)
                n_top += used_top
            obs, reward, terminated, truncated, info = env.step(action)
            n_steps += 1
            total += reward
            grid, (row, col), battery = obs["grid"], obs["agent"], int(obs["battery"][0])
            # The observation's battery is clipped to battery_cap, which the battery never
            # passes; above max_battery every level reads "high" anyway.
            codes2 = symbolic_features(grid, row, col, battery, cfg.max_battery)
            key2 = int(feature_code(codes2, agent.radix)) if on_features else \
                agent.key_of(grid, row, col, battery)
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
        store.end_episode()
        rows.append((total, start - info["survivors_left"], info["steps"],
                     info["battery"] <= 0))
        epsilon = max(p["epsilon_min"], epsilon * p["epsilon_decay"])
        alpha = max(p["alpha_min"], alpha * p["alpha_decay"])

    keys = np.fromiter(q.keys(), dtype=np.int64, count=len(q))
    agent.set_q_table(keys, np.array(list(q.values()), dtype=np.float64).reshape(-1, 4))
    agent._epsilon, agent._alpha = epsilon, alpha
    columns = {name: [r[i] for r in rows]
               for i, name in enumerate(("return", "rescued", "steps", "battery_out"))}
    return finish_learning(agent, store, top_rng, budget, n_top, n_steps, columns)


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
    """The update of ``agents.qtable_fast``, on a dict of 4-lists."""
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
