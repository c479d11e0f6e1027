"""Stable-Baselines3 learners on the egocentric view (default) or the flat one-hot view.

``dqn`` (action values = the Q-network's outputs) and ``ppo`` (action values = the policy's
action logits, whose argmax is its greedy action; they are not returns). Another SB3 algorithm
is a subclass naming ``algo`` and ``defaults``. Budget unit: environment steps (all training
worlds together). CPU only, one torch thread per process (several trainings share a machine).

``view="egocentric"`` trains on ``dzenv.vector.DisasterZoneVecEnv`` (``n_envs`` worlds in one
compiled call) and reads states with ``dzenv.wrappers.egocentric_states``, the same compiled
encoder; ``view="flat"`` trains on SB3's ``DummyVecEnv`` of ``FlatObservation`` environments.
``reward_scale`` multiplies the rewards the algorithm sees (SB3's losses are scale-sensitive);
the learning curve and evaluation keep the environment's own rewards.

``predict`` is greedy; ``sample_actions(states, rng)`` plays the stochastic policy (PPO: a draw
from the policy, DQN: epsilon-greedy with ``epsilon``, 0.05 by default), since a deterministic
policy on a partial view can loop where a sampled one moves on.

Saved as the policy's ``state_dict`` (``torch.save``) next to ``agent.json``, loaded with
``torch.load(..., weights_only=True)``: SB3's own zip restores objects with cloudpickle, which
can run code from an untrusted file.
"""

from __future__ import annotations

import pickle
import time
import warnings
import zipfile
from pathlib import Path
from typing import ClassVar

import gymnasium as gym
import numpy as np
import pandas as pd
import torch
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnvWrapper

from agents.base import CURVE_COLUMNS, Agent, AgentFileError
from dzenv.batch import StateBatch
from dzenv.env import DisasterZoneEnv
from dzenv.wrappers import FlatObservation, check_egocentric_args, egocentric_states
from extractors.formats import atomic_path

WEIGHTS_FILE = "policy.pt"
VIEWS = ("egocentric", "flat")


class EpisodeStats(gym.Wrapper):
    """Adds ``info["episode"]`` at the end of every episode, as ``DisasterZoneVecEnv`` does
    (Monitor's ``r``, ``l``, ``t`` plus ``rescued``, ``survivors``, ``battery_out``)."""

    def __init__(self, env):
        super().__init__(env)
        self._start, self._return, self._t0 = 0, 0.0, time.perf_counter()

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        self._start, self._return = info["survivors_left"], 0.0
        return obs, info

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        self._return += reward
        if terminated or truncated:
            info["episode"] = {"r": self._return, "l": info["steps"],
                               "t": round(time.perf_counter() - self._t0, 6),
                               "rescued": self._start - info["survivors_left"],
                               "survivors": self._start, "battery_out": info["battery"] <= 0}
        return obs, reward, terminated, truncated, info


class TrainingVecEnv(VecEnvWrapper):
    """Records the learning-curve row of every finished episode (from ``info["episode"]``,
    the environment's own rewards) and scales the rewards the algorithm sees."""

    def __init__(self, venv, reward_scale: float = 1.0):
        super().__init__(venv)
        self.reward_scale = float(reward_scale)
        self.rows: list[tuple] = []

    def reset(self):
        return self.venv.reset()

    def step_wait(self):
        obs, rewards, dones, infos = self.venv.step_wait()
        for i in np.flatnonzero(dones):
            ep = infos[i]["episode"]
            self.rows.append((len(self.rows), ep["r"], ep["rescued"], ep["l"],
                              bool(ep["battery_out"])))
        if self.reward_scale != 1.0:
            rewards = rewards * np.float32(self.reward_scale)
        return obs, rewards, dones, infos


def _check_positive_int(name, value, high):
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or \
            not 1 <= value <= high:
        raise ValueError(f"{name} must be an integer 1..{high}, got {value!r}")


