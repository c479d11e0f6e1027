"""The agent and extractor contracts (``agents.check_agent``, ``extractors.check_extractor``)
on every built-in agent and extractor, and on plugins that break them the way an author
would."""

from __future__ import annotations

import os

import numpy as np
import pandas as pd
import pytest

from agents import agent_class, available_agents
from agents.base import Agent
from agents.contract import AgentContractError, check_agent
from dzenv.plumbing.params import declared
from extractors import Extractor, available_extractors
from extractors.contract import ExtractorContractError, check_extractor

# Deep agents: a tiny network and budget, so the check takes seconds.
SMALL = {"ppo": {"n_envs": 2, "n_steps": 32, "batch_size": 32, "net_arch": (16,)},
         "dqn": {"n_envs": 2, "learning_starts": 100, "buffer_size": 1000,
                 "batch_size": 32, "net_arch": (16,)},
         "torchrl-ppo": {"n_envs": 2, "n_steps": 32, "batch_size": 32, "net_arch": (16,)},
         "torchrl-dqn": {"n_envs": 2, "learning_starts": 100, "buffer_size": 1000,
                         "batch_size": 32, "target_update_interval": 100, "net_arch": (16,)},
         "rllib-ppo": {"n_envs": 2, "n_steps": 32, "batch_size": 32, "n_epochs": 2,
                       "net_arch": (16,)},
         "rllib-dqn": {"n_envs": 2, "learning_starts": 100, "buffer_size": 1000,
                       "target_update_interval": 100, "net_arch": (16,)}}


def _installed(name: str) -> bool:
    """An agent of an optional extra is checked where it is installed, and wherever
    DZRULES_REQUIRE_RLLIB is set (CI's RLlib step), where a missing one fails."""
    return not agent_class(name).missing() or bool(os.environ.get("DZRULES_REQUIRE_RLLIB"))


# RLlib's agents are each checked in a process of its own: each starts a local Ray.
OWN_PROCESS = ("rllib-ppo", "rllib-dqn")


@pytest.mark.parametrize("name", available_agents())
def test_every_built_in_agent_keeps_the_contract(name):
    if not _installed(name):
        pytest.skip(f"{name}: {agent_class(name).install}")
    budget = 500 if name in SMALL else None
    if name in OWN_PROCESS:
        import json
        import subprocess
        import sys

        code = ("import json, sys; from agents.contract import check_agent; "
                "check_agent(sys.argv[1], budget=int(sys.argv[2]), **json.loads(sys.argv[3]))")
        done = subprocess.run([sys.executable, "-c", code, name, str(budget),
                               json.dumps(SMALL[name])], capture_output=True, text=True)
        assert done.returncode == 0, done.stderr.strip().splitlines()[-1]
        return
    check_agent(name, budget=budget, **SMALL.get(name, {}))


@declared
class ForgetfulAgent(Agent):
    """Learns a preferred action but does not save it: the A2C plugin's bug."""

    name = "forgetful"

    def learn(self, budget, progress=False):
        self.preferred_ = 3
        return pd.DataFrame({c: [0] for c in ("episode", "return", "rescued", "steps",
                                              "battery_out")})

    def action_values(self, states):
        q = np.zeros((len(states), 4))
        q[:, getattr(self, "preferred_", 0)] = 1.0
        return q


def test_an_agent_whose_learnt_state_is_not_saved_fails_by_name():
    with pytest.raises(AgentContractError, match=r"save/load.*save_state and load_state.*"
                                                 r"preferred_"):
        check_agent(ForgetfulAgent)


@declared
class BadCurveAgent(ForgetfulAgent):
    name = "bad-curve"

    def learn(self, budget, progress=False):
        return pd.DataFrame({"episode": [0]})


def test_a_curve_without_its_columns_fails_by_name():
    with pytest.raises(AgentContractError, match="learn: the curve lacks columns"):
        check_agent(BadCurveAgent)


@declared
class RestlessAgent(ForgetfulAgent):
    name = "restless"

    def predict(self, states):
        return np.full(len(states), 7, dtype=np.int64)


def test_actions_out_of_range_fail_by_name():
    with pytest.raises(AgentContractError, match=r"predict: expected int64"):
        check_agent(RestlessAgent)


@pytest.fixture(scope="module")
def experience():
    from agents import make_agent
    from agents.contract import CHECK_WORLD
    from extractors.experience import collect_experience

    teacher = make_agent("qtable", CHECK_WORLD, seed=0)
    teacher.learn(300)
    return collect_experience(teacher, CHECK_WORLD, seed=0, n_episodes=20)


@pytest.mark.parametrize("name", available_extractors())
def test_every_built_in_extractor_keeps_the_contract(name, experience):
    check_extractor(name, experience)


def test_an_extractor_that_sets_no_rule_set_fails_by_name(experience):
    @declared
    class Lazy(Extractor):
        name = "lazy"

        def fit(self, experience):
            return self

    with pytest.raises(ExtractorContractError, match="fit: rules_ must be a RuleSet"):
        check_extractor(Lazy, experience)


def test_the_readme_agent_example_keeps_the_contract(tmp_path, monkeypatch):
    import importlib
    import re
    from pathlib import Path

    readme = (Path(__file__).parents[1] / "README.md").read_text()
    code = re.search(r"```python\n(# dzrules_right\.py.*?)```", readme, re.S).group(1)
    (tmp_path / "dzrules_right.py").write_text(code)
    monkeypatch.syspath_prepend(str(tmp_path))
    module = importlib.import_module("dzrules_right")
    check_agent(module.RightAgent, trials=2)
