"""Stable-Baselines3 learners on the egocentric view (default) or the flat one-hot view.

``dqn`` (action values = the Q-network's outputs) and ``ppo`` (action values = the policy's
action logits, whose argmax is its greedy action; they are not returns). Another SB3 algorithm
is a subclass naming its class (``_algorithm``) and declaring its parameters. Budget unit:
environment steps (all training worlds together). CPU only, one torch thread per process
(several trainings share a machine).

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
can run code from an untrusted file. ``learn(..., checkpoint=FOLDER)`` keeps a checkpoint there
every ``checkpoint_every`` steps and, given a folder that holds one, resumes from it
(``agents.sb3_checkpoint``: what is kept and what is not).
"""

from __future__ import annotations

import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import pandas as pd
import torch
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnvWrapper

from agents.base import (
    CURVE_COLUMNS,
    TRAINING_REWARD_CONSTRAINTS,
    Agent,
    AgentFileError,
    read_weights,
    sample_from_logits,
    training_config,
    world_returns,
)
from dzenv.batch import StateBatch
from dzenv.env import DisasterZoneEnv
from dzenv.plumbing.files import atomic_path
from dzenv.plumbing.params import Int, IntList, OneOf, Real, check_int, declared
from dzenv.wrappers import EGOCENTRIC_CONSTRAINTS, FlatObservation, egocentric_states

WEIGHTS_FILE = "policy.pt"
# Steps between two checkpoints of a training given a checkpoint folder: about a minute of an
# 8x8 PPO on one core (2,230-2,940 steps per CPU second, README).
CHECKPOINT_EVERY = 200_000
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
                               "rescued": self._start - info["survivors_left"]
                               - info["survivors_lost"],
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


class BudgetBar(BaseCallback):
    """A training bar that stops at the budget. SB3's own (``progress_bar=True``) adds
    ``n_envs`` per step and SB3 runs whole rollouts past the budget, so it ends past its
    total (30,720/30,000); this one counts the same steps, clamped."""

    def __init__(self, budget: int, desc: str, done: int = 0):
        super().__init__()
        self.budget, self.desc, self.done, self.bar = int(budget), desc, int(done), None

    def _on_training_start(self) -> None:
        from tqdm.auto import tqdm

        self.bar = tqdm(total=self.budget, initial=min(self.done, self.budget), desc=self.desc,
                        unit="step", leave=False)

    def _on_step(self) -> bool:
        self.bar.update(min(self.training_env.num_envs, self.budget - self.bar.n))
        return True

    def _on_training_end(self) -> None:
        self.close()

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


