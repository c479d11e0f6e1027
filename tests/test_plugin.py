"""Third-party extractors through the entry-point group, installed for real on sys.path as a
dist-info folder (what ``pip install`` leaves), then run end to end."""

import sys
import textwrap

import numpy as np
import pytest

from dzenv.config import EnvConfig
from extractors import (
    PluginLoadError,
    UnknownExtractorError,
    available_extractors,
    extractor_class,
    make_extractor,
)
from extractors.experience import collect_experience
from extractors.validator import RECORD_KEYS, RuleValidator

PLUGIN = '''
import numpy as np

from dzenv.plumbing.params import Int, Real, declared
from extractors import Extractor, Rule, RuleSet


@declared
class MajorityExtractor(Extractor):
    """One rule, always firing: the agent's most frequent greedy action."""

    name = "demo_majority"
    constraints = {"min_support": Int(1)}
    min_support: int = 1

    def fit(self, experience):
        counts = np.bincount(experience.actions, minlength=4)
        cfg = experience.env_config
        rule = Rule(int(np.argmax(counts)), predicates=(), support=int(counts.sum()),
                    confidence=float(counts.max() / counts.sum()))
        self.rules_ = RuleSet([rule], cfg.n_rows, cfg.n_cols, cfg.max_battery,
                              meta={"extractor": self.name})
        return self


import pandas as pd

from agents import Agent


@declared
class RightAgent(Agent):
    """Always Right: an agent plugin in one module."""

    name = "demo_right"
    budget_unit = "episodes"
    constraints = {"temperature": Real(0.0)}
    temperature: float = 1.0

    def learn(self, budget, progress=False):
        return pd.DataFrame(columns=["episode", "return", "rescued", "steps", "battery_out"])

    def action_values(self, states):
        q = np.zeros((len(states), 4))
        q[:, 3] = 1.0
        return q
'''

ENTRY_POINTS = """\
[dzrules.extractors]
demo_majority = dzplugin_demo:MajorityExtractor
broken = dzplugin_broken:Extractor
notone = dzplugin_demo:np

[dzrules.agents]
demo_right = dzplugin_demo:RightAgent
broken_agent = dzplugin_broken:Agent
"""


@pytest.fixture
def installed(tmp_path, monkeypatch):
    (tmp_path / "dzplugin_demo.py").write_text(textwrap.dedent(PLUGIN))
    (tmp_path / "dzplugin_broken.py").write_text("raise ImportError('needs libfoo')\n")
    dist = tmp_path / "dzplugin_demo-0.1.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: dzplugin-demo\nVersion: 0.1\n")
    (dist / "entry_points.txt").write_text(ENTRY_POINTS)
    monkeypatch.syspath_prepend(str(tmp_path))
    yield
    for mod in ("dzplugin_demo", "dzplugin_broken"):
        sys.modules.pop(mod, None)


def test_plugin_runs_end_to_end(installed):
    names = available_extractors()
    assert {"kmeans", "tree", "demo_majority"} <= set(names)
    cfg = EnvConfig()
    from agents import make_agent

    agent = make_agent("random", cfg, seed=0)
    exp = collect_experience(agent, cfg, n_episodes=3, seed=0)
    est = make_extractor("demo_majority", min_support=2).fit(exp)
    assert est.get_params() == {"min_support": 2}
    rules = est.rules_
    assert len(rules) == 1 and (rules.predict(exp.states) == rules.rules[0].action).all()
    rec = RuleValidator(cfg, n_heldout_episodes=3, n_policy_episodes=4).score(rules, agent, exp)
    assert tuple(rec) == RECORD_KEYS and rec["coverage"] == 1.0 and rec["n_rules"] == 1
    assert not np.isnan(rec["rules_mean_return"])


def test_failing_plugin_is_named(installed):
    with pytest.raises(PluginLoadError, match=r"'broken' \(dzplugin_broken:Extractor\) failed "
                                              r"to load: ImportError: needs libfoo"):
        extractor_class("broken")
    with pytest.raises(PluginLoadError,
                       match="'notone'.*not a subclass of extractors.base.Extractor"):
        extractor_class("notone")
    with pytest.raises(UnknownExtractorError,
                       match="unknown extractor 'nope'; allowed: .*demo_majority"):
        make_extractor("nope")


def test_builtins_are_registered_through_entry_points():
    from extractors.kmeans import KMeansExtractor
    from extractors.tree import TreeExtractor

    assert extractor_class("kmeans") is KMeansExtractor
    assert extractor_class("tree") is TreeExtractor


def test_variants_are_registered_with_their_option_on():
    from extractors.kmeans import KMeansExtractor
    from extractors.tree import TreeExtractor

    gen, viper = make_extractor("kmeans-gen"), make_extractor("viper")
    assert isinstance(gen, KMeansExtractor) and gen.generalise is True
    assert isinstance(viper, TreeExtractor) and viper.viper is True
    assert make_extractor("kmeans").generalise is False and make_extractor("tree").viper is False


def test_agent_plugins_are_found_through_entry_points(installed):
    from agents import PluginLoadError as AgentPluginError
    from agents import UnknownAgentError, agent_class, available_agents, make_agent
    from agents.qtable import QTableAgent
    from dzenv.evaluate import evaluate_agent

    assert {"qtable", "oracle", "demo_right"} <= set(available_agents())
    assert agent_class("qtable") is QTableAgent
    agent = make_agent("demo_right", EnvConfig(), seed=0, temperature=0.5)
    assert evaluate_agent(agent, n_episodes=3)["n_episodes"] == 3.0
    assert repr(agent) == "RightAgent(temperature=0.5)" and agent.get_params() == \
        {"temperature": 0.5}
    with pytest.raises(ValueError, match=r"temperature must be a number in \[0.0, inf\]"):
        make_agent("demo_right", EnvConfig(), temperature=-1.0)
    with pytest.raises(ValueError, match="agent 'demo_right' has no parameter 'speed'"):
        make_agent("demo_right", EnvConfig(), speed=1)
    with pytest.raises(AgentPluginError, match="'broken_agent'.*needs libfoo"):
        agent_class("broken_agent")
    with pytest.raises(UnknownAgentError, match="unknown agent 'nope'; allowed: .*demo_right"):
        make_agent("nope", EnvConfig())


def test_a_near_miss_of_a_name_gets_a_suggestion():
    from agents import UnknownAgentError, agent_class

    with pytest.raises(UnknownExtractorError,
                       match=r"^unknown extractor 'kmean'; allowed: .*; did you mean 'kmeans'\?$"):
        make_extractor("kmean")
    with pytest.raises(UnknownAgentError, match=r"; did you mean 'qtable'\?$"):
        agent_class("qtabel")
    with pytest.raises(UnknownExtractorError, match=r"allowed: [^;]*$"):  # nothing near
        extractor_class("zzzzzz")
