"""Tabular Q-learning on any Gymnasium environment with ``Discrete`` observations and actions.

Plain Python: a dict from observation to a Q-vector. It is the generic path of the ``qtable``
learner (``TabularQ``, for checks against environments with known optimal values such as Taxi
and FrozenLake) and, on ``dzenv.wrappers.StateKeyObservation``, the reference that the compiled
learner in ``agents.qtable_fast`` must agree with.

Conventions shared with the compiled learner (so the two consume one generator identically):
one ``np.random.Generator`` drives the environment (it becomes ``env.unwrapped.np_random``) and
exploration; per step ``rng.random() < epsilon``, then ``rng.integers(0, n_actions)`` when
exploring, else the greedy action (ties to the lowest index). A state enters the table only
when its row is updated; looking up an absent state reads zeros (the Q initialisation), which
changes no action or value compared with inserting it. Bootstrap on truncation, not on
termination. Epsilon decays once per episode: ``max(epsilon_min, epsilon * epsilon_decay)``;
alpha likewise with ``alpha_decay`` and ``alpha_min`` (off by default).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import gymnasium as gym
import numpy as np
import pandas as pd

from dzenv.plumbing.params import Real


def check_discrete(env: gym.Env) -> tuple[int, int]:
    """``(n_states, n_actions)``; a ``ValueError`` unless both spaces are ``Discrete``."""
    obs, act = env.observation_space, env.action_space
    if not isinstance(obs, gym.spaces.Discrete) or not isinstance(act, gym.spaces.Discrete):
        raise ValueError(
            "tabular Q-learning needs Discrete observation and action spaces; got "
            f"{type(obs).__name__} observations and {type(act).__name__} actions"
        )
    return int(obs.n), int(act.n)


RATE_NAMES = ("alpha", "gamma", "epsilon", "epsilon_decay", "epsilon_min", "alpha_decay",
              "alpha_min")


def rate_constraints(none_ok: bool = False) -> dict:
    """What each learning rate may hold: alpha in (0, 1], every other rate in [0, 1] (the
    decays are per-episode factors, 1 = off); ``none_ok`` lets a rate be left to a default."""
    return {name: Real(0.0, 1.0, open_low=name == "alpha", none_ok=none_ok)
            for name in RATE_NAMES}


def check_rates(alpha, gamma, epsilon, epsilon_decay, epsilon_min, alpha_decay=1.0,
                alpha_min=0.0) -> None:
    values = (alpha, gamma, epsilon, epsilon_decay, epsilon_min, alpha_decay, alpha_min)
    for (name, constraint), value in zip(rate_constraints().items(), values, strict=True):
        constraint.check(name, value)


def q_learning(env: gym.Env, n_episodes: int, rng: np.random.Generator, *, alpha: float,
               gamma: float, epsilon: float, epsilon_decay: float = 1.0,
               epsilon_min: float = 0.0, q: dict | None = None, post_step_update: bool = False,
               episode_info: Callable[[dict, dict], tuple] | None = None,
               alpha_decay: float = 1.0, alpha_min: float = 0.0, lam: float = 0.0):
    """Train for ``n_episodes``; returns ``(q, rows, epsilon)``.

    ``alpha`` decays like epsilon, once per episode: ``max(alpha_min, alpha * alpha_decay)``.

    ``post_step_update`` updates the row of the state *after* the step (bootstrapping from it
    too), as the thesis's listing does. ``episode_info(first_info, last_info)`` gives extra
    curve columns per episode. ``rows``: ``(episode, return, steps, terminated, *extra)``.

    ``lam`` > 0 waits for the episode's end and then updates its steps, last first, towards
    Peng's lambda-return ``G_t = r_t + gamma ((1 - lam) max Q(s_t+1) + lam G_t+1)``, the
    next state's greedy value read after its own update (``agents.qtable_fast``'s rule).
    """
    n_actions = int(env.action_space.n)
    env.unwrapped.np_random = rng
    q = {} if q is None else q
    rows = []
    for episode in range(n_episodes):
        obs, first = env.reset()
        s = int(obs)
        total, steps = 0.0, 0
        played = []  # (state, action, reward) while lam defers the updates
        while True:
            if rng.random() < epsilon:
                action = int(rng.integers(0, n_actions))
            else:
                row = q.get(s)
                action = 0 if row is None else int(np.argmax(row))
            obs, reward, terminated, truncated, info = env.step(action)
            s2 = int(obs)
            total += reward
            steps += 1
            if lam > 0 and not post_step_update:
                played.append((s, action, reward))
            elif post_step_update:
                row = q.get(s2)
                if row is None:
                    row = q[s2] = np.zeros(n_actions)
                target = reward if terminated else reward + gamma * row.max()
                row[action] += alpha * (target - row[action])
            else:
                boot = 0.0
                if not terminated:
                    nxt = q.get(s2)
                    if nxt is not None:
                        boot = nxt.max()
                row = q.get(s)
                if row is None:
                    row = q[s] = np.zeros(n_actions)
                row[action] += alpha * (reward + gamma * boot - row[action])
            s = s2
            if terminated or truncated:
                break
        if played:
            last = None if terminated else q.get(s)
            nxt = 0.0 if last is None else last.max()
            g = nxt
            for state, action, reward in reversed(played):
                g = reward + gamma * ((1.0 - lam) * nxt + lam * g)
                row = q.setdefault(state, np.zeros(n_actions))
                row[action] += alpha * (g - row[action])
                nxt = row.max()
        extra = episode_info(first, info) if episode_info else ()
        rows.append((episode, total, steps, bool(terminated), *extra))
        epsilon = max(epsilon_min, epsilon * epsilon_decay)
        alpha = max(alpha_min, alpha * alpha_decay)
    return q, rows, epsilon


@dataclass
class TabularQ:
    """The ``qtable`` learner on any Discrete Gymnasium environment::

        learner = TabularQ(gymnasium.make("Taxi-v4"), seed=0)
        curve = learner.learn(5000)          # episodes -> DataFrame(episode, return, steps, ...)
        learner.predict(obs); learner.q_values(obs); learner.greedy_policy()
    """

    env: gym.Env
    seed: int = 0
    alpha: float = 0.1
    gamma: float = 0.99
    epsilon: float = 0.1
    epsilon_decay: float = 1.0
    epsilon_min: float = 0.0
    q: dict = field(default_factory=dict)

    def __post_init__(self):
        self.n_states, self.n_actions = check_discrete(self.env)
        check_rates(self.alpha, self.gamma, self.epsilon, self.epsilon_decay, self.epsilon_min)
        self._rng = np.random.default_rng(self.seed)

    def learn(self, n_episodes: int) -> pd.DataFrame:
        self.q, rows, self.epsilon = q_learning(
            self.env, n_episodes, self._rng, alpha=self.alpha, gamma=self.gamma,
            epsilon=self.epsilon, epsilon_decay=self.epsilon_decay,
            epsilon_min=self.epsilon_min, q=self.q)
        return pd.DataFrame(rows, columns=["episode", "return", "steps", "terminated"])

    def q_values(self, obs: int) -> np.ndarray:
        row = self.q.get(int(obs))
        return np.zeros(self.n_actions) if row is None else row.copy()

    def predict(self, obs: int) -> int:
        return int(np.argmax(self.q_values(obs)))

    def greedy_policy(self) -> np.ndarray:
        """``int64[n_states]``: the greedy action of every state (0 where unseen)."""
        return np.array([self.predict(s) for s in range(self.n_states)], dtype=np.int64)
