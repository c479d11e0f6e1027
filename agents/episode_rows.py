"""The learning curve of a training on ``dzenv.vector.DisasterZoneVectorEnv`` for libraries
that step it as a Gymnasium ``VectorEnv`` (TorchRL, RLlib); SB3's face records its own
(``agents.sb3.TrainingVecEnv``)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np


class EpisodeRows(gym.vector.VectorWrapper):
    """Records the learning-curve row of every finished episode from the vector env's
    ``infos["episode"]`` (the environment's own rewards) and scales the rewards the learner
    sees by ``reward_scale``."""

    def __init__(self, env, reward_scale: float):
        super().__init__(env)
        self.reward_scale = float(reward_scale)
        self.rows: list[tuple] = []

    @property
    def autoreset_mode(self):  # TorchRL's GymWrapper reads it off the env it wraps
        return self.env.autoreset_mode

    def step(self, actions):
        obs, rewards, terminated, truncated, infos = self.env.step(actions)
        ep = infos.get("episode")
        if ep is not None:
            for i in np.flatnonzero(infos["_episode"]):
                self.rows.append((len(self.rows), float(ep["r"][i]), int(ep["rescued"][i]),
                                  int(ep["l"][i]), bool(ep["battery_out"][i])))
        return obs, rewards * self.reward_scale, terminated, truncated, infos
