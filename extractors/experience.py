"""Collecting an agent's experience, and rolling policies out in lock-step.

``rollout`` plays many episodes side by side and asks the policy once per step for all running
episodes: a neural agent's per-call overhead then counts once per step, not once per state.
The layouts come from ``env.reset(seed=...)`` of real environments, so they are exactly the
layouts every other part of the harness sees for those seeds.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np
import pandas as pd

import dzenv
from dzenv.batch import StateBatch
from dzenv.config import EnvConfig
from dzenv.evaluate import EVAL_SEED_BASE
from dzenv.plumbing.params import Declared, Int, Real, declared
from dzenv.rollout import Policy, Rollout, episode_cap, rollout  # noqa: F401  (re-exported)
from extractors.base import Experience, Transitions
from extractors.ruleset import state_keys

TRAIN_SEED_STRIDE = 100_000  # training layouts of run ``seed``: seed * stride + i


def training_seeds(seed: int, n: int, offset: int = 0) -> list[int]:
    """Layout seeds for training-side rollouts of run ``seed``, checked to stay below the
    held-out block (``EVAL_SEED_BASE``)."""
    first = int(seed) * TRAIN_SEED_STRIDE + offset
    if first < 0 or first + n > EVAL_SEED_BASE:
        raise ValueError(f"training seeds {first}..{first + n - 1} leave [0, {EVAL_SEED_BASE}): "
                         "use a smaller seed or fewer episodes")
    return list(range(first, first + n))


def _rows(batch: StateBatch) -> np.ndarray:
    n = len(batch)
    return np.concatenate([batch.grids.reshape(n, -1).astype(np.int64), batch.rows[:, None],
                           batch.cols[:, None], batch.batteries[:, None]], axis=1)


class Teacher(Protocol):
    """What an extractor needs of an agent (any object will do; no agent class is imported):
    greedy actions, action values, and the states it stored while learning, if any."""

    def predict(self, states: StateBatch) -> np.ndarray: ...
    def action_values(self, states: StateBatch) -> np.ndarray: ...
    def visited_states(self) -> StateBatch | None: ...


def _greedy(agent: Teacher, states: StateBatch, q_values: np.ndarray) -> np.ndarray:
    # Labels from the values already in hand where they are the agent's greedy choice: one
    # consistent snapshot, and no second pass over millions of table states.
    if getattr(agent, "predict_is_argmax", False):
        return np.argmax(q_values, axis=1).astype(np.int64)
    return np.asarray(agent.predict(states), dtype=np.int64)


@declared
class ExperienceSettings(Declared):
    """The declared parameters of ``collect_experience`` (the harness's ``experience`` preset
    section), checked as an agent's or extractor's are."""

    constraints = {"n_episodes": Int(1), "epsilon": Real(0.0, 1.0),
                   "max_states": Int(1, none_ok=True), "max_episode_steps": Int(1, none_ok=True)}

    n_episodes: int = 200
    epsilon: float = 0.1
    max_states: int | None = None
    max_episode_steps: int | None = None


def collect_experience(agent: Teacher, env_config: EnvConfig, *, seed: int = 0,
                       **settings) -> Experience:
    """Roll ``agent`` out epsilon-greedily on training layouts and package what it knows.

    ``settings`` are ``ExperienceSettings``' parameters: ``n_episodes`` (200), ``epsilon``
    (0.1), ``max_states`` (None) and ``max_episode_steps`` (None); a bad value is a ValueError
    before anything rolls out.

    ``states``: the agent's ``visited_states()`` when it has them (a Q-table's keys, in table
    order, so ``q_values`` line up with ``table_q_values()``), followed by any rolled-out states
    the table lacks; otherwise the distinct rolled-out states. ``transitions`` index into them.
    ``max_states`` keeps the rolled-out states the transitions need (truncating the transitions
    if even those are too many) and fills up with a seeded sample of the table.
    ``max_episode_steps`` caps each rollout episode (default: the config's ``max_steps``,
    ``dzenv.rollout.ROLLOUT_CAP`` without one).
    """
    s = ExperienceSettings(**settings)
    n_episodes, epsilon, max_states = s.n_episodes, s.epsilon, s.max_states
    max_episode_steps = s.max_episode_steps
    rng = np.random.default_rng([int(seed), 0x5EED])
    ro = rollout(lambda: dzenv.make(env_config), training_seeds(seed, n_episodes), agent.predict,
                 epsilon=epsilon, rng=rng,
                 max_episode_steps=episode_cap(env_config, max_episode_steps))
    both = StateBatch.concat([ro.states, ro.next_states])
    _, first, inverse = np.unique(_rows(both), axis=0, return_index=True, return_inverse=True)
    # Number distinct states in order of first visit: reproducible and readable.
    order = np.argsort(first, kind="stable")
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    visited = both[first[order]]
    idx = rank[inverse.ravel()]
    t = len(ro.actions)
    src, dst = idx[:t], idx[t:]

    table = agent.visited_states()
    n_table = 0
    if table is not None and len(table):
        n_table = len(table)
        has_battery = bool((table.batteries >= 0).any())
        vb = visited.batteries if has_battery else np.full(len(visited), -1, dtype=np.int64)
        index = pd.MultiIndex.from_arrays([state_keys(table), table.batteries])
        first_rows = np.flatnonzero(~index.duplicated())  # a table lists each state once;
        pos = index[first_rows].get_indexer(                # be safe if one does not
            pd.MultiIndex.from_arrays([state_keys(visited), vb]))
        pos = np.where(pos >= 0, first_rows[np.maximum(pos, 0)], -1)
        new = pos < 0
        pos[new] = n_table + np.arange(int(new.sum()))
        src, dst = pos[src], pos[dst]
        extra_states = visited[np.flatnonzero(new)]
        table_q = (agent.table_q_values() if hasattr(agent, "table_q_values")
                   else agent.action_values(table))
        extra_q = agent.action_values(extra_states) if len(extra_states) else np.empty((0, 4))
        states = StateBatch.concat([table, extra_states])
        q_values = np.concatenate([np.asarray(table_q, dtype=np.float64),
                                   np.asarray(extra_q, dtype=np.float64).reshape(-1, 4)])
    else:
        states = visited
        q_values = np.asarray(agent.action_values(states), dtype=np.float64)

    keep_t = np.arange(t)
    if max_states is not None and len(states) > max_states:
        states, q_values, src, dst, keep_t = _cap(states, q_values, src, dst, max_states, rng)
    transitions = Transitions(src, ro.actions[keep_t], ro.rewards[keep_t], dst,
                              ro.terminated[keep_t], ro.episode[keep_t])
    return Experience(
        env_config=env_config, states=states, q_values=q_values,
        actions=_greedy(agent, states, q_values), teacher=agent.action_values,
        make_env=lambda: dzenv.make(env_config), transitions=transitions, seed=int(seed),
        extra={"agent": getattr(agent, "name", type(agent).__name__),
               "n_table_states": int(min(n_table, len(states))), "n_episodes": int(n_episodes),
               "epsilon": float(epsilon),
               "max_episode_steps": episode_cap(env_config, max_episode_steps),
               "rollout_mean_return": float(ro.returns.mean())
               if len(ro.returns) else float("nan"),
               # Rules the agent learnt itself (Sun's two-level agent), for rer's online mode.
               "rer_rules": getattr(agent, "rer_rules_", None)},
    )


def _cap(states, q_values, src, dst, max_states, rng):
    """At most ``max_states`` states, keeping the transitions' ones first."""
    # Cumulative count of distinct states touched by transitions 0..t: cut where it passes the cap.
    touched = np.stack([src, dst], axis=1).ravel()
    _, first = np.unique(touched, return_index=True)
    new_at = np.zeros(len(touched), dtype=np.int64)
    new_at[first] = 1
    per_transition = new_at.reshape(-1, 2).sum(axis=1).cumsum()
    keep_t = np.flatnonzero(per_transition <= max_states)
    needed = np.unique(np.concatenate([src[keep_t], dst[keep_t]]))
    rest = np.setdiff1d(np.arange(len(states)), needed)
    n_fill = max_states - len(needed)
    fill = np.sort(rng.choice(rest, size=min(n_fill, len(rest)), replace=False)) \
        if n_fill > 0 else np.empty(0, dtype=np.int64)
    kept = np.union1d(needed, fill)
    remap = np.full(len(states), -1, dtype=np.int64)
    remap[kept] = np.arange(len(kept))
    return (states[kept], q_values[kept], remap[src[keep_t]], remap[dst[keep_t]], keep_t)
