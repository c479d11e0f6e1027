"""Checkpoints of a Stable-Baselines3 agent's training, so that an interrupted run resumes
where it stopped instead of from step 0.

A checkpoint is a folder of three files, written into a staging folder and renamed into place,
so a reader sees the last whole checkpoint or none:

- ``policy.pt``: the policy's ``state_dict`` (both networks of DQN: online and target);
- ``optimizer.pt``: the optimiser's ``state_dict`` (Adam's moments and step counts);
- ``progress.json``: the agent's name and parameters, the steps taken, the learning-curve rows
  so far and SB3's counters (updates, calls).

Both ``.pt`` files are loaded with ``torch.load(..., weights_only=True)``: tensors and plain
containers only, nothing that runs code. What a checkpoint leaves out, and so what a resumed
run does not continue bit for bit: the worlds in flight (each starts a fresh episode), the
random streams, PPO's half-collected rollout and DQN's replay buffer (which holds 200,000
transitions, hundreds of MB on the 8x8). A resumed DQN first refills ``learning_starts``
transitions with its current policy before it trains again; its exploration schedule goes on
from the steps taken.
"""

from __future__ import annotations

import json
import os
import pickle
import shutil
import uuid
import warnings
import zipfile
from pathlib import Path

import torch
from stable_baselines3.common.callbacks import BaseCallback

from agents.base import AgentFileError

CHECKPOINT_FORMAT = "dzrules-sb3-checkpoint"


def save_checkpoint(agent, folder: Path) -> None:
    """Write the agent's training state to ``folder`` (replacing what is there, atomically)."""
    folder = Path(folder)
    folder.parent.mkdir(parents=True, exist_ok=True)
    model = agent.model
    tmp = folder.with_name(f".{folder.name}.{os.getpid()}.{uuid.uuid4().hex[:8]}.tmp")
    tmp.mkdir()
    try:
        torch.save(model.policy.state_dict(), tmp / "policy.pt")
        torch.save(model.policy.optimizer.state_dict(), tmp / "optimizer.pt")
        progress = {"format": CHECKPOINT_FORMAT, "agent": agent.name,
                    "params": agent.get_params(), "seed": agent.seed,
                    "env": agent.env_config.kwargs(), "num_timesteps": int(model.num_timesteps),
                    "n_updates": int(getattr(model, "_n_updates", 0)),
                    "n_calls": int(getattr(model, "_n_calls", 0)),
                    "rows": [list(r) for r in agent._train_env.rows]}
        (tmp / "progress.json").write_text(json.dumps(progress))
        old = None
        if folder.exists():
            old = folder.with_name(f".{folder.name}.{uuid.uuid4().hex[:8]}.old")
            folder.rename(old)
        tmp.rename(folder)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)


def _load_tensors(path: Path):
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)
            return torch.load(path, map_location="cpu", weights_only=True)
    except (pickle.UnpicklingError, RuntimeError, EOFError, OSError, ValueError,
            zipfile.BadZipFile, AttributeError) as exc:
        raise AgentFileError(f"{path}: damaged or not a checkpoint file ({exc})") from exc


def load_checkpoint(agent, folder: Path) -> int:
    """Restore ``agent`` (fresh, with the same name, parameters, seed and world) from
    ``folder``; returns the steps it had taken. Raises ``AgentFileError`` for a checkpoint
    of another agent or settings, or a damaged one."""
    folder = Path(folder)
    try:
        progress = json.loads((folder / "progress.json").read_text())
    except (OSError, ValueError) as exc:
        raise AgentFileError(f"{folder}: no readable progress.json ({exc})") from exc
    mine = {"format": CHECKPOINT_FORMAT, "agent": agent.name,
            "params": json.loads(json.dumps(agent.get_params())), "seed": agent.seed,
            "env": json.loads(json.dumps(agent.env_config.kwargs()))}
    theirs = {k: progress.get(k) for k in mine}
    if theirs != mine:
        differ = sorted(k for k in mine if theirs[k] != mine[k])
        raise AgentFileError(f"{folder}: a checkpoint of other settings ({', '.join(differ)} "
                             "differ)")
    model = agent.model
    try:
        model.policy.load_state_dict(_load_tensors(folder / "policy.pt"))
        model.policy.optimizer.load_state_dict(_load_tensors(folder / "optimizer.pt"))
    except (RuntimeError, ValueError, KeyError) as exc:
        raise AgentFileError(f"{folder}: the checkpoint does not fit this network "
                             f"({str(exc).splitlines()[0]})") from exc
    steps = int(progress["num_timesteps"])
    model.num_timesteps = steps
    if hasattr(model, "_n_updates"):
        model._n_updates = int(progress["n_updates"])
    if hasattr(model, "_n_calls"):
        model._n_calls = int(progress["n_calls"])
    if hasattr(model, "learning_starts"):
        # The replay buffer is not kept: fill it again before training on it.
        model.learning_starts = steps + int(agent.learning_starts)
    agent._train_env.rows[:] = [tuple(r) for r in progress["rows"]]
    return steps


class CheckpointEvery(BaseCallback):
    """Saves a checkpoint every ``every`` environment steps (counted over all worlds)."""

    def __init__(self, agent, folder: Path, every: int):
        super().__init__()
        self.agent, self.folder, self.every = agent, Path(folder), int(every)
        self.next_at = None

    def _on_training_start(self) -> None:
        self.next_at = self.model.num_timesteps + self.every

    def _on_step(self) -> bool:
        if self.model.num_timesteps >= self.next_at:
            save_checkpoint(self.agent, self.folder)
            self.next_at = self.model.num_timesteps + self.every
        return True
