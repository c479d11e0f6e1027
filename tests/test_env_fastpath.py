"""The compiled rules against their pure-Python originals, and the env against both.

``dzenv.world`` holds the rules once, compiled by numba; the env and every fast path call the
compiled versions. Numba and CPython disagree about integer widths and promotion (int8 grids,
NumPy 2 scalar rules), so the same random trajectories are run through ``.py_func`` too and
must match value for value.
"""

import numpy as np
import pytest

from dzenv.env import DisasterZoneEnv
from dzenv.features import symbolic_features
from dzenv.keys import pack_key, unpack_key
from dzenv.world import DEFAULT_REWARDS, count_survivors, is_terminal, sample_layout, step_world

N_CONFIGS = 60
STEPS_PER_CONFIG = 200  # 60 * 200 * 2 rule sets = 24,000 steps over hundreds of layouts
EPISODE_LIMIT = 40  # the raw functions know no max_steps; cut episodes like the env does


def _random_config(rng, max_size=6):
    size = int(rng.integers(2, max_size + 1))
    cells = size * size
    n_survivors = int(rng.integers(1, max(2, cells // 3)))
    n_obstacles = int(rng.integers(0, cells - n_survivors))
    n_chargers = int(rng.integers(0, cells - n_survivors - n_obstacles))
    return size, n_obstacles, n_survivors, n_chargers, int(rng.integers(1, 21))


@pytest.mark.parametrize("thesis", [False, True])
def test_compiled_and_python_rules_agree(thesis):
    meta = np.random.default_rng(int(thesis))
    n_layouts = 0
    for config_i in range(N_CONFIGS):
        size, n_obs, n_surv, n_chg, max_battery = _random_config(meta)
        # Two generators from one seed: each implementation must consume the stream alike.
        rng_c, rng_p = np.random.default_rng(config_i), np.random.default_rng(config_i)
        t = EPISODE_LIMIT  # forces a reset before the first step
        for _ in range(STEPS_PER_CONFIG):
            if t == EPISODE_LIMIT:
                gc, rc, cc = sample_layout(rng_c, size, size, n_obs, n_surv, n_chg)
                gp, rp, cp = sample_layout.py_func(rng_p, size, size, n_obs, n_surv, n_chg)
                assert gc.dtype == gp.dtype == np.int8
                assert np.array_equal(gc, gp) and (rc, cc) == (rp, cp)
                bc = bp = max_battery
                left, t = n_surv, 0
                n_layouts += 1
            a = int(meta.integers(4))
            out_c = step_world(gc, rc, cc, bc, a, max_battery, thesis, DEFAULT_REWARDS)
            out_p = step_world.py_func(gp, rp, cp, bp, a, max_battery, thesis,
                                         DEFAULT_REWARDS)
            assert [int(v) for v in out_c[:3]] == [int(v) for v in out_p[:3]]
            assert float(out_c[3]) == float(out_p[3])
            assert bool(out_c[4]) == bool(out_p[4]) and bool(out_c[5]) == bool(out_p[5])
            assert np.array_equal(gc, gp)
            rc, cc, bc = out_c[:3]
            rp, cp, bp = out_p[:3]
            left -= int(out_c[5])
            assert count_survivors(gc) == count_survivors.py_func(gp) == left
            done = is_terminal(left, bc)
            assert done == is_terminal.py_func(left, bp)
            t = EPISODE_LIMIT if done else t + 1
    assert n_layouts > 300


@pytest.mark.parametrize("n_battery", [1, 21, 321])
def test_keys_and_features_agree_with_python(n_battery):
    rng = np.random.default_rng(n_battery)
    for seed in range(200):
        size, n_obs, n_surv, n_chg, _ = _random_config(rng, max_size=5)  # keys: <= 25 cells
        grid, r, c = sample_layout(np.random.default_rng(seed), size, size, n_obs, n_surv, n_chg)
        battery = int(rng.integers(0, n_battery))
        kc = pack_key(grid, r, c, battery, n_battery)
        kp = pack_key.py_func(grid, r, c, battery, n_battery)
        assert int(kc) == int(kp)
        gc, *rest_c = unpack_key(kc, size, size, n_battery)
        gp, *rest_p = unpack_key.py_func(int(kp), size, size, n_battery)
        assert np.array_equal(gc, grid) and np.array_equal(gp, grid)
        assert [int(v) for v in rest_c] == [int(v) for v in rest_p] == [
            r, c, battery if n_battery > 1 else -1]
        assert np.array_equal(symbolic_features(grid, r, c, battery, 20),
                              symbolic_features.py_func(grid, r, c, battery, 20))


@pytest.mark.parametrize("rules", ["v1", "thesis"])
def test_env_equals_a_pure_python_replay(rules):
    # The Gymnasium shell (seeding, survivor count, flags, truncation) against a loop of the
    # pure-Python rules fed the same generator and actions.
    thesis = rules == "thesis"
    for seed in range(15):
        env = DisasterZoneEnv(rules=rules, max_steps=30, max_battery=12)
        obs, _ = env.reset(seed=seed)
        rng = np.random.default_rng(seed)  # what gymnasium seeds np_random with
        grid, r, c = sample_layout.py_func(rng, 4, 4, 5, 4, 2)
        assert np.array_equal(obs["grid"], grid) and tuple(obs["agent"]) == (r, c)
        battery, left, steps = 12, 4, 0
        actions = np.random.default_rng(1000 + seed).integers(0, 4, 200)
        for a in actions:
            obs, reward, terminated, truncated, info = env.step(int(a))
            r, c, battery, want_reward, hit, rescued = step_world.py_func(
                grid, r, c, battery, int(a), 12, thesis, DEFAULT_REWARDS)
            left -= int(rescued)
            steps += 1
            assert np.array_equal(obs["grid"], grid)
            assert info["agent_pos"] == (int(r), int(c)) and info["battery"] == int(battery)
            assert reward == want_reward
            assert (info["hit_obstacle"], info["rescued"]) == (bool(hit), bool(rescued))
            assert terminated == (left == 0 or battery <= 0)
            assert truncated == (steps >= 30)
            if terminated or truncated:
                obs, _ = env.reset()
                grid, r, c = sample_layout.py_func(rng, 4, 4, 5, 4, 2)
                assert np.array_equal(obs["grid"], grid) and tuple(obs["agent"]) == (r, c)
                battery, left, steps = 12, 4, 0
