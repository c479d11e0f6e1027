"""The thesis-listing setup: corner start, no step limit, full KMeans, and the collapse they
produce (issue 12). Small budgets: the whole file runs in seconds."""

from __future__ import annotations

import json

import numpy as np
import pytest

import dzenv
from agents import make_agent
from benchmarks.config import HarnessError, resolve
from benchmarks.run import main
from dzenv.config import EnvConfig
from dzenv.evaluate import evaluate_policy
from dzenv.rollout import ROLLOUT_CAP, episode_cap, rollout, run_episodes
from dzenv.world import EMPTY, sample_layout
from extractors import make_extractor
from extractors.experience import collect_experience

# The thesis's 4x4 setup under its rules, with the start its Figure 5.3 suggests.
LISTING = EnvConfig(size=4, n_obstacles=5, n_survivors=4, n_chargers=2, max_battery=20,
                    max_steps=None, rules="thesis", start="corner")
LIMITED = LISTING.replace(max_steps=100)
# A charger on the border: bumping the wall from it charges +3 a step under thesis rules, so
# a policy that goes there and pushes against the wall never ends an episode by itself.
CAMP = "A C .\n. . .\n. S ."


def _camper(states):
    # Right from the start cell onto the charger, then Up into the border for ever.
    return np.where(states.cols == 0, 3, 0).astype(np.int64)


def _trained(cfg, episodes, seed=0):
    agent = make_agent("qtable", cfg, seed=seed, faithful=True)
    agent.learn(episodes)
    return agent


@pytest.fixture(scope="module")
def tables():
    return {"none": _trained(LISTING, 2_000), "limit": _trained(LIMITED, 2_000)}


def test_corner_start_puts_agent_at_origin_and_nothing_there():
    env = dzenv.make(LISTING)
    for seed in range(200):
        obs, _ = env.reset(seed=seed)
        assert tuple(obs["agent"]) == (0, 0)
        assert obs["grid"][0, 0] == EMPTY
    rng = np.random.default_rng(0)
    for _ in range(200):
        grid, row, col = sample_layout(rng, 4, 4, 5, 4, 2, True)
        assert (row, col) == (0, 0) and grid[0, 0] == EMPTY
        assert (grid != EMPTY).sum() == 11


def test_no_step_limit_rollouts_stop_at_the_cap():
    cfg = EnvConfig(layout=CAMP, max_steps=None, rules="thesis", max_battery=5)
    assert episode_cap(cfg) == ROLLOUT_CAP
    ro = rollout(lambda: dzenv.make(cfg), [0, 1], _camper)
    assert ro.lengths.tolist() == [ROLLOUT_CAP, ROLLOUT_CAP]
    assert not ro.terminated.any()
    # Camping pays ever more: the battery (and with it the reward) grows 3 a step.
    assert ro.final_battery.tolist() == [5 + 3 * ROLLOUT_CAP] * 2
    assert rollout(lambda: dzenv.make(cfg), [0], _camper, max_episode_steps=7).lengths[0] == 7
    assert evaluate_policy(_camper, cfg, n_episodes=3, max_episode_steps=50)["mean_length"] == 50
    assert evaluate_policy(_camper, cfg, n_episodes=2)["mean_length"] == ROLLOUT_CAP
    one = run_episodes(cfg, lambda obs, steps: 3 if obs["agent"][1] == 0 else 0, 1, seed=0,
                       max_episode_steps=12)
    assert one["steps"].tolist() == [12]
    # With a step limit the environment's own limit is the cap.
    assert episode_cap(cfg.replace(max_steps=30)) == 30
    limited = rollout(lambda: dzenv.make(cfg.replace(max_steps=30)), [0], _camper)
    assert limited.lengths.tolist() == [30]
    with pytest.raises(ValueError, match="max_episode_steps"):
        rollout(lambda: dzenv.make(cfg), [0], _camper, max_episode_steps=0)


def test_without_step_limit_q_values_grow_without_bound(tables):
    agent = _trained(LISTING, 300)
    early = np.abs(agent.table_q_values()).max()
    late = np.abs(tables["none"].table_q_values()).max()
    limited = np.abs(tables["limit"].table_q_values()).max()
    # Charger camping: the longer the episodes may run, the larger the battery and the
    # reward of every further step; a step limit bounds both.
    assert late > 2 * early
    assert late > 10 * limited


def test_then_full_kmeans_yields_one_dominant_cluster(tables):
    shares = {}
    for name, agent in tables.items():
        cfg = agent.env_config
        exp = collect_experience(agent, cfg, n_episodes=5, seed=0)
        ext = make_extractor("kmeans", full=True, normalise="max", minibatch_threshold=1000)
        rules = ext.fit(exp).rules_
        assert rules.meta["algorithm"] == "KMeans"
        sizes = np.array([len(r.states) for r in rules.body])
        shares[name] = sizes.max() / sizes.sum()
    assert shares["none"] > 0.98
    assert shares["limit"] < 0.8


def test_preset_resolves_without_step_limit():
    cfg = resolve("thesis-listing", [], ["qtable"], ["kmeans"])
    assert cfg.env["max_steps"] is None and cfg.env["start"] == "corner"
    assert cfg.extractors["kmeans"]["full"] is True
    assert cfg.validator["order"] == "thesis"
    again = resolve("thesis", ["env.max_steps=none"], ["qtable"], ["kmeans"])
    assert again.env["max_steps"] is None
    with pytest.raises(HarnessError, match="max_steps"):
        resolve("thesis", ['env.max_steps="forever"'], ["qtable"], ["kmeans"])


def test_preset_runs_end_to_end_on_a_small_budget(tmp_path):
    args = ["--preset", "thesis-listing", "--agent", "qtable", "--extractor", "kmeans",
            "--quiet", "--out", str(tmp_path),
            "--set", "agents.qtable.budget=1500", "--set", "experience.n_episodes=5",
            "--set", "validator.n_heldout_episodes=5", "--set", "validator.n_policy_episodes=5"]
    assert main(args) == 0
    cell = tmp_path / "cells/thesis-listing/qtable/kmeans/seed0"
    metrics = json.loads((cell / "metrics.json").read_text())
    config = json.loads((cell / "config.json").read_text())
    assert config["settings"]["env"]["max_steps"] is None
    assert metrics["status"] == "ok" and metrics["n_rules"] >= 1
    for key in ("valid_pct", "obstacle_pct", "static_pct"):
        assert metrics[key] == metrics[f"{key}_thesis_order"]
    total = sum(metrics[f"{k}_obstacle_first"] for k in ("valid_pct", "obstacle_pct",
                                                           "static_pct"))
    assert total == pytest.approx(100.0)
    assert 0 < metrics["largest_rule_share"] <= 1
    rules = json.loads((cell / "rules.json").read_text())
    assert rules["meta"]["algorithm"] == "KMeans"
