"""The one interface every agent offers, and the registry that names them.

Modelled on Stable-Baselines3 (``learn``, ``predict``, ``save``/``load``) and scikit-learn (the
constructor only stores parameters; learnt state ends in ``_``)::

    agent = make_agent("qtable", EnvConfig(), seed=0, alpha=0.1)
    agent.get_params(); agent.set_params(alpha=0.2); repr(agent)  # declared parameters
    curve = agent.learn(10_000)          # budget in agent.budget_unit ("episodes" or "steps")
    actions = agent.predict(states)      # states: dzenv.batch.StateBatch -> int64[N]
    q = agent.action_values(states)      # float64[N, 4]
    agent.save(folder); agent = load_agent(folder)
"""

from __future__ import annotations

import json
from abc import ABC, abstractmethod
from dataclasses import field
from pathlib import Path
from typing import ClassVar

import numpy as np
import pandas as pd

from dzenv.batch import StateBatch
from dzenv.config import EnvConfig
from dzenv.plumbing.files import atomic_path
from dzenv.plumbing.params import Declared, Real, check_int, declared
from dzenv.plumbing.plugins import UnknownPluginError, load_plugin, plugin_names

CURVE_COLUMNS = ("episode", "return", "rescued", "steps", "battery_out")
AGENT_FORMAT = "dzrules-agent"
AGENT_FORMAT_VERSION = 1


class AgentFileError(ValueError):
    """A saved agent that is not ours, is damaged, or does not match its configuration."""


class UnknownAgentError(UnknownPluginError):
    pass


class AgentNotInstalledError(ValueError):
    """An agent whose library is missing (an optional extra); the message says how to install
    it. Raised when such an agent is built, before any work."""


