"""The ladder's named worlds: registered ids that pass Gymnasium's checker and build the
configurations ``dzenv.worlds`` names."""

import gymnasium as gym
import pytest
from gymnasium.utils.env_checker import check_env

import dzenv
from dzenv.worlds import IDS, SLIP, WORLDS, registered_ids, world


@pytest.mark.parametrize("env_id", sorted(registered_ids()))
def test_every_registered_world_passes_the_gymnasium_checker(env_id):
    env = gym.make(env_id, render_mode="ansi")
    check_env(env.unwrapped)
    assert env.unwrapped.config == registered_ids()[env_id]
    env.reset(seed=0)
    assert "battery" in env.render()


def test_worlds_and_their_slip_variants():
    assert set(IDS) == set(WORLDS)
    assert world("thesis") == dzenv.EnvConfig()  # the thesis's world is kept as is
    b = world("battery8", slip=True)
    assert (b.size, b.n_survivors, b.max_battery, b.slip) == (8, 6, 14, SLIP)
    assert b.reward_flat_step == -16.0 and b.reward_rescue > 0
    with pytest.raises(ValueError, match="unknown world 'battery9'; allowed: thesis"):
        world("battery9")


def test_the_oracle_refuses_the_city_up_front_with_the_memory_it_would_need():
    from agents.oracle import OracleAgent, plan_bytes

    assert plan_bytes(world("thesis")) < 5 * 2**20  # 4.6 MiB a layout, as measured
    with pytest.raises(ValueError, match=r"would need 17\.\d GiB per layout .* agents.planner"):
        OracleAgent(world("city16"))
