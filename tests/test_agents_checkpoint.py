"""Deep agents' training checkpoints: written while training, resumed by a fresh agent, refused
when they belong to other settings, and used by the harness so that an interrupted study
resumes a training where it stopped."""

import json

import numpy as np
import pytest
import torch

from agents import AgentFileError, make_agent
from agents.sb3_checkpoint import load_checkpoint
from dzenv.config import EnvConfig

CFG = EnvConfig(size=3, n_obstacles=1, n_survivors=2, n_chargers=1, max_battery=10,
                max_steps=30)
PPO = {"n_steps": 32, "batch_size": 64, "n_epochs": 1, "n_envs": 4}


def test_a_fresh_agent_resumes_from_the_checkpoint(tmp_path):
    first = make_agent("ppo", CFG, seed=0, **PPO)
    first.learn(1024, checkpoint=tmp_path / "ck", checkpoint_every=256)
    progress = json.loads((tmp_path / "ck/progress.json").read_text())
    steps = progress["num_timesteps"]
    assert 768 <= steps <= 1024 and progress["agent"] == "ppo"
    saved = torch.load(tmp_path / "ck/policy.pt", weights_only=True)
    # Restored exactly: weights, steps, the curve so far.
    second = make_agent("ppo", CFG, seed=0, **PPO)
    assert load_checkpoint(second, tmp_path / "ck") == steps
    for name, tensor in second.model.policy.state_dict().items():
        assert torch.equal(tensor, saved[name]), name
    assert second._train_env.rows == [tuple(r) for r in progress["rows"]]
    # learn() resumes: the budget counts the steps taken before.
    third = make_agent("ppo", CFG, seed=0, **PPO)
    curve = third.learn(2048, checkpoint=tmp_path / "ck", checkpoint_every=256)
    assert third.resumed_from_ == steps and 2048 <= third.model.num_timesteps < 2048 + 128
    assert curve["episode"].tolist() == list(range(len(curve)))
    assert curve.iloc[:len(progress["rows"])]["return"].tolist() == \
        [r[1] for r in progress["rows"]]
    # It keeps checkpointing as it goes.
    assert json.loads((tmp_path / "ck/progress.json").read_text())["num_timesteps"] > steps


def test_a_checkpoint_of_other_settings_or_a_damaged_one_is_refused(tmp_path):
    make_agent("ppo", CFG, seed=0, **PPO).learn(256, checkpoint=tmp_path / "ck",
                                               checkpoint_every=128)
    other = make_agent("ppo", CFG, seed=0, **{**PPO, "learning_rate": 1e-3})
    with pytest.raises(AgentFileError, match=r"a checkpoint of other settings \(params differ"):
        other.learn(512, checkpoint=tmp_path / "ck")
    with pytest.raises(AgentFileError, match="seed differ"):
        load_checkpoint(make_agent("ppo", CFG, seed=1, **PPO), tmp_path / "ck")
    (tmp_path / "ck/policy.pt").write_bytes(b"not a weights file")
    with pytest.raises(AgentFileError, match="damaged or not a checkpoint file"):
        load_checkpoint(make_agent("ppo", CFG, seed=0, **PPO), tmp_path / "ck")
    trained = make_agent("ppo", CFG, seed=0, **PPO)
    trained.learn(128)
    (tmp_path / "ck2").mkdir()
    make_agent("ppo", CFG, seed=0, **PPO).learn(128, checkpoint=tmp_path / "ck2",
                                               checkpoint_every=64)
    with pytest.raises(ValueError, match="resumes into a fresh agent"):
        trained.learn(512, checkpoint=tmp_path / "ck2")


def test_dqn_refills_its_replay_buffer_before_training_again(tmp_path):
    first = make_agent("dqn", CFG, seed=0, learning_starts=100, n_envs=4)
    first.learn(600, checkpoint=tmp_path / "ck", checkpoint_every=200)
    second = make_agent("dqn", CFG, seed=0, learning_starts=100, n_envs=4)
    steps = load_checkpoint(second, tmp_path / "ck")
    assert second.model.learning_starts == steps + 100
    third = make_agent("dqn", CFG, seed=0, learning_starts=100, n_envs=4)
    curve = third.learn(900, checkpoint=tmp_path / "ck")
    assert third.resumed_from_ == steps and third.model.num_timesteps >= 900
    # the exploration schedule went on from the steps taken: past its fraction, at its end
    assert third.model.exploration_rate == pytest.approx(0.05)
    assert np.isfinite(third.action_values(make_states())).all() and len(curve) > 0


def make_states():
    from dzenv.batch import StateBatch
    from dzenv.env import DisasterZoneEnv

    env = DisasterZoneEnv(**CFG.kwargs())
    return StateBatch.from_observations([env.reset(seed=i)[0] for i in range(5)])


def test_an_interrupted_study_resumes_the_training(tmp_path, monkeypatch):
    import agents.sb3 as sb3
    import agents.sb3_checkpoint as ck
    from benchmarks.run import main

    monkeypatch.setattr(sb3, "CHECKPOINT_EVERY", 512)
    real = ck.save_checkpoint

    def save_then_stop(agent, folder):
        real(agent, folder)
        raise RuntimeError("interrupted after the first checkpoint")

    args = ["--preset", "tiny", "--agent", "ppo", "--extractor", "tree", "--seeds", "0",
            "--set", "agents.ppo.budget=2048", "--jobs", "1", "--quiet", "--out",
            str(tmp_path / "study")]
    monkeypatch.setattr(ck, "save_checkpoint", save_then_stop)
    assert main(args) != 0  # the cell failed in training; its checkpoint stays
    kept = list((tmp_path / "study/.checkpoints").iterdir())
    assert len(kept) == 1 and (kept[0] / "progress.json").is_file()
    monkeypatch.setattr(ck, "save_checkpoint", real)
    assert main(args) == 0
    training = json.loads(next((tmp_path / "study").rglob("training.json")).read_text())
    assert training["resumed_from"] >= 512
    assert not (tmp_path / "study/.checkpoints").exists() or \
        not any((tmp_path / "study/.checkpoints").iterdir())
