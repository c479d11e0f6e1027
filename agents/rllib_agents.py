"""RLlib learners, ``rllib-ppo`` and ``rllib-dqn``, on the same egocentric view and the same
compiled vector env as the other deep agents. An optional extra: ``pip install -e
".[rllib]"`` (``ray[rllib]`` 2.61 pins ``gymnasium==1.2.2``; README, "Optional: RLlib").

RLlib's new API stack, configured as its documentation shows: ``PPOConfig``/``DQNConfig``,
one local ``EnvRunner`` (``num_env_runners=0``) whose ``n_envs`` worlds are
``dzenv.vector.DisasterZoneVectorEnv`` itself (``gym_env_vectorize_mode="vector_entry_point"``,
the ``"next-step"`` autoreset RLlib's runners assume), one local learner, ``DefaultModelConfig``
networks. Everything runs in the calling process, so the agent reserves no Ray resources: in
a study on the Ray executor it trains inside its cell's task, on the cell's CPU, in the
study's Ray session; anywhere else it starts a local Ray instance of one CPU (RLlib needs one).

Defaults: RLlib's own for every algorithm setting (PPO: learning rate 5e-5, 30 epochs of
minibatches of 128 over 4,000 steps, lambda 1.0, a KL penalty, no entropy bonus; DQN: double
and dueling Q, a prioritised episode buffer of 50,000, batches of 32); the project's for the
worlds, the view and the network sizes. ``SB3_MATCHED`` (the ``thesis-matched`` preset) sets
SB3's. Budget unit: environment steps; RLlib samples in whole iterations, so a training ends
at the first iteration past the budget (``trained_steps_`` says where).

Action values: PPO's logits, DQN's Q-values. Saved as the RLModule's ``state_dict``
(``torch.save``), read back with ``weights_only=True`` into a module built from agent.json;
RLlib's own checkpoints are not used (they restore pickled objects).
"""

from __future__ import annotations

import logging
import os
import warnings
from pathlib import Path

import numpy as np
import pandas as pd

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
from dzenv.plumbing.files import atomic_path
from dzenv.plumbing.params import Int, IntList, OneOf, Real, check_int, declared
from dzenv.wrappers import EGOCENTRIC_CONSTRAINTS, egocentric_states

INSTALL = 'pip install -e ".[rllib]"'
WEIGHTS_FILE = "module.pt"
ENV_NAME = "dzrules-egocentric"
BOOL = OneOf(True, False)

SB3_MATCHED = {
    "rllib-ppo": {"learning_rate": 3e-4, "n_steps": 128, "batch_size": 256, "n_epochs": 4,
                  "gae_lambda": 0.95, "ent_coef": 0.01, "clip_epsilon": 0.2,
                  "vf_coef": 0.5, "kl_coef": 0.0, "vf_clip": 1e9, "max_grad_norm": 0.5,
                  "vf_share_layers": False, "orthogonal_init": True, "adam_eps": 1e-5},
    "rllib-dqn": {"learning_rate": 5e-4, "buffer_size": 200_000, "batch_size": 256,
                  "learning_starts": 10_000, "target_update_interval": 8_000,
                  "replay_ratio": 8.0, "exploration_fraction": 0.2, "double_dqn": False,
                  "dueling": False, "prioritized": False, "max_grad_norm": 10.0,
                  "train_freq": 32},
}


def _env_creator(ctx):
    """RLlib's env factory: the compiled vector env when RLlib asks for ``num_envs``, else one
    ordinary environment on the same egocentric view."""
    from agents.episode_rows import EpisodeRows
    from dzenv.config import EnvConfig
    from dzenv.env import DisasterZoneEnv
    from dzenv.vector import DisasterZoneVectorEnv
    from dzenv.wrappers import EgocentricObservation

    cfg, view = EnvConfig(**ctx["env"]), ctx["view"]
    if ctx.get("num_envs"):
        return EpisodeRows(DisasterZoneVectorEnv(cfg, ctx["num_envs"], autoreset_mode="next-step",
                                                 **view), ctx["reward_scale"])
    return EgocentricObservation(DisasterZoneEnv(**cfg.kwargs()), **view)


def _episode_rows(env) -> list:
    from agents.episode_rows import EpisodeRows

    while not isinstance(env, EpisodeRows):
        env = env.env
    return env.rows


