"""collect_experience: rollouts on training layouts, the table first, caps, determinism."""

import numpy as np
import pytest

from agents import make_agent
from agents.base import Agent
from dzenv.batch import StateBatch
from dzenv.config import EnvConfig
from dzenv.evaluate import EVAL_SEED_BASE
from extractors.experience import (
    ExperienceSettings,
    collect_experience,
    rollout,
    training_seeds,
)
from extractors.ruleset import state_keys

CFG = EnvConfig()


def test_random_agent_experience_is_consistent():
    agent = make_agent("random", CFG, seed=0)
    exp = collect_experience(agent, CFG, n_episodes=8, seed=3, epsilon=0.1)
    n = len(exp.states)
    tr = exp.transitions
    assert n > 0 and exp.q_values.shape == (n, 4)
    # A random agent draws fresh values per call: the greedy labels are those of q_values.
    assert (exp.actions == np.argmax(exp.q_values, axis=1)).all()
    assert tr.state.max() < n and tr.next_state.max() < n
    assert sorted(set(tr.episode.tolist())) == list(range(8))
    # Consecutive transitions of one episode chain: y of step t is x of step t + 1.
    same = tr.episode[1:] == tr.episode[:-1]
    assert (tr.next_state[:-1][same] == tr.state[1:][same]).all()
    assert (tr.terminated.sum() <= 8)
    assert exp.keys.tolist() == exp.states.keys(1).tolist()
    env = exp.make_env()
    env.reset(seed=0)
    assert exp.teacher(exp.states[:2]).shape == (2, 4)
    again = collect_experience(make_agent("random", CFG, seed=0), CFG, n_episodes=8, seed=3,
                               epsilon=0.1)
    assert (again.keys == exp.keys).all() and (again.transitions.action == tr.action).all()


def test_max_states_caps_and_keeps_transitions_valid():
    agent = make_agent("random", CFG, seed=0)
    exp = collect_experience(agent, CFG, n_episodes=8, seed=0, max_states=50)
    assert len(exp.states) == 50
    tr = exp.transitions
    assert len(tr.action) > 0 and tr.state.max() < 50 and tr.next_state.max() < 50
    with pytest.raises(ValueError, match="max_states"):
        collect_experience(agent, CFG, n_episodes=1, max_states=0)


def test_settings_are_declared_and_checked_before_any_rollout():
    assert ExperienceSettings.param_defaults() == {
        "n_episodes": 200, "epsilon": 0.1, "max_states": None, "max_episode_steps": None}
    agent = make_agent("random", CFG, seed=0)
    for bad, words in (({"n_episodes": 0}, "n_episodes must be an integer >= 1"),
                       ({"epsilon": 1.5}, r"epsilon must be a number in \[0.0, 1.0\]"),
                       ({"max_episode_steps": 0}, "max_episode_steps must be an integer >= 1")):
        with pytest.raises(ValueError, match=words):
            collect_experience(agent, CFG, **bad)
    with pytest.raises(TypeError, match="n_episode"):  # a misspelt setting is never ignored
        collect_experience(agent, CFG, n_episode=3)


class TableAgent(Agent):
    """A stand-in Q-table agent: fixed keys (some of them visited), values by key."""

    name = "table-test"

    def __init__(self, cfg, keys):
        super().__init__(cfg)
        self.keys = np.asarray(keys)

    def learn(self, budget, progress=False):
        raise NotImplementedError

    def action_values(self, states):
        k = state_keys(states)
        return np.stack([(k % 7) * -1.0, (k % 5) * -1.0, (k % 3) * -1.0,
                         np.full(len(k), -2.5)], axis=1)

    def visited_states(self):
        return StateBatch.from_keys(self.keys, 4, 4, 1)

    def table_q_values(self):
        return self.action_values(self.visited_states()) + 0.0


def test_table_states_come_first_in_table_order():
    probe = collect_experience(make_agent("random", CFG), CFG, n_episodes=2, seed=0)
    table_keys = np.array([123, 456789] + list(dict.fromkeys(probe.keys[:5].tolist())))
    agent = TableAgent(CFG, table_keys)
    exp = collect_experience(agent, CFG, n_episodes=2, seed=0, epsilon=0.0)
    assert exp.extra["n_table_states"] == len(table_keys)
    assert exp.keys[:len(table_keys)].tolist() == table_keys.tolist()
    assert np.allclose(exp.q_values[:len(table_keys)], agent.table_q_values())
    # Transitions point at the table rows where the table has the state.
    assert (exp.keys[exp.transitions.state] == state_keys(
        exp.states[exp.transitions.state])).all()


def test_training_seeds_stay_below_the_held_out_block():
    assert training_seeds(2, 3) == [200_000, 200_001, 200_002]
    with pytest.raises(ValueError, match="leave"):
        training_seeds(EVAL_SEED_BASE // 100_000, 1)


def test_rollout_matches_the_environment():
    # Same layouts as env.reset(seed) and the policy asked for all running episodes at once.
    calls = []

    def policy(states):
        calls.append(len(states))
        return np.zeros(len(states), dtype=np.int64)

    import dzenv

    ro = rollout(lambda: dzenv.make(CFG), [5, 6, 7], policy)
    assert calls[0] == 3
    env = dzenv.make(CFG)
    obs, _ = env.reset(seed=6)
    first = np.flatnonzero(ro.episode == 1)[0]
    assert (ro.states.grids[first] == obs["grid"]).all()
    assert ro.returns.shape == (3,) and (ro.rescued <= ro.survivors).all()
    with pytest.raises(ValueError, match="one action 0..3"):
        rollout(lambda: dzenv.make(CFG), [0], lambda s: np.full(len(s), -1))
