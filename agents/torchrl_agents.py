"""TorchRL learners, ``torchrl-ppo`` and ``torchrl-dqn``, on the same egocentric view and the
same compiled vector env as the Stable-Baselines3 agents (``agents.sb3``).

TorchRL is a library of parts, not of ready algorithms, so each agent is a short CleanRL-style
loop over TorchRL's own parts: ``GymWrapper`` around ``dzenv.vector.DisasterZoneVectorEnv``
(its ``"same-step"`` autoreset, which TorchRL's ``Collector`` needs), the ``Collector``,
``MLP`` networks, ``ProbabilisticActor``/``ValueOperator`` or ``QValueActor`` with
``EGreedyModule``, ``GAE`` + ``ClipPPOLoss`` or ``DQNLoss`` + ``HardUpdate``, and a
``ReplayBuffer`` on ``LazyTensorStorage``. The loop is TorchRL's PPO and DQN tutorials'.

Defaults: where TorchRL has a default (the losses' types and coefficients, advantage
normalisation, the MLP's activation and initialisation, Adam's epsilon, no gradient clipping)
the agent keeps TorchRL's; where TorchRL leaves the choice to its user (learning rate,
rollout length, batch, epochs, discount, network sizes, worlds, exploration schedule) the
agent takes the project's SB3 agent's. The ``--set`` keys that match SB3's remaining defaults
are the presets ``*-matched`` (``benchmarks/presets.toml``) and ``SB3_MATCHED`` below.

Budget unit: environment steps. Action values: PPO's logits, DQN's Q-values, as for SB3.
Saved as the networks' ``state_dict`` (``torch.save``), read back with ``weights_only=True``.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import pandas as pd
import torch
from torch import nn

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
from agents.episode_rows import EpisodeRows
from dzenv.batch import StateBatch
from dzenv.plumbing.files import atomic_path
from dzenv.plumbing.params import Int, IntList, OneOf, Real, check_int, declared
from dzenv.wrappers import EGOCENTRIC_CONSTRAINTS, egocentric_states

WEIGHTS_FILE = "networks.pt"
ACTIVATIONS = {"tanh": nn.Tanh, "relu": nn.ReLU}
BOOL = OneOf(True, False)

#: The settings under which each TorchRL agent trains as the project's SB3 agent does (SB3's
#: defaults that TorchRL's differ from); ``benchmarks/presets.toml``'s ``*-matched`` presets.
SB3_MATCHED = {
    "torchrl-ppo": {"critic_loss": "l2", "critic_coef": 0.5, "normalize_advantage": True,
                    "max_grad_norm": 0.5, "adam_eps": 1e-5, "orthogonal_init": True,
                    "advantage_per_epoch": False},
    "torchrl-dqn": {"loss": "smooth_l1", "max_grad_norm": 10.0, "activation": "relu"},
}


def _quiet_torchrl() -> None:
    # TorchRL logs spec discovery at INFO on every env it wraps; a study's log needs none of it.
    logging.getLogger("torchrl").setLevel(logging.WARNING)


def _mlp(n_in: int, n_out: int, cells: tuple[int, ...], activation: str, orthogonal: bool,
         out_gain: float) -> nn.Module:
    from torchrl.modules import MLP

    net = MLP(in_features=n_in, out_features=n_out, num_cells=list(cells),
              activation_class=ACTIVATIONS[activation])
    if orthogonal:  # SB3's ActorCriticPolicy: gain sqrt(2) hidden, out_gain on the last layer
        linears = [m for m in net.modules() if isinstance(m, nn.Linear)]
        for i, layer in enumerate(linears):
            nn.init.orthogonal_(layer.weight, gain=out_gain if i == len(linears) - 1
                                else np.sqrt(2))
            nn.init.zeros_(layer.bias)
    return net


@declared
class TorchRLAgent(Agent):
    """Shared part: the view, the env, the networks' persistence. A subclass builds its
    networks (``_build``) and trains them (``_train``)."""

    budget_unit = "steps"
    constraints = {"net_arch": IntList(1), "reward_scale": Real(0.0, open_low=True),
                   "n_envs": Int(1, 4096), "activation": OneOf(*ACTIVATIONS),
                   "learning_rate": Real(0.0, open_low=True), "gamma": Real(0.0, 1.0),
                   "adam_eps": Real(0.0, open_low=True), "max_grad_norm": Real(0.0),
                   **EGOCENTRIC_CONSTRAINTS, **TRAINING_REWARD_CONSTRAINTS}
    net_arch: tuple[int, ...] = (128, 128)
    reward_scale: float = 0.1
    rescue_reward: float | None = None  # agents.base.training_config
    n_envs: int = 8
    activation: str = "tanh"  # TorchRL's MLP default
    learning_rate: float = 3e-4
    gamma: float = 0.99
    adam_eps: float = 1e-8  # torch.optim.Adam's default
    max_grad_norm: float = 0.0  # 0: no clipping (TorchRL's loops clip only if asked)
    radius: int = 3
    time_scalar: bool = True
    time_levels: int = 0

    def _validate(self) -> None:
        super()._validate()
        self.net_arch = tuple(int(n) for n in self.net_arch)  # JSON gives lists

    def __post_init__(self):
        super().__post_init__()
        self._nets: dict[str, nn.Module] | None = None

    @property
    def n_inputs(self) -> int:
        from dzenv.wrappers import egocentric_size

        cfg = self.env_config
        return egocentric_size(self.radius, cfg.max_battery, cfg.max_steps, self.time_scalar,
                               self.time_levels, cfg.deadline_max)

    @property
    def nets(self) -> dict[str, nn.Module]:
        if self._nets is None:
            torch.manual_seed(self.seed)
            self._nets = self._build()
        return self._nets

    def _build(self) -> dict[str, nn.Module]:
        raise NotImplementedError

    def _make_env(self):
        from torchrl.envs import GymWrapper

        from dzenv.vector import DisasterZoneVectorEnv

        _quiet_torchrl()
        venv = EpisodeRows(DisasterZoneVectorEnv(
            training_config(self.env_config, self.rescue_reward), self.n_envs,
            radius=self.radius, time_scalar=self.time_scalar, time_levels=self.time_levels,
            autoreset_mode="same-step"), self.reward_scale)
        # GymWrapper plays a probe to learn the info keys and check the specs (reset, a random
        # step, reset, then up to 3 random steps): the worlds are seeded first, so that it plays
        # known layouts and draws a fixed number of actions, and an episode it happens to finish
        # is not a row of the learning curve.
        venv.reset(seed=self.seed)
        env = GymWrapper(venv, device="cpu", categorical_action_encoding=True)
        env.set_seed(self.seed)
        venv.rows.clear()
        return venv, env

    def learn(self, budget: int, progress: bool = False) -> pd.DataFrame:
        """Train for ``budget`` steps (whole collector batches: up to one batch more). A second
        call goes on from the learnt networks with a fresh optimiser, buffer and worlds."""
        check_int("budget", budget, 1)
        torch.set_num_threads(1)
        nets = self.nets  # built (and seeded) before anything draws from torch's generator
        torch.manual_seed(self.seed)
        venv, env = self._make_env()
        bar = None
        if progress:
            from tqdm.auto import tqdm

            bar = tqdm(total=budget, desc=self.name, unit="step", leave=False)
        try:
            self._train(nets, env, budget, bar)
        finally:
            if bar is not None:
                bar.close()
            env.close()
        self.trained_steps_ = getattr(self, "trained_steps_", 0) + budget
        return world_returns(pd.DataFrame(venv.rows, columns=list(CURVE_COLUMNS)),
                             self.env_config, self.rescue_reward)

    def _train(self, nets, env, budget: int, bar) -> None:
        raise NotImplementedError

    def _optimizer(self, params) -> torch.optim.Optimizer:
        return torch.optim.Adam(params, lr=self.learning_rate, eps=self.adam_eps)

    def _step(self, optimizer, loss: torch.Tensor, params) -> None:
        optimizer.zero_grad()
        loss.backward()
        if self.max_grad_norm > 0:
            nn.utils.clip_grad_norm_(params, self.max_grad_norm)
        optimizer.step()

    def observations(self, states: StateBatch) -> np.ndarray:
        """``float32[N, D]``: the states as the networks see them (the egocentric window)."""
        cfg = self.env_config
        return egocentric_states(states, self.radius, cfg.max_battery, cfg.max_steps,
                                 self.time_scalar, self.time_levels, cfg.deadline_max)

    def action_values(self, states: StateBatch) -> np.ndarray:
        if len(states) == 0:
            return np.zeros((0, 4))
        with torch.no_grad():
            return self.nets["values"](torch.as_tensor(self.observations(states))) \
                .double().numpy()

    def save_state(self, folder: Path) -> None:
        state = {f"{name}.{k}": v for name, net in self.nets.items()
                 for k, v in net.state_dict().items()}
        with atomic_path(folder / WEIGHTS_FILE) as tmp:
            torch.save(state, tmp)

    def load_state(self, folder: Path) -> None:
        path = folder / WEIGHTS_FILE
        state = read_weights(path, "networks")
        for name, net in self.nets.items():
            part = {k[len(name) + 1:]: v for k, v in state.items() if k.startswith(name + ".")}
            try:
                net.load_state_dict(part)
            except RuntimeError as exc:
                raise AgentFileError(f"{path}: weights do not fit the {name} network that "
                                     f"agent.json describes ({str(exc).splitlines()[0]})") \
                    from exc


@declared
class TorchRLPPOAgent(TorchRLAgent):
    """PPO from TorchRL's parts: ``ClipPPOLoss`` with ``GAE``; action values are the policy's
    logits. ``advantage_per_epoch`` recomputes the advantages before every epoch, as
    TorchRL's PPO tutorial does (SB3 computes them once per rollout)."""

    name = "torchrl-ppo"
    constraints = {**TorchRLAgent.constraints, "n_steps": Int(2), "batch_size": Int(2),
                   "n_epochs": Int(1), "gae_lambda": Real(0.0, 1.0), "ent_coef": Real(0.0),
                   "clip_epsilon": Real(0.0, open_low=True),
                   "critic_loss": OneOf("smooth_l1", "l2", "l1"),
                   "critic_coef": Real(0.0, open_low=True), "normalize_advantage": BOOL,
                   "orthogonal_init": BOOL, "advantage_per_epoch": BOOL}
    n_steps: int = 128
    batch_size: int = 256
    n_epochs: int = 4
    gae_lambda: float = 0.95
    ent_coef: float = 0.01
    clip_epsilon: float = 0.2
    critic_loss: str = "smooth_l1"
    critic_coef: float = 1.0
    normalize_advantage: bool = False
    orthogonal_init: bool = False
    advantage_per_epoch: bool = True
    net_arch: tuple[int, ...] = (256, 256)
    n_envs: int = 16

    def _build(self):
        n = self.n_inputs
        return {"values": _mlp(n, 4, self.net_arch, self.activation, self.orthogonal_init, 0.01),
                "critic": _mlp(n, 1, self.net_arch, self.activation, self.orthogonal_init, 1.0)}

    def _train(self, nets, env, budget, bar):
        from tensordict.nn import TensorDictModule
        from torchrl.collectors import Collector
        from torchrl.data import LazyTensorStorage, ReplayBuffer
        from torchrl.data.replay_buffers.samplers import SamplerWithoutReplacement
        from torchrl.modules import ProbabilisticActor, ValueOperator
        from torchrl.objectives import ClipPPOLoss
        from torchrl.objectives.value import GAE

        actor = ProbabilisticActor(
            TensorDictModule(nets["values"], in_keys=["observation"], out_keys=["logits"]),
            in_keys=["logits"], spec=env.action_spec_unbatched, return_log_prob=True,
            distribution_class=torch.distributions.Categorical)
        critic = ValueOperator(nets["critic"], in_keys=["observation"])
        advantage = GAE(gamma=self.gamma, lmbda=self.gae_lambda, value_network=critic,
                        average_gae=False)
        loss_module = ClipPPOLoss(actor, critic, clip_epsilon=self.clip_epsilon,
                                  entropy_coeff=self.ent_coef, critic_coeff=self.critic_coef,
                                  loss_critic_type=self.critic_loss,
                                  normalize_advantage=self.normalize_advantage)
        params = list(loss_module.parameters())
        optimizer = self._optimizer(params)
        frames = self.n_envs * self.n_steps
        collector = Collector(env, actor, frames_per_batch=frames,
                              auto_register_policy_transforms=False,
                              total_frames=-(-budget // frames) * frames)
        buffer = ReplayBuffer(storage=LazyTensorStorage(frames),
                              sampler=SamplerWithoutReplacement(), batch_size=self.batch_size)
        try:
            for data in collector:
                if not self.advantage_per_epoch:
                    with torch.no_grad():
                        advantage(data)
                for _ in range(self.n_epochs):
                    if self.advantage_per_epoch:
                        with torch.no_grad():
                            advantage(data)
                    buffer.extend(data.reshape(-1))
                    for _ in range(max(frames // self.batch_size, 1)):
                        out = loss_module(buffer.sample())
                        self._step(optimizer, out["loss_objective"] + out["loss_critic"]
                                   + out["loss_entropy"], params)
                collector.update_policy_weights_()
                if bar is not None:
                    bar.update(min(data.numel(), budget - bar.n))
        finally:
            collector.shutdown()

    def sample_actions(self, states, rng):
        return sample_from_logits(self.action_values(states), rng)


@declared
class TorchRLDQNAgent(TorchRLAgent):
    """DQN from TorchRL's parts: ``QValueActor`` with an annealed ``EGreedyModule``,
    ``DQNLoss`` with its delayed (target) network, ``HardUpdate``. ``train_freq`` is in vector
    steps (``n_envs`` transitions each), ``target_update_interval`` and ``learning_starts`` in
    environment steps, as for SB3's DQN."""

    name = "torchrl-dqn"
    constraints = {**TorchRLAgent.constraints, "buffer_size": Int(1), "learning_starts": Int(0),
                   "batch_size": Int(1), "train_freq": Int(1), "gradient_steps": Int(1),
                   "target_update_interval": Int(1), "exploration_fraction": Real(0.0, 1.0),
                   "exploration_final_eps": Real(0.0, 1.0),
                   "loss": OneOf("l2", "smooth_l1", "l1"), "double_dqn": BOOL}
    learning_rate: float = 5e-4
    buffer_size: int = 200_000
    learning_starts: int = 10_000
    batch_size: int = 256
    train_freq: int = 1
    gradient_steps: int = 1
    target_update_interval: int = 8_000
    exploration_fraction: float = 0.2
    exploration_final_eps: float = 0.05
    loss: str = "l2"  # DQNLoss's default (SB3's DQN: smooth_l1)
    double_dqn: bool = False
    n_envs: int = 32

    def _build(self):
        return {"values": _mlp(self.n_inputs, 4, self.net_arch, self.activation, False, 1.0)}

    def _train(self, nets, env, budget, bar):
        from tensordict.nn import TensorDictSequential
        from torchrl.collectors import Collector
        from torchrl.data import LazyTensorStorage, ReplayBuffer
        from torchrl.modules import EGreedyModule, QValueActor
        from torchrl.objectives import DQNLoss, HardUpdate

        actor = QValueActor(nets["values"], in_keys=["observation"], spec=env.action_spec_unbatched)
        frames = self.n_envs * self.train_freq
        total = -(-budget // frames) * frames
        greedy = EGreedyModule(env.action_spec_unbatched, eps_init=1.0,
                               eps_end=self.exploration_final_eps,
                               annealing_num_steps=max(int(self.exploration_fraction * total),
                                                       1))
        policy = TensorDictSequential(actor, greedy)
        loss_module = DQNLoss(actor, loss_function=self.loss, delay_value=True,
                              double_dqn=self.double_dqn, action_space=env.action_spec_unbatched)
        loss_module.make_value_estimator(gamma=self.gamma)
        # HardUpdate counts its step() calls: one per gradient step.
        updates = max(self.target_update_interval * self.gradient_steps // frames, 1)
        target = HardUpdate(loss_module, value_network_update_interval=updates)
        params = list(loss_module.parameters())
        optimizer = self._optimizer(params)
        buffer = ReplayBuffer(storage=LazyTensorStorage(self.buffer_size),
                              batch_size=self.batch_size)
        # Random play until learning starts, in whole batches (as SB3's learning_starts).
        collector = Collector(env, policy, frames_per_batch=frames, total_frames=total,
                              init_random_frames=-(-self.learning_starts // frames) * frames,
                              auto_register_policy_transforms=False)
        seen = 0
        try:
            for data in collector:
                buffer.extend(data.reshape(-1))
                seen += data.numel()
                greedy.step(data.numel())
                if seen >= self.learning_starts:
                    for _ in range(self.gradient_steps):
                        out = loss_module(buffer.sample())
                        self._step(optimizer, out["loss"], params)
                        target.step()
                collector.update_policy_weights_()
                if bar is not None:
                    bar.update(min(data.numel(), budget - bar.n))
        finally:
            collector.shutdown()