@declared
class RLlibAgent(Agent):
    budget_unit = "steps"
    # ray[default] has ray.rllib's code but not its dependencies (dm-tree is one).
    requires = ("ray.rllib", "tree")
    install = INSTALL
    constraints = {"net_arch": IntList(1), "reward_scale": Real(0.0, open_low=True),
                   "n_envs": Int(1, 4096), "activation": OneOf("tanh", "relu"),
                   "learning_rate": Real(0.0, open_low=True), "gamma": Real(0.0, 1.0),
                   "max_grad_norm": Real(0.0), **EGOCENTRIC_CONSTRAINTS,
                   **TRAINING_REWARD_CONSTRAINTS}
    net_arch: tuple[int, ...] = (128, 128)
    reward_scale: float = 0.1
    rescue_reward: float | None = None  # agents.base.training_config
    n_envs: int = 8
    activation: str = "tanh"
    gamma: float = 0.99
    max_grad_norm: float = 0.0  # 0: RLlib's default (PPO: none; DQN: 40, by global norm)
    radius: int = 3
    time_scalar: bool = True
    time_levels: int = 0

    def _validate(self) -> None:
        super()._validate()
        self.net_arch = tuple(int(n) for n in self.net_arch)

    def __post_init__(self):
        super().__post_init__()
        self._module = None

    def _algorithm_config(self):
        raise NotImplementedError

    def _model_config(self) -> dict:
        """The subclass's own fields of RLlib's ``DefaultModelConfig``."""
        return {}

    def _config(self):
        from ray.rllib.core.rl_module.default_model_config import DefaultModelConfig

        view = {"radius": self.radius, "time_scalar": self.time_scalar,
                "time_levels": self.time_levels}
        config = self._algorithm_config()
        config = (config
                  .environment(env=ENV_NAME, env_config={
                      "env": training_config(self.env_config, self.rescue_reward).kwargs(),
                      "view": view,
                      "reward_scale": self.reward_scale})
                  .env_runners(num_env_runners=0, num_envs_per_env_runner=self.n_envs,
                               gym_env_vectorize_mode="vector_entry_point")
                  .learners(num_learners=0)
                  .rl_module(model_config=DefaultModelConfig(
                      fcnet_hiddens=list(self.net_arch), fcnet_activation=self.activation,
                      **self._model_config()))
                  .debugging(seed=self.seed, log_level="ERROR"))
        if self.max_grad_norm > 0:
            config = config.training(grad_clip=self.max_grad_norm, grad_clip_by="global_norm")
        return config

    @property
    def module(self):
        """The RLModule (a torch ``nn.Module``), built from the parameters alone."""
        if self._module is None:
            import gymnasium as gym
            import torch

            from dzenv.wrappers import egocentric_space

            torch.manual_seed(self.seed)
            cfg = self.env_config
            obs_space = egocentric_space(self.radius, cfg.max_battery, cfg.max_steps,
                                         cfg.battery_cap, self.time_scalar, self.time_levels,
                                         cfg.deadline_max)
            spec = self._config().get_rl_module_spec(
                spaces={"default_policy": (obs_space, gym.spaces.Discrete(4))})
            self._module = spec.build()
        return self._module

    def learn(self, budget: int, progress: bool = False) -> pd.DataFrame:
        import ray
        import torch
        from ray.tune.registry import register_env

        check_int("budget", budget, 1)
        if getattr(self, "trained_steps_", 0):
            raise ValueError(f"agent {self.name!r} trains once: RLlib rebuilds its algorithm "
                             f"for each learn; make a fresh agent with the whole budget")
        torch.set_num_threads(1)
        logging.getLogger("ray").setLevel(logging.ERROR)
        if not ray.is_initialized():
            ray.init(num_cpus=1, include_dashboard=False, log_to_driver=False,
                     configure_logging=False,
                     address=os.environ.get("DZRULES_RAY_ADDRESS") or "local")
        register_env(ENV_NAME, _env_creator)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            algo = self._config().build_algo()
        self._after_build(algo)
        buffer = getattr(algo, "local_replay_buffer", None)
        if buffer is not None and hasattr(buffer, "rng"):
            # RLlib's episode buffers draw from np.random.default_rng(seed=None), whatever the
            # config's seed: without this, two DQN trainings of one seed differ.
            buffer.rng = np.random.default_rng(self.seed)
        bar = None
        if progress:
            from tqdm.auto import tqdm

            bar = tqdm(total=budget, desc=self.name, unit="step", leave=False)
        try:
            steps, result = 0, {}
            while steps < budget:
                result = algo.train()
                steps = int(result["num_env_steps_sampled_lifetime"])
                if bar is not None:
                    bar.update(min(steps, budget) - bar.n)
            rows = _episode_rows(algo.env_runner.env)
            learnt = algo.learner_group.get_state(components="learner/rl_module")
            own = self.module.state_dict()  # the learner's also holds DQN's target networks
            self.module.load_state_dict({k: torch.as_tensor(v) for k, v in learnt[
                "learner"]["rl_module"]["default_policy"].items() if k in own})
        finally:
            if bar is not None:
                bar.close()
            algo.stop()
        self.trained_steps_ = getattr(self, "trained_steps_", 0) + steps
        # What the learner trained on, in samples: against trained_steps_, the replay ratio
        # RLlib ran (DQN), which its runner's sampling can make differ from the one asked for.
        self.replayed_samples_ = int(result.get("learners", {}).get("__all_modules__", {}).get(
            "num_env_steps_trained_lifetime", 0))
        return world_returns(pd.DataFrame(rows, columns=list(CURVE_COLUMNS)), self.env_config,
                             self.rescue_reward)

    def observations(self, states: StateBatch) -> np.ndarray:
        cfg = self.env_config
        return egocentric_states(states, self.radius, cfg.max_battery, cfg.max_steps,
                                 self.time_scalar, self.time_levels, cfg.deadline_max)

    def action_values(self, states: StateBatch) -> np.ndarray:
        import torch

        if len(states) == 0:
            return np.zeros((0, 4))
        with torch.no_grad():
            return self._values(torch.as_tensor(self.observations(states))).double().numpy()

    def _values(self, obs):
        raise NotImplementedError

    def _after_build(self, algo) -> None:
        """Settings RLlib's config cannot express, applied to the built learner."""

    def save_state(self, folder: Path) -> None:
        import torch

        with atomic_path(folder / WEIGHTS_FILE) as tmp:
            torch.save(self.module.state_dict(), tmp)

    def load_state(self, folder: Path) -> None:
        path = folder / WEIGHTS_FILE
        state = read_weights(path, "module")
        try:
            self.module.load_state_dict(state)
        except RuntimeError as exc:
            raise AgentFileError(f"{path}: weights do not fit the module that agent.json "
                                 f"describes ({str(exc).splitlines()[0]})") from exc


