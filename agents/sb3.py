"""Stable-Baselines3 learners on the flat one-hot view (``dzenv.wrappers.FlatObservation``).

``dqn`` (action values = the Q-network's outputs) and ``ppo`` (action values = the policy's
action logits, whose argmax is its greedy action; they are not returns). Another SB3 algorithm
is a subclass naming ``algo`` and ``defaults``. Budget unit: environment steps. CPU only, one
torch thread per process (several trainings share a machine).

Saved as the policy's ``state_dict`` (``torch.save``) next to ``agent.json``, loaded with
``torch.load(..., weights_only=True)``: SB3's own zip restores objects with cloudpickle, which
can run code from an untrusted file.
"""

from __future__ import annotations

import pickle
import warnings
import zipfile
from pathlib import Path
from typing import ClassVar

import gymnasium as gym
import numpy as np
import pandas as pd
import torch

from agents.base import CURVE_COLUMNS, Agent, AgentFileError, register_agent
from dzenv.batch import StateBatch
from dzenv.env import DisasterZoneEnv
from dzenv.wrappers import FlatObservation

WEIGHTS_FILE = "policy.pt"


class CurveRecorder(gym.Wrapper):
    """Records the learning-curve columns of every finished episode."""

    def __init__(self, env):
        super().__init__(env)
        self.rows: list[tuple] = []
        self._start = 0
        self._return = 0.0

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        self._start, self._return = info["survivors_left"], 0.0
        return obs, info

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        self._return += reward
        if terminated or truncated:
            self.rows.append((len(self.rows), self._return,
                              self._start - info["survivors_left"], info["steps"],
                              info["battery"] <= 0))
        return obs, reward, terminated, truncated, info


class SB3Agent(Agent):
    """Shared wrapper: subclasses set ``algo`` (an SB3 class) and ``defaults``.

    ``defaults`` holds the algorithm's keyword arguments plus ``net_arch`` (hidden layers).
    """

    algo: ClassVar[type]
    budget_unit = "steps"
    #: Parameters of ours, not the SB3 algorithm's (never passed to it).
    own_params: ClassVar[tuple[str, ...]] = ("net_arch",)

    def __init__(self, env_config, seed=0, **params):
        super().__init__(env_config, seed=seed, **params)
        net = self.params["net_arch"]
        if not (isinstance(net, list | tuple) and net and all(
                isinstance(n, int) and not isinstance(n, bool) and n > 0 for n in net)):
            raise ValueError(f"net_arch must be a non-empty list of positive layer sizes, "
                             f"got {net!r}")
        self._model = None

    @property
    def model(self):
        if self._model is None:
            torch.set_num_threads(1)
            self._recorder = CurveRecorder(
                FlatObservation(DisasterZoneEnv(**self.env_config.kwargs())))
            kwargs = {k: v for k, v in self.params.items() if k not in self.own_params}
            try:
                self._model = self.algo(
                    "MlpPolicy", self._train_env(self._recorder), seed=self.seed,
                    device="cpu", verbose=0,
                    policy_kwargs={"net_arch": list(self.params["net_arch"])}, **kwargs)
            except TypeError as exc:
                raise ValueError(f"agent {self.name!r}: bad parameter ({exc})") from exc
        return self._model

    def learn(self, budget: int, progress: bool = False) -> pd.DataFrame:
        if isinstance(budget, bool) or not isinstance(budget, (int, np.integer)) or budget < 1:
            raise ValueError(f"budget must be a positive number of steps, got {budget!r}")
        model = self.model
        torch.set_num_threads(1)
        done_before = len(self._recorder.rows)
        model.learn(total_timesteps=int(budget), progress_bar=progress,
                    reset_num_timesteps=False)
        return pd.DataFrame(self._recorder.rows[done_before:], columns=list(CURVE_COLUMNS))

    def _train_env(self, env: gym.Env) -> gym.Env:
        """The environment the algorithm trains on, wrapped around the curve recorder (so the
        learning curve keeps the environment's own rewards); subclasses may wrap it."""
        return env

    def _tensor(self, states: StateBatch) -> torch.Tensor:
        if len(states) == 0:
            n = self.model.observation_space.shape[0]
            return torch.zeros((0, n))
        return torch.as_tensor(states.flat(self.env_config.max_battery))

    def action_values(self, states: StateBatch) -> np.ndarray:
        with torch.no_grad():
            return self._values(self._tensor(states)).double().numpy()

    def _values(self, obs: torch.Tensor) -> torch.Tensor:
        raise NotImplementedError

    def _save_state(self, folder: Path) -> None:
        tmp = folder / (WEIGHTS_FILE + ".tmp")
        torch.save(self.model.policy.state_dict(), tmp)
        tmp.replace(folder / WEIGHTS_FILE)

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


@register_agent
class DQNAgent(SB3Agent):
    """SB3 DQN. Defaults: see ``docs/agents.md`` for how they were chosen.

    ``reward_scale`` multiplies the rewards of the training environment only (the learning
    curve and evaluation keep the environment's own rewards); a positive factor leaves the
    optimal policy unchanged. ``n_steps`` is SB3's n-step return (1 = plain DQN).
    """

    name = "dqn"
    algo = property(lambda self: _dqn())
    defaults = {"learning_rate": 1e-3, "buffer_size": 100_000, "learning_starts": 1_000,
                "batch_size": 64, "gamma": 0.99, "train_freq": 4, "gradient_steps": 1,
                "target_update_interval": 1_000, "exploration_fraction": 0.3,
                "exploration_final_eps": 0.05, "n_steps": 1, "net_arch": [256, 256],
                "reward_scale": 0.1}

    own_params = ("net_arch", "reward_scale")

    def __init__(self, env_config, seed=0, **params):
        super().__init__(env_config, seed=seed, **params)
        scale = self.params["reward_scale"]
        if isinstance(scale, bool) or not isinstance(scale, int | float) or not scale > 0:
            raise ValueError(f"reward_scale must be a positive number, got {scale!r}")

    def _train_env(self, env):
        scale = float(self.params["reward_scale"])
        if scale == 1.0:
            return env
        return gym.wrappers.TransformReward(env, lambda r: r * scale)

    def _values(self, obs):
        return self.model.q_net(obs)


@register_agent
class PPOAgent(SB3Agent):
    """SB3 PPO; action values are the policy's logits (argmax = its greedy action)."""

    name = "ppo"
    algo = property(lambda self: _ppo())
    defaults = {"learning_rate": 3e-4, "n_steps": 1024, "batch_size": 64, "n_epochs": 10,
                "gamma": 0.99, "ent_coef": 0.01, "net_arch": [64, 64]}

    def _values(self, obs):
        return self.model.policy.get_distribution(obs).distribution.logits