@declared
class Agent(Declared, ABC):
    """Base class: subclasses set ``name`` and ``budget_unit`` and declare their parameters as
    keyword-only fields with a ``constraints`` table (``dzenv.plumbing.params``, under
    ``@declared``).
    ``env_config`` and ``seed`` are the agent's context, positional, not parameters."""

    name: ClassVar[str]
    budget_unit: ClassVar[str] = "episodes"
    #: ``predict`` is the argmax of ``action_values``, so whoever holds the values already (an
    #: extractor labelling millions of table states) need not ask again. Set automatically to
    #: False for a subclass that overrides ``predict``.
    predict_is_argmax: ClassVar[bool] = True
    #: Fresh values on every call (``random``'s noise): two calls on the same states differ,
    #: so ``check_agent`` compares ``predict`` with the argmax of another call only if False.
    stochastic_values: ClassVar[bool] = False
    #: Modules the agent needs beyond the project's dependencies, and the command that
    #: installs them (an optional extra): ``--list`` shows a missing one as not installed.
    requires: ClassVar[tuple[str, ...]] = ()
    install: ClassVar[str] = ""

    env_config: EnvConfig = field(kw_only=False)
    seed: int = field(default=0, kw_only=False)

    def __init_subclass__(cls, **kwargs):
        super().__init_subclass__(**kwargs)
        if "predict" in cls.__dict__ and "predict_is_argmax" not in cls.__dict__:
            cls.predict_is_argmax = False

    @classmethod
    def missing(cls) -> list[str]:
        """The modules of ``requires`` that cannot be imported here."""
        import importlib.util

        def found(module: str) -> bool:
            try:
                return importlib.util.find_spec(module) is not None
            except ModuleNotFoundError:  # a parent package is missing
                return False
        return [m for m in cls.requires if not found(m)]

    def _validate(self) -> None:
        missing = self.missing()
        if missing:
            raise AgentNotInstalledError(
                f"agent {self.name!r} is not installed (missing {', '.join(missing)}); "
                f"install with: {self.install or 'its library'}")
        if not isinstance(self.env_config, EnvConfig):
            raise ValueError(f"env_config must be a dzenv.EnvConfig, got "
                             f"{type(self.env_config).__name__}")
        check_int("seed", self.seed, 0)
        self.seed = int(self.seed)
        super()._validate()

    @abstractmethod
    def learn(self, budget: int, progress: bool = False) -> pd.DataFrame:
        """Train; return the learning curve, one row per episode with ``CURVE_COLUMNS``."""

    @abstractmethod
    def action_values(self, states: StateBatch) -> np.ndarray:
        """``float64[N, 4]`` action values (for agents without any: a documented stand-in)."""

    def predict(self, states: StateBatch) -> np.ndarray:
        """Greedy actions, ties to the lowest action index (as ``np.argmax``)."""
        return np.argmax(self.action_values(states), axis=1).astype(np.int64)

    def sample_actions(self, states: StateBatch, rng: np.random.Generator,
                       epsilon: float = 0.05) -> np.ndarray:
        """The exploring policy reported beside the greedy one: epsilon-greedy here (tabular and
        value-based agents); a stochastic policy samples itself (PPO overrides this). Greedy
        play on a partial view can loop forever where a little noise moves on."""
        actions = np.asarray(self.predict(states), dtype=np.int64).copy()
        explore = rng.random(len(actions)) < epsilon
        actions[explore] = rng.integers(0, 4, size=int(explore.sum()))
        return actions

    def visited_states(self) -> StateBatch | None:
        """States the agent stored while learning (a Q-table's keys), or None."""
        return None

    def play_greedy(self, budget: int, progress: bool = False) -> pd.DataFrame:
        """``budget`` episodes of greedy play (episode ``i`` on seed ``seed + i``), as
        ``learn``'s curve for agents that plan rather than learn (nearest, planner, oracle)."""
        from dzenv.rollout import run_episodes

        check_int("budget", budget, 0)

        def act(obs: dict, steps: int) -> int:
            return int(self.predict(StateBatch.from_observations([obs], steps=[steps]))[0])
        return run_episodes(self.env_config, act, budget, seed=self.seed, progress=progress,
                            desc=self.name)

    # --- persistence: a folder with agent.json and arrays; never pickle -----------------
    def save(self, folder: str | Path) -> None:
        folder = Path(folder)
        folder.mkdir(parents=True, exist_ok=True)
        meta = {
            "format": AGENT_FORMAT,
            "version": AGENT_FORMAT_VERSION,
            "agent": self.name,
            "seed": self.seed,
            "params": self.get_params(),
            "env": self.env_config.kwargs(),
        }
        self.save_state(folder)
        with atomic_path(folder / "agent.json") as tmp:
            tmp.write_text(json.dumps(meta, indent=2))

    def save_state(self, folder: Path) -> None:  # noqa: B027 (optional hook, no-op default)
        """Write the learnt state (everything ``learn`` set, the attributes ending in ``_``)
        into ``folder`` in a safe format (npz without pickles, torch weights read back with
        ``weights_only=True``). Part of the public contract: an agent that learns overrides
        it and ``load_state``, or a study's rerun, which loads the saved agent, finds it
        untrained (``agents.check_agent`` catches that)."""

    def load_state(self, folder: Path) -> None:  # noqa: B027 (optional hook, no-op default)
        """Read what ``save_state`` wrote into this freshly built agent (same parameters and
        config), raising ``AgentFileError`` on anything missing or odd."""


# A deep agent may train on a rescue reward of its own (``rescue_reward``; None: the world's)
# while the study scores it on the world's. On the battery-bound 8x8 PPO learns to rescue under
# a rescue worth more than any episode's costs (``dzenv.worlds.rescue_first``) and not under
# the world's +50, which the tabular learner needs (docs/results.md).
TRAINING_REWARD_CONSTRAINTS = {"rescue_reward": Real(-1e6, 1e6, none_ok=True)}


