"""The ladder's named worlds: registered ids that pass Gymnasium's checker and build the
configurations ``dzenv.worlds`` names."""

import gymnasium as gym
import pytest
from gymnasium.utils.env_checker import check_env

import dzenv
from dzenv.worlds import DEADLINES, IDS, SLIP, WORLDS, registered_ids, world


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
    d = world("battery8", deadlines=True)
    assert (d.deadline_min, d.deadline_max, d.slip) == (*DEADLINES["battery8"], 0.0)
    assert registered_ids()["DisasterZone-Battery8x8-Deadlines-v0"] == d
    assert set(DEADLINES) == set(WORLDS)
    # the preset spells the same deadlines
    from benchmarks.config import resolve

    env = resolve("battery8-deadlines", [], ["nearest"], ["tree"]).env
    assert (env["deadline_min"], env["deadline_max"]) == DEADLINES["battery8"]


def test_the_oracle_refuses_the_city_up_front_with_the_memory_it_would_need():
    from agents.oracle import OracleAgent, plan_bytes

    assert plan_bytes(world("thesis")) < 5 * 2**20  # 4.6 MiB a layout, as measured
    with pytest.raises(ValueError, match=r"would need 17\.\d GiB per layout .* agents.planner"):
        OracleAgent(world("city16"))


def test_presets_name_their_world_once():
    from benchmarks.config import HarnessError, resolve

    b8 = resolve("battery8", [], ["qtable"], ["tree"])
    assert b8.env == world("battery8").kwargs()
    assert resolve("battery8-slip", [], ["nearest"], ["tree"]).env["slip"] == SLIP
    # env.world under --set, with keys beside it overriding the world's
    city = resolve("tiny", ["env.world=city16", "env.max_steps=40"], ["random"], ["tree"])
    assert city.env == {**world("city16").kwargs(), "max_steps": 40}
    with pytest.raises(HarnessError, match=r"env.world: unknown world 'batery8'; allowed: "
                                           r"thesis, battery8, city16; did you mean 'battery8'"):
        resolve("tiny", ["env.world=batery8"], ["random"], ["tree"])
    with pytest.raises(HarnessError, match=r"env.world: unknown world \[8\]"):
        resolve("tiny", ["env.world=[8]"], ["random"], ["tree"])


def test_a_battery8_smoke_study_runs_whole(tmp_path):
    import json

    from benchmarks.run import main

    out = tmp_path / "study"
    assert main(["--preset", "battery8-tiny", "--agent", "qtable", "nearest", "--extractor",
                 "tree", "--seeds", "0", "--quiet", "--out", str(out)]) == 0
    for agent in ("qtable", "nearest"):
        metrics = json.loads((out / f"cells/battery8-tiny/{agent}/tree/seed0/metrics.json")
                             .read_text())
        assert metrics["status"] == "ok" and 0 <= metrics["agent_eval_rescue_rate"] <= 1
    config = json.loads((out / "cells/battery8-tiny/qtable/tree/seed0/config.json").read_text())
    assert config["settings"]["env"]["size"] == 8
    assert config["settings"]["agent"]["params"]["key_features"][0] == "affordable_path"


def test_a_deadlines_smoke_study_runs_whole_and_the_oracle_sees_the_deadlines(tmp_path):
    import json

    from benchmarks.run import main

    out = tmp_path / "study"
    assert main(["--preset", "battery8-deadlines-tiny", "--agent", "qtable", "oracle",
                 "--extractor", "tree", "--seeds", "0", "--quiet", "--out", str(out)]) == 0
    cells = out / "cells/battery8-deadlines-tiny"
    rates = {}
    for agent in ("qtable", "oracle"):
        metrics = json.loads((cells / f"{agent}/tree/seed0/metrics.json").read_text())
        assert metrics["status"] == "ok"
        rates[agent] = metrics["agent_eval_rescue_rate"]
    assert 0 <= rates["qtable"] <= rates["oracle"] <= 1


def test_episode_pictures_draw_a_world_and_refuse_an_unknown_one(tmp_path, capsys):
    from benchmarks.scripts.episode_pictures import main

    assert main(["--worlds", "thesis", "--episode", "1", "--out", str(tmp_path)]) == 0
    assert (tmp_path / "thesis.png").read_bytes()[:4] == b"\x89PNG"
    assert "held-out episode 1, oracle rescued" in capsys.readouterr().out
    assert main(["--worlds", "thesis9", "--out", str(tmp_path)]) == 2
    assert "worlds must be among thesis, battery8" in capsys.readouterr().err


def test_a_concept_policy_script_scores_a_concept_and_refuses_a_bad_one(capsys):
    from benchmarks.scripts.concept_policies import main

    assert main(["--world", "thesis", "--concept", "survivor_path", "--episodes", "20"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("thesis (rescue reward 4): follow survivor_path, else charge: rescue 0.")
    assert main(["--world", "thesis", "--concept", "none", "--episodes", "5", "--planner",
                 "--reward-rescue", "20"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[0].startswith("thesis (rescue reward 20): charge only: rescue 0.")
    assert out[1].startswith("thesis (rescue reward 20): planner: rescue 0.")
    assert main(["--concept", "bump"]) == 2
    assert "--concept among survivor_path, charger_path, affordable_path" in \
        capsys.readouterr().err
    assert main(["--variant", "deadlines", "--planner"]) == 2
    assert "the planner does not model deadlines" in capsys.readouterr().err
    assert main(["--reward-rescue", "inf"]) == 2
    assert "--reward-rescue: reward_rescue must be a number" in capsys.readouterr().err


def test_the_city_reward_puts_one_more_rescue_above_every_cost_an_episode_can_have():
    import numpy as np

    from dzenv.env import DisasterZoneEnv
    from dzenv.evaluate import eval_seed
    from dzenv.rollout import rollout
    from dzenv.worlds import episode_cost_bound, rescue_first

    city = world("city16")
    bound = episode_cost_bound(city.max_battery, city.max_steps)
    assert city.reward_rescue == bound + 1 == rescue_first(24, 80)["reward_rescue"]
    # Random play bumps, runs flat and dawdles: the dearest episodes there are. What they cost
    # beside their rescues stays within the bound, so no cost outweighs a rescue.
    rng = np.random.default_rng(0)
    ro = rollout(lambda: DisasterZoneEnv(**city.kwargs()), [eval_seed(0, i) for i in range(40)],
                 lambda states: rng.integers(0, 4, len(states)), n_parallel=40)
    costs = ro.returns - city.reward_rescue * ro.rescued
    assert (costs < 0).all() and (costs >= -bound).all() and ro.rescued.sum() > 0


def test_under_the_city_reward_charging_alone_earns_less_than_the_rescue_planner():
    # The +50 of ``aligned`` got this the wrong way round on the city: charging alone out-earned
    # the rescue planner (return -217.2 against -404.7 on 100 held-out layouts of seed 0).
    from agents.base import make_agent
    from benchmarks.scripts.concept_policies import concept_policy
    from dzenv.evaluate import evaluate_agent, evaluate_policy

    city = world("city16")
    for cfg, planner_wins in ((city, True), (city.replace(reward_rescue=50.0), False)):
        charge = evaluate_policy(concept_policy(cfg, None), cfg, 12, 0)
        plan = evaluate_agent(make_agent("planner", cfg), cfg, 12, 0)
        assert plan["rescue_rate"] > charge["rescue_rate"] + 0.5
        assert (plan["mean_return"] > charge["mean_return"]) == planner_wins
