"""Shared fixtures. Keep this small: other parts of the project add theirs here too."""

import pytest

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
