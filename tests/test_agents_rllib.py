"""RLlib's PPO and DQN agents (the optional extra ``.[rllib]``) beyond the agent contract
(tests/test_agent_contract.py). Without RLlib these tests
check only that the agents say how to install it; ``DZRULES_REQUIRE_RLLIB=1`` (CI's RLlib
step) makes a missing RLlib a failure rather than a skip."""

from __future__ import annotations

import os
import pickle

import numpy as np
import pytest

from agents import AgentFileError, AgentNotInstalledError, agent_class, load_agent, make_agent
from agents.contract import CHECK_WORLD, _states

INSTALLED = not agent_class("rllib-ppo").missing()
needs_rllib = pytest.mark.skipif(
    not INSTALLED and not os.environ.get("DZRULES_REQUIRE_RLLIB"),
    reason='RLlib not installed (pip install -e ".[rllib]")')

SMALL = {"rllib-ppo": {"n_steps": 16, "n_envs": 4, "batch_size": 32, "n_epochs": 2},
         "rllib-dqn": {"n_envs": 4, "learning_starts": 200, "target_update_interval": 200}}


@pytest.mark.skipif(INSTALLED, reason="RLlib is installed")
def test_without_rllib_the_agents_say_how_to_install_it():
    with pytest.raises(AgentNotInstalledError, match=r'pip install -e "\.\[rllib\]"'):
        make_agent("rllib-ppo", CHECK_WORLD)


@pytest.mark.skipif(INSTALLED, reason="RLlib is installed")
def test_without_rllib_a_study_naming_it_stops_in_one_line_and_lists_it(tmp_path, capsys):
    from benchmarks.run import main

    out = tmp_path / "study"
    assert main(["--preset", "tiny", "--agent", "rllib-ppo", "--extractor", "tree",
                 "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "not installed" in err[0] and ".[rllib]" in err[0]
    assert not out.exists()
    assert main(["--list"]) == 0
    listed = [line for line in capsys.readouterr().out.splitlines() if "rllib-dqn" in line]
    assert listed and "NOT INSTALLED" in listed[0] and ".[rllib]" in listed[0]


@needs_rllib
def test_learning_moves_the_policy_and_records_every_episode():
    a = make_agent("rllib-ppo", CHECK_WORLD, seed=0, **SMALL["rllib-ppo"])
    states = _states(CHECK_WORLD)
    before = a.action_values(states)
    curve = a.learn(1_000)
    assert not np.allclose(a.action_values(states), before)
    assert a.trained_steps_ >= 1_000 and len(curve) >= 1_000 // CHECK_WORLD.max_steps
    with pytest.raises(ValueError, match="trains once"):
        a.learn(100)


@needs_rllib
def test_a_pickle_in_place_of_the_weights_is_refused(tmp_path):
    a = make_agent("rllib-dqn", CHECK_WORLD, seed=0, **SMALL["rllib-dqn"])
    a.save(tmp_path / "agent")
    (tmp_path / "agent" / "module.pt").write_bytes(pickle.dumps({"x": object()}))
    with pytest.raises(AgentFileError, match="module.pt"):
        load_agent(tmp_path / "agent")


@pytest.mark.skipif(INSTALLED, reason="RLlib is installed")
def test_agent_all_skips_an_agent_that_is_not_installed_and_says_so(capsys):
    from benchmarks.run import _installed_agents

    skipped: list[str] = []
    assert _installed_agents(["random", "rllib-ppo"], skipped) == ["random"]
    assert "rllib-ppo" in skipped[0] and ".[rllib]" in skipped[0]
    assert "warning: skipping agent 'rllib-ppo'" in capsys.readouterr().err


@needs_rllib
def test_dqn_replays_what_it_is_asked_to_only_with_longer_fragments():
    """RLlib's runner counts only non-reset steps, so a one-step fragment (its "auto") often
    samples two vector steps where a world has just finished: the replay ratio falls short."""
    ratios = {}
    for freq in (0, 16):
        a = make_agent("rllib-dqn", CHECK_WORLD, seed=0, n_envs=4, batch_size=32,
                       learning_starts=0, replay_ratio=8.0, train_freq=freq)
        a.learn(1_500)
        ratios[freq] = a.replayed_samples_ / a.trained_steps_
    assert ratios[16] >= 7.0 > ratios[0], ratios


@needs_rllib
def test_ppo_starts_from_sb3_s_orthogonal_initialisation_when_asked():
    import torch

    def rows_gram(agent, prefix):
        layer = dict(agent.module.named_modules())[prefix]
        return (layer.weight @ layer.weight.T).detach(), layer.bias.detach()

    # A learning rate of 1e-12 leaves the weights where the learner started them.
    a = make_agent("rllib-ppo", CHECK_WORLD, seed=0, learning_rate=1e-12, orthogonal_init=True,
                   adam_eps=1e-5, vf_share_layers=False, **SMALL["rllib-ppo"])
    a.learn(200)
    for prefix, gain in (("pi.net.mlp.0", 0.01), ("vf.net.mlp.0", 1.0),
                         ("encoder.actor_encoder.net.mlp.2", 2 ** 0.5)):
        gram, bias = rows_gram(a, prefix)
        assert torch.allclose(gram, gain ** 2 * torch.eye(len(gram)), atol=1e-4), prefix
        assert torch.allclose(bias, torch.zeros_like(bias), atol=1e-6), prefix
    b = make_agent("rllib-ppo", CHECK_WORLD, seed=0, vf_share_layers=False)
    gram, _ = rows_gram(b, "pi.net.mlp.0")  # RLlib's own initialisation is not orthogonal
    assert not torch.allclose(gram, 0.01 ** 2 * torch.eye(len(gram)), atol=1e-4)


@needs_rllib
def test_a_rescue_reward_of_its_own_is_the_reward_its_env_runners_play():
    agent = make_agent("rllib-ppo", CHECK_WORLD, rescue_reward=40.0, **SMALL["rllib-ppo"])
    assert agent._config().env_config["env"]["reward_rescue"] == 40.0
    assert make_agent("rllib-dqn", CHECK_WORLD)._config().env_config["env"][
        "reward_rescue"] == CHECK_WORLD.reward_rescue


@needs_rllib
def test_in_a_study_on_the_ray_executor_it_trains_in_the_study_s_ray_session(tmp_path):
    """The harness's Ray executor runs each cell as a Ray task; the RLlib agent finds Ray
    already up there and trains inside the task (no Ray of its own, no resources of its own
    beyond the task's CPU), to the same numbers as the local executor."""
    import json

    import ray
    from harness_support import timing_free

    from benchmarks.config import resolve
    from benchmarks.executors import LocalExecutor, RayExecutor
    from benchmarks.study import run_study

    overrides = ["agents.rllib-ppo.budget=128"] + [
        f"agents.rllib-ppo.{k}={v}" for k, v in SMALL["rllib-ppo"].items()]
    config = resolve("tiny", overrides, ["rllib-ppo"], ["tree"])
    started_here = not ray.is_initialized()
    if started_here:
        ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        run = run_study(config, [0], tmp_path / "ray", RayExecutor(), ["test"], quiet=True)
    finally:
        if started_here:
            ray.shutdown()
    assert run.failed == 0
    run_study(config, [0], tmp_path / "local", LocalExecutor(1), ["test"], quiet=True)
    rel = "cells/tiny/rllib-ppo/tree/seed0/metrics.json"
    remote, local = (json.loads((tmp_path / f / rel).read_text()) for f in ("ray", "local"))
    assert remote["status"] == "ok"
    assert timing_free(remote) == timing_free(local)
