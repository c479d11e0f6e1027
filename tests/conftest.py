"""Shared fixtures. Keep this small: other parts of the project add theirs here too."""

import os
import sys

import pytest
from harness_support import install_plugin, plugin_env

from dzenv.env import DisasterZoneEnv, DZState


@pytest.fixture
def map_env():
    """``map_env(layout, rules="v1", **kwargs)``: a reset base env on a fixed map.

    ``pos=``/``battery=`` optionally move the agent / set the battery afterwards via set_state.
    """

    def factory(layout, rules="v1", pos=None, battery=None, **kwargs):
        env = DisasterZoneEnv(layout=layout, rules=rules, **kwargs)
        env.reset(seed=0)
        if pos is not None or battery is not None:
            s = env.get_state()
            env.set_state(DZState(s.grid, pos or s.agent_pos,
                                  s.battery if battery is None else battery, s.steps))
        return env

    return factory


@pytest.fixture(scope="session")
def plugin(tmp_path_factory):
    """The stand-in extractors (lookup, majority, failing), on sys.path and PYTHONPATH."""
    folder = install_plugin(tmp_path_factory.mktemp("plugin"))
    old_path, old_env = list(sys.path), os.environ.get("PYTHONPATH")
    sys.path.insert(0, str(folder))
    os.environ["PYTHONPATH"] = plugin_env(folder)["PYTHONPATH"]
    yield folder
    sys.path[:] = old_path
    if old_env is None:
        os.environ.pop("PYTHONPATH", None)
    else:
        os.environ["PYTHONPATH"] = old_env


@pytest.fixture(scope="session")
def tiny_study(tmp_path_factory):
    """A finished tiny study with its floor, baseline and ceiling (random, nearest, oracle)
    beside qtable, two extractors and two seeds: the site and the workbench read it."""
    from benchmarks.run import main

    out = tmp_path_factory.mktemp("tiny-study")
    assert main(["--preset", "tiny", "--agent", "random", "nearest", "qtable", "oracle",
                 "--extractor", "tree", "kmeans", "--seeds", "0", "1", "--quiet",
                 "--out", str(out)]) == 0
    return out
