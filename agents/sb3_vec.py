"""Stable-Baselines3's ``VecEnv`` face of ``dzenv.vector.DisasterZoneVectorEnv``.

SB3 resets finished worlds in the same step and expects a list of per-world info dicts: the
last observation in ``infos[i]["terminal_observation"]``, ``infos[i]["TimeLimit.truncated"]``
for a time limit, and Monitor's ``infos[i]["episode"]``. This adapter runs the Gymnasium vector
env in its ``"same-step"`` mode and turns its dict of arrays into that list. It lives on the
agents' side so that the environment package imports no RL library.
"""

from __future__ import annotations

import numpy as np
from stable_baselines3.common.vec_env import VecEnv

from dzenv.config import EnvConfig
from dzenv.episode import EP_LEFT
from dzenv.vector import DisasterZoneVectorEnv

_EPISODE_KEYS = ("r", "l", "t", "rescued", "survivors", "battery_out")
_EPISODE_TYPES = (float, int, float, int, int, bool)


class DisasterZoneVecEnv(VecEnv):
    """``n_envs`` compiled worlds of ``config`` on the egocentric view, for SB3 (arguments as
    ``DisasterZoneVectorEnv``; ``infos="full"`` adds the ordinary environment's per-step info
    to every world's dict)."""

    def __init__(self, config: EnvConfig, n_envs: int, radius: int = 3,
                 time_scalar: bool = False, time_levels: int = 0, infos: str = "episode"):
        self.vector = DisasterZoneVectorEnv(config, n_envs, radius=radius,
                                            time_scalar=time_scalar, time_levels=time_levels,
                                            infos=infos, autoreset_mode="same-step")
        self.config, self.radius = config, self.vector.radius
        self.time_scalar, self.time_levels = self.vector.time_scalar, self.vector.time_levels
        self.full_infos = self.vector.full_infos
        self.render_mode = None
        super().__init__(n_envs, self.vector.single_observation_space,
                         self.vector.single_action_space)
        self._actions = None
        self._started = False

    def reset(self):
        seeds = list(self._seeds)
        obs, infos = self.vector.reset(seed=seeds if any(s is not None for s in seeds)
                                       else None)
        self._reset_seeds()
        self._reset_options()
        self._started = True
        self.reset_infos = self._per_world(infos, np.zeros(self.num_envs, bool))
        return obs

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = actions

    def step_wait(self):
        if not self._started:
            raise RuntimeError("call reset() before step()")
        vec = self.vector
        if self.full_infos:
            return self._step_full()
        n_done = vec.step_arrays(self._actions)
        dones = vec.done_buf.copy()
        infos = [{} for _ in range(self.num_envs)]
        if n_done:
            ret, counts = vec.episode_buf
            term, final, after, t = vec.terminated_buf, vec.final_obs_buf, vec.after_buf, \
                vec.elapsed()
            for i in np.flatnonzero(dones):
                infos[i] = {
                    "survivors_left": int(after[i, EP_LEFT]),
                    "TimeLimit.truncated": not bool(term[i]),
                    "terminal_observation": final[i].copy(),
                    "episode": {"r": float(ret[i]), "l": int(counts[i, 0]), "t": t,
                                "rescued": int(counts[i, 1]), "survivors": int(counts[i, 2]),
                                "battery_out": bool(counts[i, 3])}}
        return vec.obs_buf.copy(), vec.rewards_buf.astype(np.float32), dones, infos

    def _step_full(self):
        """With ``infos="full"``: every world's dict from the Gymnasium infos."""
        obs, rewards, term, trunc, infos = self.vector.step(self._actions)
        dones = term | trunc
        out = self._per_world(infos.get("final_info", {}), dones, fallback=infos)
        for i in np.flatnonzero(dones):
            info = out[i]
            info["TimeLimit.truncated"] = bool(trunc[i] and not term[i])
            info["terminal_observation"] = infos["final_obs"][i]
            ep = infos["episode"]
            info["episode"] = {k: t(ep[k][i]) for k, t in zip(_EPISODE_KEYS, _EPISODE_TYPES,
                                                             strict=True)}
            self.reset_infos[i] = self._one(infos, i)
        for i in np.flatnonzero(~dones):
            out[i]["TimeLimit.truncated"] = False
        return obs, rewards.astype(np.float32), dones, out

    def _one(self, infos: dict, i: int) -> dict:
        out = {}
        for key, value in infos.items():
            if key.startswith("_") or isinstance(value, dict) or key == "final_obs":
                continue
            mask = infos.get("_" + key)
            if mask is None or mask[i]:
                v = value[i]
                out[key] = tuple(int(x) for x in v) if key == "agent_pos" else v.item()
        return out

    def _per_world(self, infos: dict, use: np.ndarray, fallback: dict | None = None) -> list:
        """One dict per world: from ``infos`` where ``use``, else from ``fallback`` (full
        infos only; lean ones leave the other worlds' dicts empty)."""
        out = []
        for i in range(self.num_envs):
            if use[i]:
                out.append(self._one(infos, i))
            elif fallback is not None and self.full_infos:
                out.append(self._one(fallback, i))
            elif fallback is None and self.full_infos:
                out.append(self._one(infos, i))
            else:
                out.append({})
        return out

    def close(self) -> None:
        self.vector.close()

    def _indices(self, indices) -> list[int]:
        if indices is None:
            return list(range(self.num_envs))
        if isinstance(indices, int):
            return [indices]
        return list(indices)

    def get_attr(self, attr_name, indices=None):
        # Every world shares the one configuration; the attributes are the vector env's own.
        if attr_name in ("render_mode", "config", "radius", "time_scalar", "time_levels"):
            return [getattr(self, attr_name)] * len(self._indices(indices))
        raise AttributeError(f"DisasterZoneVecEnv worlds have no attribute {attr_name!r}")

    def set_attr(self, attr_name, value, indices=None) -> None:
        raise AttributeError(f"DisasterZoneVecEnv worlds cannot set {attr_name!r}: they are "
                             f"arrays, not objects")

    def env_method(self, method_name, *method_args, indices=None, **method_kwargs):
        raise AttributeError(f"DisasterZoneVecEnv worlds have no method {method_name!r}")

    def env_is_wrapped(self, wrapper_class, indices=None):
        return [False] * len(self._indices(indices))

    def get_images(self):
        raise NotImplementedError("DisasterZoneVecEnv does not render")