@declared
class RLlibPPOAgent(RLlibAgent):
    """RLlib's PPO; action values are the policy's logits. ``n_steps`` is the rollout per
    world (``n_envs * n_steps`` steps a training iteration, RLlib's ``train_batch_size``)."""

    name = "rllib-ppo"
    constraints = {**RLlibAgent.constraints, "n_steps": Int(2), "batch_size": Int(2),
                   "n_epochs": Int(1), "gae_lambda": Real(0.0, 1.0), "ent_coef": Real(0.0),
                   "clip_epsilon": Real(0.0, open_low=True), "vf_coef": Real(0.0),
                   "kl_coef": Real(0.0), "vf_clip": Real(0.0, open_low=True),
                   "vf_share_layers": BOOL, "orthogonal_init": BOOL,
                   "adam_eps": Real(0.0, open_low=True)}
    learning_rate: float = 5e-5
    n_steps: int = 250  # 16 worlds x 250 = RLlib's train_batch_size of 4,000
    batch_size: int = 128
    n_epochs: int = 30
    gae_lambda: float = 1.0
    ent_coef: float = 0.0
    clip_epsilon: float = 0.3
    vf_coef: float = 1.0
    kl_coef: float = 0.2
    vf_clip: float = 10.0
    # RLlib's default: the value head sits on the policy's hidden layers (SB3: two networks).
    vf_share_layers: bool = True
    # SB3's initialisation (orthogonal: gain sqrt 2 for hidden layers, 0.01 for the policy's
    # logits, 1 for the value; zero biases) and Adam epsilon, neither of which RLlib's config
    # can set (its PPO heads take no initialiser): applied to the built learner's module and
    # optimiser (``_after_build``), then synced to the env runner. False / 1e-8: RLlib's own.
    orthogonal_init: bool = False
    adam_eps: float = 1e-8
    net_arch: tuple[int, ...] = (256, 256)
    n_envs: int = 16

    def _model_config(self) -> dict:
        return {"vf_share_layers": self.vf_share_layers}

    def _algorithm_config(self):
        from ray.rllib.algorithms.ppo import PPOConfig

        return PPOConfig().training(
            lr=self.learning_rate, gamma=self.gamma, lambda_=self.gae_lambda,
            train_batch_size_per_learner=self.n_envs * self.n_steps,
            minibatch_size=self.batch_size, num_epochs=self.n_epochs,
            entropy_coeff=self.ent_coef, clip_param=self.clip_epsilon,
            vf_loss_coeff=self.vf_coef, kl_coeff=self.kl_coef, use_kl_loss=self.kl_coef > 0,
            vf_clip_param=self.vf_clip).env_runners(rollout_fragment_length=self.n_steps)

    def _values(self, obs):
        return self.module.forward_inference({"obs": obs})["action_dist_inputs"]

    def _after_build(self, algo) -> None:
        import torch

        learner = algo.learner_group._learner  # num_learners=0: the one local learner
        if self.orthogonal_init:
            module = learner.module["default_policy"]
            with torch.no_grad():
                for name, layer in module.named_modules():
                    if isinstance(layer, torch.nn.Linear):
                        gain = (0.01 if name.startswith("pi.") else
                                1.0 if name.startswith("vf.") else 2 ** 0.5)
                        torch.nn.init.orthogonal_(layer.weight, gain=gain)
                        torch.nn.init.zeros_(layer.bias)
            algo.env_runner_group.sync_weights(from_worker_or_learner_group=algo.learner_group,
                                               inference_only=True)
        for _, optimizer in learner.get_optimizers_for_module("default_policy"):
            for group in optimizer.param_groups:
                group["eps"] = self.adam_eps

    def sample_actions(self, states, rng):
        return sample_from_logits(self.action_values(states), rng)