class SB3Agent(Agent):
    """Shared wrapper: subclasses set ``algo`` (an SB3 class) and ``defaults``.

    ``defaults`` holds the algorithm's keyword arguments plus our own (``own_params``):
    ``net_arch`` (hidden layers), ``reward_scale``, ``view``, ``n_envs`` and the egocentric
    view's ``radius``, ``time_scalar``, ``time_levels``.
    """

    algo: ClassVar[type]
    budget_unit = "steps"
    #: Parameters of ours, not the SB3 algorithm's (never passed to it).
    own_params: ClassVar[tuple[str, ...]] = ("net_arch", "reward_scale", "view", "n_envs",
                                             "radius", "time_scalar", "time_levels")
    view_defaults: ClassVar[dict] = {"view": "egocentric", "n_envs": 8, "radius": 3,
                                     "time_scalar": True, "time_levels": 0}

    def __init__(self, env_config, seed=0, **params):
        super().__init__(env_config, seed=seed, **params)
        p = self.params
        net = p["net_arch"]
        if not (isinstance(net, list | tuple) and net and all(
                isinstance(n, int) and not isinstance(n, bool) and n > 0 for n in net)):
            raise ValueError(f"net_arch must be a non-empty list of positive layer sizes, "
                             f"got {net!r}")
        scale = p["reward_scale"]
        if isinstance(scale, bool) or not isinstance(scale, int | float) or not scale > 0:
            raise ValueError(f"reward_scale must be a positive number, got {scale!r}")
        if p["view"] not in VIEWS:
            raise ValueError(f"view must be one of {', '.join(VIEWS)}; got {p['view']!r}")
        _check_positive_int("n_envs", p["n_envs"], 4096)
        check_egocentric_args(p["radius"], p["time_scalar"], p["time_levels"])
        self._model = None

    def _make_venv(self):
        p, cfg = self.params, self.env_config
        if p["view"] == "egocentric":
            from dzenv.vector import DisasterZoneVecEnv

            return DisasterZoneVecEnv(cfg, p["n_envs"], radius=p["radius"],
                                      time_scalar=p["time_scalar"],
                                      time_levels=p["time_levels"])
        return DummyVecEnv([lambda: EpisodeStats(FlatObservation(DisasterZoneEnv(
            **cfg.kwargs()))) for _ in range(p["n_envs"])])

    @property
    def model(self):
        if self._model is None:
            torch.set_num_threads(1)
            self._train_env = TrainingVecEnv(self._make_venv(), self.params["reward_scale"])
            kwargs = {k: v for k, v in self.params.items() if k not in self.own_params}
            try:
                self._model = self.algo(
                    "MlpPolicy", self._train_env, seed=self.seed, device="cpu", verbose=0,
                    policy_kwargs={"net_arch": list(self.params["net_arch"])}, **kwargs)
            except (TypeError, AssertionError) as exc:
                raise ValueError(f"agent {self.name!r}: bad parameter ({exc})") from exc
        return self._model

    def learn(self, budget: int, progress: bool = False) -> pd.DataFrame:
        if isinstance(budget, bool) or not isinstance(budget, (int, np.integer)) or budget < 1:
            raise ValueError(f"budget must be a positive number of steps, got {budget!r}")
        model = self.model
        torch.set_num_threads(1)
        done_before = len(self._train_env.rows)
        model.learn(total_timesteps=int(budget), progress_bar=progress,
                    reset_num_timesteps=False)
        curve = pd.DataFrame(self._train_env.rows[done_before:], columns=list(CURVE_COLUMNS))
        curve["episode"] = np.arange(done_before, done_before + len(curve))
        return curve

    def observations(self, states: StateBatch) -> np.ndarray:
        """``float32[N, D]``: the states as the network sees them (the training view)."""
        p, cfg = self.params, self.env_config
        if p["view"] == "egocentric":
            return egocentric_states(states, p["radius"], cfg.max_battery, cfg.max_steps,
                                     p["time_scalar"], p["time_levels"])
        if len(states) == 0:
            return np.zeros((0, self.model.observation_space.shape[0]), dtype=np.float32)
        return states.flat(cfg.max_battery)

    def action_values(self, states: StateBatch) -> np.ndarray:
        with torch.no_grad():
            return self._values(torch.as_tensor(self.observations(states))).double().numpy()

    def sample_actions(self, states: StateBatch, rng: np.random.Generator) -> np.ndarray:
        """The stochastic policy's actions, drawn with ``rng`` (see the module docstring)."""
        raise NotImplementedError

    def _values(self, obs: torch.Tensor) -> torch.Tensor:
        raise NotImplementedError

    def _save_state(self, folder: Path) -> None:
        with atomic_path(folder / WEIGHTS_FILE) as tmp:
            torch.save(self.model.policy.state_dict(), tmp)

    def _load_state(self, folder: Path) -> None:
        path = folder / WEIGHTS_FILE
        if not path.exists():
            raise AgentFileError(f"{folder}: no {WEIGHTS_FILE}, the saved policy is missing")
        try:
            with warnings.catch_warnings():
                # torch warns about foreign pickle protocols before refusing them; the refusal
                # is what the user needs to see.
                warnings.simplefilter("ignore", UserWarning)
                state = torch.load(path, map_location="cpu", weights_only=True)
        except (pickle.UnpicklingError, RuntimeError, EOFError, OSError, ValueError,
                zipfile.BadZipFile, AttributeError) as exc:
            raise AgentFileError(f"{path}: damaged or not a weights file ({exc})") from exc
        if not isinstance(state, dict) or not all(isinstance(v, torch.Tensor)
                                                   for v in state.values()):
            raise AgentFileError(f"{path}: not a policy state_dict")
        try:
            self.model.policy.load_state_dict(state)
        except RuntimeError as exc:
            raise AgentFileError(f"{path}: weights do not fit the network that agent.json "
                                 f"describes ({str(exc).splitlines()[0]})") from exc