@declared
class SB3Agent(Agent):
    """Shared wrapper: a subclass names its SB3 class (``_algorithm``) and declares the
    algorithm's keyword arguments as fields beside ours: ``net_arch`` (hidden layers),
    ``reward_scale``, ``rescue_reward`` (a rescue reward to train on instead of the world's;
    the curve's returns are restated in the world's), ``view``, ``n_envs`` and the egocentric
    view's ``radius``, ``time_scalar``, ``time_levels``. Every parameter SB3Agent itself does
    not declare goes to the algorithm."""

    budget_unit = "steps"
    constraints = {"net_arch": IntList(1), "reward_scale": Real(0.0, open_low=True),
                   "view": OneOf(*VIEWS), "n_envs": Int(1, 4096), **EGOCENTRIC_CONSTRAINTS,
                   **TRAINING_REWARD_CONSTRAINTS}
    net_arch: tuple[int, ...] = (128, 128)
    reward_scale: float = 0.1
    rescue_reward: float | None = None
    view: str = "egocentric"
    n_envs: int = 8
    radius: int = 3
    time_scalar: bool = True
    time_levels: int = 0

    def _validate(self) -> None:
        super()._validate()
        self.net_arch = tuple(int(n) for n in self.net_arch)  # JSON gives lists

    def __post_init__(self):
        super().__post_init__()
        self._model = None

    @staticmethod
    def _algorithm() -> type:
        raise NotImplementedError

    def algorithm_kwargs(self) -> dict:
        ours = set(SB3Agent.param_names())
        return {k: v for k, v in self.get_params().items() if k not in ours}

    def _make_venv(self):
        cfg = training_config(self.env_config, self.rescue_reward)
        if self.view == "egocentric":
            from agents.sb3_vec import DisasterZoneVecEnv

            return DisasterZoneVecEnv(cfg, self.n_envs, radius=self.radius,
                                      time_scalar=self.time_scalar,
                                      time_levels=self.time_levels)
        return DummyVecEnv([lambda: EpisodeStats(FlatObservation(DisasterZoneEnv(
            **cfg.kwargs()))) for _ in range(self.n_envs)])

    @property
    def model(self):
        if self._model is None:
            torch.set_num_threads(1)
            self._train_env = TrainingVecEnv(self._make_venv(), self.reward_scale)
            try:
                self._model = self._algorithm()(
                    "MlpPolicy", self._train_env, seed=self.seed, device="cpu", verbose=0,
                    policy_kwargs={"net_arch": list(self.net_arch)}, **self.algorithm_kwargs())
            except (TypeError, AssertionError) as exc:
                raise ValueError(f"agent {self.name!r}: bad parameter ({exc})") from exc
        return self._model

    # Agents whose ``learn`` takes ``checkpoint=`` (the harness passes one for long trainings).
    checkpoints = True

    def learn(self, budget: int, progress: bool = False, checkpoint: str | Path | None = None,
              checkpoint_every: int | None = None) -> pd.DataFrame:
        """Train for ``budget`` steps. With ``checkpoint`` (a folder): resume from the
        checkpoint there if there is one (a fresh agent only; the budget counts the steps
        taken before), and save one every ``checkpoint_every`` steps (``CHECKPOINT_EVERY``
        by default)."""
        from agents.sb3_checkpoint import CheckpointEvery, load_checkpoint

        check_int("budget", budget, 1)
        checkpoint_every = CHECKPOINT_EVERY if checkpoint_every is None else checkpoint_every
        check_int("checkpoint_every", checkpoint_every, 1)
        model = self.model
        torch.set_num_threads(1)
        done_before, resumed = len(self._train_env.rows), 0
        if checkpoint is not None and (Path(checkpoint) / "progress.json").is_file():
            if model.num_timesteps:
                raise ValueError("a checkpoint resumes into a fresh agent; this one has "
                                 f"trained {model.num_timesteps} steps already")
            resumed, done_before = load_checkpoint(self, Path(checkpoint)), 0
        self.resumed_from_ = resumed  # steps a checkpoint had taken (0: a fresh start)
        bar = BudgetBar(budget, self.name, resumed) if progress else None
        callbacks = [c for c in (bar, None if checkpoint is None else CheckpointEvery(
            self, Path(checkpoint), checkpoint_every)) if c is not None]
        try:
            if budget > resumed:
                model.learn(total_timesteps=int(budget - resumed), callback=callbacks,
                            reset_num_timesteps=False)
        finally:  # an interrupted training leaves no bar behind
            if bar is not None:
                bar.close()
        curve = world_returns(pd.DataFrame(self._train_env.rows[done_before:],
                                           columns=list(CURVE_COLUMNS)),
                              self.env_config, self.rescue_reward)
        curve["episode"] = np.arange(done_before, done_before + len(curve))
        return curve

    def observations(self, states: StateBatch) -> np.ndarray:
        """``float32[N, D]``: the states as the network sees them (the training view)."""
        cfg = self.env_config
        if self.view == "egocentric":
            return egocentric_states(states, self.radius, cfg.max_battery, cfg.max_steps,
                                     self.time_scalar, self.time_levels, cfg.deadline_max)
        if len(states) == 0:
            return np.zeros((0, self.model.observation_space.shape[0]), dtype=np.float32)
        return states.flat(cfg.max_battery, cfg.deadline_max)

    def action_values(self, states: StateBatch) -> np.ndarray:
        if len(states) == 0:  # torch's distributions refuse an empty batch
            return np.zeros((0, 4))
        with torch.no_grad():
            return self._values(torch.as_tensor(self.observations(states))).double().numpy()

    def _values(self, obs: torch.Tensor) -> torch.Tensor:
        raise NotImplementedError

    def save_state(self, folder: Path) -> None:
        with atomic_path(folder / WEIGHTS_FILE) as tmp:
            torch.save(self.model.policy.state_dict(), tmp)

    def load_state(self, folder: Path) -> None:
        path = folder / WEIGHTS_FILE
        state = read_weights(path, "policy")
        try:
            self.model.policy.load_state_dict(state)
        except RuntimeError as exc:
            raise AgentFileError(f"{path}: weights do not fit the network that agent.json "
                                 f"describes ({str(exc).splitlines()[0]})") from exc


@declared
class DQNAgent(SB3Agent):
    """SB3 DQN. Defaults: see ``docs/agents.md`` for how they were chosen.

    ``n_steps`` is SB3's n-step return (1 = plain DQN).
    """

    name = "dqn"
    constraints = {**SB3Agent.constraints, "learning_rate": Real(0.0, open_low=True),
                   "buffer_size": Int(1), "learning_starts": Int(0), "batch_size": Int(1),
                   "gamma": Real(0.0, 1.0), "train_freq": Int(1), "gradient_steps": Int(-1),
                   "target_update_interval": Int(1), "exploration_fraction": Real(0.0, 1.0),
                   "exploration_final_eps": Real(0.0, 1.0), "n_steps": Int(1)}
    learning_rate: float = 5e-4
    buffer_size: int = 200_000
    learning_starts: int = 10_000
    batch_size: int = 256
    gamma: float = 0.99
    # train_freq counts vector steps: one gradient step of 256 per 32 transitions.
    train_freq: int = 1
    gradient_steps: int = 1
    target_update_interval: int = 8_000
    exploration_fraction: float = 0.2
    exploration_final_eps: float = 0.05
    n_steps: int = 1
    n_envs: int = 32

    @staticmethod
    def _algorithm() -> type:
        from stable_baselines3 import DQN

        return DQN

    def _values(self, obs):
        return self.model.q_net(obs)


@declared
class PPOAgent(SB3Agent):
    """SB3 PPO; action values are the policy's logits (argmax = its greedy action)."""

    name = "ppo"
    constraints = {**SB3Agent.constraints, "learning_rate": Real(0.0, open_low=True),
                   "n_steps": Int(2), "batch_size": Int(2), "n_epochs": Int(1),
                   "gamma": Real(0.0, 1.0), "gae_lambda": Real(0.0, 1.0), "ent_coef": Real(0.0)}
    learning_rate: float = 3e-4
    n_steps: int = 128
    batch_size: int = 256
    n_epochs: int = 4
    gamma: float = 0.99
    gae_lambda: float = 0.95
    ent_coef: float = 0.01
    net_arch: tuple[int, ...] = (256, 256)
    n_envs: int = 16

    @staticmethod
    def _algorithm() -> type:
        from stable_baselines3 import PPO

        return PPO

    def _values(self, obs):
        return self.model.policy.get_distribution(obs).distribution.logits

    def sample_actions(self, states, rng):
        return sample_from_logits(self.action_values(states), rng)
