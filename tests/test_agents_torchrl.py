"""TorchRL's PPO and DQN agents beyond the agent contract (tests/test_agent_contract.py):
learning, safe loading, the matched preset."""

from __future__ import annotations

import pickle

import numpy as np
import pytest

from agents import AgentFileError, load_agent, make_agent
from agents.contract import CHECK_WORLD
from agents.rllib_agents import SB3_MATCHED as RLLIB_MATCHED
from agents.torchrl_agents import SB3_MATCHED
from benchmarks.config import get_preset

# DQN learns from its 200th step here, so a few thousand steps train it.
SMALL = {"torchrl-ppo": {"n_steps": 16, "n_envs": 4, "batch_size": 32},
         "torchrl-dqn": {"learning_starts": 200, "n_envs": 4, "target_update_interval": 200}}


@pytest.mark.parametrize("name", sorted(SMALL))
def test_learning_moves_the_networks_and_the_curve_has_every_episode(name):
    a = make_agent(name, CHECK_WORLD, seed=3, **SMALL[name])
    from agents.contract import _states

    states = _states(CHECK_WORLD)
    before = a.action_values(states)
    curve = a.learn(3_000)
    assert not np.allclose(a.action_values(states), before)
    # Every finished episode is a row; 3,000 steps of episodes of at most 30 steps.
    assert len(curve) >= 3_000 // CHECK_WORLD.max_steps
    assert curve["steps"].between(1, CHECK_WORLD.max_steps).all()


def test_other_seed_learns_otherwise():
    states = None
    values = []
    for seed in (0, 1):
        a = make_agent("torchrl-ppo", CHECK_WORLD, seed=seed, **SMALL["torchrl-ppo"])
        a.learn(1_000)
        if states is None:
            from agents.contract import _states

            states = _states(CHECK_WORLD)
        values.append(a.action_values(states))
    assert not np.allclose(values[0], values[1])


def test_a_pickle_in_place_of_the_weights_is_refused(tmp_path):
    a = make_agent("torchrl-dqn", CHECK_WORLD, seed=0, **SMALL["torchrl-dqn"])
    a.save(tmp_path / "agent")
    (tmp_path / "agent" / "networks.pt").write_bytes(pickle.dumps({"x": object()}))
    with pytest.raises(AgentFileError, match="networks.pt"):
        load_agent(tmp_path / "agent")


def test_weights_of_another_network_are_refused(tmp_path):
    make_agent("torchrl-ppo", CHECK_WORLD, seed=0, net_arch=(8,)).save(tmp_path / "a")
    other = make_agent("torchrl-ppo", CHECK_WORLD, seed=0, net_arch=(16,))
    with pytest.raises(AgentFileError, match="do not fit"):
        other.load_state(tmp_path / "a")


def test_bad_parameters_are_refused_before_any_work():
    with pytest.raises(ValueError, match="critic_loss"):
        make_agent("torchrl-ppo", CHECK_WORLD, critic_loss="huber")
    with pytest.raises(ValueError, match="activation"):
        make_agent("torchrl-dqn", CHECK_WORLD, activation="gelu")


def test_a_rescue_reward_of_its_own_is_the_reward_it_trains_on():
    agent = make_agent("torchrl-ppo", CHECK_WORLD, rescue_reward=40.0, **SMALL["torchrl-ppo"])
    venv, env = agent._make_env()
    try:
        assert venv.env.config.reward_rescue == 40.0 != CHECK_WORLD.reward_rescue
    finally:
        env.close()
    with pytest.raises(ValueError, match="rescue_reward must be a number in"):
        make_agent("torchrl-dqn", CHECK_WORLD, rescue_reward=float("nan"))


def test_the_matched_preset_sets_what_SB3_MATCHED_says():
    agents = get_preset("thesis-matched")["agents"]
    for name, settings in {**SB3_MATCHED, **RLLIB_MATCHED}.items():
        got = {k: v for k, v in agents[name].items() if k != "budget"}
        assert got == settings
        # Both presets train each library with the same budget as SB3's agent.
        sb3 = name.split("-")[-1]
        assert agents[name]["budget"] == agents[sb3]["budget"] == \
            get_preset("thesis")["agents"][name]["budget"]


def test_the_collector_sees_each_episode_s_last_observation_and_the_next_s_first():
    """Same-step autoreset through TorchRL's GymWrapper: ("next", "observation") of a step
    that ends an episode is that episode's last observation, the next step starts afresh."""
    import torch
    from torchrl.collectors import Collector

    from dzenv.wrappers import egocentric_size

    agent = make_agent("torchrl-ppo", CHECK_WORLD, seed=0, n_envs=3)
    venv, env = agent._make_env()
    collector = Collector(env, None, frames_per_batch=3 * 60, total_frames=3 * 60,
                          auto_register_policy_transforms=False)
    batch = next(iter(collector))
    collector.shutdown()
    done = batch["next", "done"][..., 0]
    nxt, cur = batch["next", "observation"], batch["observation"]
    assert nxt.shape[-1] == egocentric_size(3, CHECK_WORLD.max_battery, CHECK_WORLD.max_steps,
                                            True)
    follows = (nxt[:, :-1] == cur[:, 1:]).all(-1)
    assert done.any() and follows[~done[:, :-1]].all()
    # The time-left feature (last) restarts at 1 after an episode ends.
    assert torch.all(cur[:, 1:][done[:, :-1]][:, -1] == 1.0)
    assert len(venv.rows) == int(done.sum())


def test_the_wrapper_s_probe_step_is_no_row_of_the_curve(monkeypatch):
    """GymWrapper plays random steps to learn the info keys when it wraps the env; an episode
    they finish must not reach the learning curve (it once made two trainings of one seed
    return curves of other lengths). With seed 23 and 8 worlds the probe finishes one."""
    import torch

    from agents.episode_rows import EpisodeRows

    finished = []
    step = EpisodeRows.step

    def counting(self, actions):
        out = step(self, actions)
        finished.append(len(self.rows))
        return out

    monkeypatch.setattr(EpisodeRows, "step", counting)
    torch.manual_seed(23)  # the probe's actions: as learn() seeds them
    venv, env = make_agent("torchrl-dqn", CHECK_WORLD, seed=23, n_envs=8)._make_env()
    assert finished and finished[-1] >= 1  # the probe did finish an episode
    assert venv.rows == []
    env.close()
