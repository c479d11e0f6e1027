"""Save/load round trips for every agent; tampered and foreign files are refused."""

import json
import pickle

import numpy as np
import pytest
import torch

from agents import AgentFileError, available_agents, load_agent, make_agent
from dzenv.batch import StateBatch
from dzenv.config import EnvConfig
from dzenv.env import DisasterZoneEnv

CFG = EnvConfig(size=3, n_obstacles=1, n_survivors=2, n_chargers=1, max_battery=8,
                max_steps=20)
BUDGETS = {"qtable": 200, "dqn": 300, "ppo": 64, "random": 2, "oracle": 2}
SMALL = {"dqn": {"learning_starts": 100, "buffer_size": 1000},
         "ppo": {"n_steps": 64, "batch_size": 32, "n_epochs": 1}}


def some_states(n=20):
    env = DisasterZoneEnv(**CFG.kwargs())
    obs = [env.reset(seed=i)[0] for i in range(n)]
    return StateBatch.from_observations(obs)


def test_builtins_are_registered():
    assert {"qtable", "dqn", "ppo", "random", "oracle"} <= set(available_agents())


@pytest.mark.parametrize("name", sorted(BUDGETS))
def test_round_trip(name, tmp_path):
    agent = make_agent(name, CFG, seed=1, **SMALL.get(name, {}))
    agent.learn(BUDGETS[name])
    agent.save(tmp_path)
    back = load_agent(tmp_path)
    assert type(back) is type(agent) and back.get_params() == agent.get_params()
    states = some_states()
    np.testing.assert_array_equal(back.action_values(states), agent.action_values(states))


@pytest.fixture
def saved_qtable(tmp_path):
    agent = make_agent("qtable", CFG, seed=0)
    agent.learn(100)
    agent.save(tmp_path)
    return tmp_path


def test_damaged_npz_refused(saved_qtable):
    path = saved_qtable / "q_table.npz"
    path.write_bytes(path.read_bytes()[:200])
    with pytest.raises(AgentFileError, match="damaged"):
        load_agent(saved_qtable)


def test_foreign_npz_refused(saved_qtable):
    np.savez(saved_qtable / "q_table.npz", weights=np.zeros(3))
    with pytest.raises(AgentFileError, match="not a dzrules Q-table"):
        load_agent(saved_qtable)


def test_pickled_npz_refused(saved_qtable):
    np.savez(saved_qtable / "q_table.npz", keys=np.array([{"x": 1}], dtype=object),
             values=np.zeros((1, 4)), shape=np.array([3, 3, 9]))
    with pytest.raises(AgentFileError):
        load_agent(saved_qtable)


def test_tampered_keys_refused(saved_qtable):
    with np.load(saved_qtable / "q_table.npz") as z:
        arrays = dict(z)
    arrays["keys"][0] = -5
    np.savez(saved_qtable / "q_table.npz", **arrays)
    with pytest.raises(AgentFileError, match="keys must lie"):
        load_agent(saved_qtable)


def test_table_for_another_config_refused(saved_qtable):
    meta = json.loads((saved_qtable / "agent.json").read_text())
    meta["env"]["size"] += 1  # a state or feature table: its grid shape is recorded
    (saved_qtable / "agent.json").write_text(json.dumps(meta))
    with pytest.raises(AgentFileError, match="n_battery"):
        load_agent(saved_qtable)


def test_not_an_agent_folder(tmp_path):
    with pytest.raises(AgentFileError, match="no agent.json"):
        load_agent(tmp_path)
    (tmp_path / "agent.json").write_text('{"format": "something else"}')
    with pytest.raises(AgentFileError, match="not a dzrules agent"):
        load_agent(tmp_path)


class _Boom:
    def __reduce__(self):
        return (print, ("code ran",))


def test_dqn_weights_are_never_unpickled(tmp_path):
    agent = make_agent("dqn", CFG, seed=0, **SMALL["dqn"])
    agent.save(tmp_path)
    with open(tmp_path / "policy.pt", "wb") as f:
        pickle.dump(_Boom(), f)
    with pytest.raises(AgentFileError):
        load_agent(tmp_path)
    torch.save({"not": torch.zeros(2)}, tmp_path / "policy.pt")
    with pytest.raises(AgentFileError, match="do not fit"):
        load_agent(tmp_path)
    (tmp_path / "policy.pt").unlink()
    with pytest.raises(AgentFileError, match="missing"):
        load_agent(tmp_path)