@declared
class RLlibDQNAgent(RLlibAgent):
    """RLlib's DQN. ``replay_ratio`` is RLlib's ``training_intensity`` (replayed samples per
    sampled step; 0: RLlib's native ratio, one batch per iteration); ``learning_starts`` and
    ``target_update_interval`` in environment steps; epsilon falls linearly from 1 to
    ``exploration_final_eps`` over ``exploration_fraction`` of the budget (RLlib's default
    schedule: over its first 10,000 steps). ``train_freq``: the vector steps each sample of
    the env runner takes before the learner's updates (RLlib's ``rollout_fragment_length``;
    0: RLlib's ``"auto"``, which is one for DQN). RLlib's runner counts only steps that are not
    resets, so under next-step autoreset a one-step sample runs a second vector step whenever
    a world has just finished an episode: on the thesis world, where episodes are short, it
    sampled 48.7 steps per 32-world sample, and ``replay_ratio`` 8 trained 5.25 samples per
    step, not 8 (docs/agents.md). Longer fragments dilute that overshoot."""

    name = "rllib-dqn"
    constraints = {**RLlibAgent.constraints, "buffer_size": Int(1), "learning_starts": Int(0),
                   "batch_size": Int(1), "target_update_interval": Int(1),
                   "replay_ratio": Real(0.0), "exploration_fraction": Real(0.0, 1.0),
                   "exploration_final_eps": Real(0.0, 1.0), "double_dqn": BOOL,
                   "dueling": BOOL, "prioritized": BOOL, "exploration_steps": Int(1),
                   "train_freq": Int(0)}
    learning_rate: float = 5e-4
    buffer_size: int = 50_000
    learning_starts: int = 1_000
    batch_size: int = 32
    target_update_interval: int = 500
    replay_ratio: float = 0.0
    exploration_fraction: float = 0.0  # 0: RLlib's schedule over exploration_steps
    exploration_steps: int = 10_000
    exploration_final_eps: float = 0.05
    double_dqn: bool = True
    dueling: bool = True
    prioritized: bool = True
    train_freq: int = 0
    activation: str = "relu"
    n_envs: int = 32

    def learn(self, budget: int, progress: bool = False) -> pd.DataFrame:
        check_int("budget", budget, 1)
        self._budget = budget  # the schedule is stretched over it (exploration_fraction)
        return super().learn(budget, progress)

    def _algorithm_config(self):
        from ray.rllib.algorithms.dqn import DQNConfig

        span = self.exploration_steps
        if self.exploration_fraction:
            span = int(self.exploration_fraction * getattr(self, "_budget", 0))
        buffer = {"type": "PrioritizedEpisodeReplayBuffer" if self.prioritized
                  else "EpisodeReplayBuffer", "capacity": self.buffer_size}
        if self.prioritized:
            buffer.update(alpha=0.6, beta=0.4)
        return DQNConfig().training(
            lr=self.learning_rate, gamma=self.gamma, train_batch_size_per_learner=self.batch_size,
            replay_buffer_config=buffer,
            num_steps_sampled_before_learning_starts=self.learning_starts,
            target_network_update_freq=self.target_update_interval,
            training_intensity=self.replay_ratio or None, double_q=self.double_dqn,
            dueling=self.dueling,
            epsilon=[(0, 1.0), (max(span, 1), self.exploration_final_eps)]).env_runners(
                rollout_fragment_length=self.train_freq or "auto")

    def _values(self, obs):
        return self.module.compute_q_values({"obs": obs})["qf_preds"]