def training_config(env_config: EnvConfig, rescue_reward: float | None) -> EnvConfig:
    """The world an agent trains in: ``env_config`` with ``rescue_reward`` where it names one."""
    if rescue_reward is None:
        return env_config
    return env_config.replace(reward_rescue=float(rescue_reward))


def world_returns(curve: pd.DataFrame, env_config: EnvConfig,
                  rescue_reward: float | None) -> pd.DataFrame:
    """A learning curve played under ``training_config`` with its returns restated in the
    world's reward: only the rescue reward differs, so an episode's return moves by its rescues
    times the difference, exactly."""
    if rescue_reward is not None:
        curve["return"] = curve["return"] - curve["rescued"] * (
            float(rescue_reward) - env_config.reward_rescue)
    return curve


def sample_from_logits(logits: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """One action per row drawn from ``softmax(logits)`` with ``rng`` (a PPO policy's
    exploring play, whatever library trained it)."""
    p = np.exp(logits - logits.max(axis=1, keepdims=True))
    cdf = np.cumsum(p / p.sum(axis=1, keepdims=True), axis=1)
    u = rng.random(len(logits))[:, None]
    return np.minimum((u > cdf).sum(axis=1), 3).astype(np.int64)


def read_weights(path: Path, what: str) -> dict:
    """A ``state_dict`` of tensors saved with ``torch.save``, read with ``weights_only=True``
    (nothing a user hands in is unpickled); ``AgentFileError`` names ``path`` and ``what``
    is missing or odd."""
    import pickle
    import warnings
    import zipfile

    import torch

    if not path.exists():
        raise AgentFileError(f"{path.parent}: no {path.name}, the saved {what} is missing")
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
        raise AgentFileError(f"{path}: not a {what} state_dict")
    return state


ENTRY_POINT_GROUP = "dzrules.agents"


def available_agents() -> list[str]:
    """Every agent registered under the entry-point group ``dzrules.agents`` (the built-ins in
    this project's ``pyproject.toml``, plugins in theirs)."""
    return plugin_names(ENTRY_POINT_GROUP)


def agent_class(name: str) -> type[Agent]:
    return load_plugin(ENTRY_POINT_GROUP, name, "agent", Agent, UnknownAgentError)


def make_agent(name: str, env_config: EnvConfig, seed: int = 0, **params) -> Agent:
    cls = agent_class(name)
    cls.check_names(params, "agent")
    return cls(env_config, seed=seed, **params)


def load_agent(folder: str | Path, cls: type[Agent] | None = None) -> Agent:
    """The agent ``Agent.save`` wrote to ``folder``: its registered class (or ``cls``, for one
    not registered, e.g. under ``check_agent``) built from agent.json, then ``load_state``."""
    folder = Path(folder)
    meta_path = folder / "agent.json"
    try:
        meta = json.loads(meta_path.read_text())
    except FileNotFoundError as exc:
        raise AgentFileError(f"{folder}: no agent.json, not a saved dzrules agent") from exc
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise AgentFileError(f"{meta_path}: not valid JSON ({exc})") from exc
    if not isinstance(meta, dict) or meta.get("format") != AGENT_FORMAT:
        raise AgentFileError(f"{meta_path}: not a dzrules agent file")
    if meta.get("version") != AGENT_FORMAT_VERSION:
        raise AgentFileError(f"{meta_path}: format version {meta.get('version')!r} unsupported")
    try:
        if cls is None:
            cls = agent_class(meta["agent"])
        elif meta["agent"] != cls.name:
            raise ValueError(f"it holds agent {meta['agent']!r}, not {cls.name!r}")
        cls.check_names(meta["params"], "agent")
        agent = cls(EnvConfig(**meta["env"]), seed=meta["seed"], **meta["params"])
    except (KeyError, TypeError, ValueError) as exc:
        raise AgentFileError(f"{meta_path}: damaged ({exc})") from exc
    agent.load_state(folder)
    return agent