def _dqn():
    from stable_baselines3 import DQN

    return DQN


def _ppo():
    from stable_baselines3 import PPO

    return PPO


class DQNAgent(SB3Agent):
    """SB3 DQN. Defaults: see ``docs/agents.md`` for how they were chosen.

    ``n_steps`` is SB3's n-step return (1 = plain DQN).
    """

    name = "dqn"
    algo = property(lambda self: _dqn())
    # train_freq counts vector steps: one gradient step of 256 per 32 transitions.
    defaults = {"learning_rate": 5e-4, "buffer_size": 200_000, "learning_starts": 10_000,
                "batch_size": 256, "gamma": 0.99, "train_freq": 1, "gradient_steps": 1,
                "target_update_interval": 8_000, "exploration_fraction": 0.2,
                "exploration_final_eps": 0.05, "n_steps": 1, "net_arch": [128, 128],
                "reward_scale": 0.1, **SB3Agent.view_defaults, "n_envs": 32}

    def _values(self, obs):
        return self.model.q_net(obs)

    def sample_actions(self, states, rng, epsilon: float = 0.05):
        actions = self.predict(states)
        explore = rng.random(len(actions)) < epsilon
        actions[explore] = rng.integers(0, 4, size=int(explore.sum()))
        return actions


class PPOAgent(SB3Agent):
    """SB3 PPO; action values are the policy's logits (argmax = its greedy action)."""

    name = "ppo"
    algo = property(lambda self: _ppo())
    defaults = {"learning_rate": 3e-4, "n_steps": 128, "batch_size": 256, "n_epochs": 4,
                "gamma": 0.99, "gae_lambda": 0.95, "ent_coef": 0.01, "net_arch": [256, 256],
                "reward_scale": 0.1, **SB3Agent.view_defaults, "n_envs": 16}

    def _values(self, obs):
        return self.model.policy.get_distribution(obs).distribution.logits

    def sample_actions(self, states, rng):
        logits = self.action_values(states)
        p = np.exp(logits - logits.max(axis=1, keepdims=True))
        cdf = np.cumsum(p / p.sum(axis=1, keepdims=True), axis=1)
        u = rng.random(len(states))[:, None]
        return np.minimum((u > cdf).sum(axis=1), 3).astype(np.int64)
