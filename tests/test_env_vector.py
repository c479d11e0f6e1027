"""The egocentric view and the compiled vector env: step for step equal to SB3's DummyVecEnv of
ordinary environments, and one encoder for the wrapper and StateBatch."""

import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from stable_baselines3.common.vec_env import DummyVecEnv

import dzenv
from agents.sb3_vec import DisasterZoneVecEnv
from dzenv.batch import StateBatch
from dzenv.config import EnvConfig
from dzenv.env import DisasterZoneEnv
from dzenv.wrappers import EgocentricObservation, egocentric_size, egocentric_states

TINY = EnvConfig(size=3, n_obstacles=1, n_survivors=2, n_chargers=1, max_battery=6,
                 max_steps=20)


def dummy(cfg, n, **view):
    return DummyVecEnv([lambda: EgocentricObservation(DisasterZoneEnv(**cfg.kwargs()), **view)
                        for _ in range(n)])


def assert_same_steps(cfg, n, n_steps, seed=3, **view):
    ref, vec = dummy(cfg, n, **view), DisasterZoneVecEnv(cfg, n, infos="full", **view)
    ref.seed(seed)
    vec.seed(seed)
    np.testing.assert_array_equal(ref.reset(), vec.reset())
    rng = np.random.default_rng(seed)
    n_done = 0
    for t in range(n_steps):
        actions = rng.integers(0, 4, n)
        o1, r1, d1, i1 = ref.step(actions)
        o2, r2, d2, i2 = vec.step(actions)
        np.testing.assert_array_equal(o1, o2, err_msg=f"step {t}")
        np.testing.assert_array_equal(r1, r2)
        np.testing.assert_array_equal(d1, d2)
        assert r1.dtype == r2.dtype and d1.dtype == d2.dtype
        for a, b in zip(i1, i2, strict=True):
            b = dict(b)
            assert ("episode" in b) == ("terminal_observation" in a)
            b.pop("episode", None)
            ta, tb = a.pop("terminal_observation", None), b.pop("terminal_observation", None)
            assert a == b
            assert (ta is None) == (tb is None)
            if ta is not None:
                np.testing.assert_array_equal(ta, tb)
        n_done += int(d1.sum())
    return n_done


@pytest.mark.parametrize("rules", ["v1", "thesis"])
def test_vector_env_equals_dummy_vec_env_step_for_step(rules):
    cfg = TINY.replace(rules=rules, reward_move=-1.5, reward_obstacle=-7.0, reward_rescue=20.0)
    n_done = assert_same_steps(cfg, 6, 700, time_scalar=True, time_levels=3)
    assert n_done > 100  # auto-resets (terminations and truncations) were exercised


@pytest.mark.parametrize("rules", ["v1", "thesis"])
def test_vector_env_equals_dummy_vec_env_on_thesis_sizes(rules):
    assert_same_steps(EnvConfig(rules=rules, start="corner"), 4, 500, seed=11)


def test_vector_env_equals_dummy_without_step_limit_and_on_a_fixed_layout():
    assert_same_steps(TINY.replace(max_steps=None), 3, 300, time_scalar=True, time_levels=2)
    layout = "A . S\nX C .\nS . ."
    assert_same_steps(EnvConfig(layout=layout, max_battery=6, max_steps=15), 3, 200)


def test_lean_infos_carry_episode_stats_and_agree_with_full_ones():
    full, lean = (DisasterZoneVecEnv(TINY, 5, infos=m) for m in ("full", "episode"))
    full.seed(1)
    lean.seed(1)
    full.reset()
    lean.reset()
    rng = np.random.default_rng(0)
    returns = np.zeros(5)
    n_episodes = 0
    for _ in range(400):
        actions = rng.integers(0, 4, 5)
        o1, r1, d1, i1 = full.step(actions)
        o2, r2, d2, i2 = lean.step(actions)
        np.testing.assert_array_equal(o1, o2)
        np.testing.assert_array_equal(r1, r2)
        np.testing.assert_array_equal(d1, d2)
        returns += r2
        for i in range(5):
            if not d2[i]:
                assert i2[i] == {}
                continue
            ep = i2[i]["episode"]
            assert ep == {**i1[i]["episode"], "t": ep["t"]}
            assert ep["r"] == pytest.approx(returns[i], rel=1e-5)
            assert ep["l"] == i1[i]["steps"]
            assert ep["survivors"] - ep["rescued"] == i1[i]["survivors_left"] \
                == i2[i]["survivors_left"]
            assert ep["battery_out"] == (i1[i]["battery"] <= 0)
            assert i2[i]["TimeLimit.truncated"] == i1[i]["TimeLimit.truncated"]
            returns[i] = 0.0
            n_episodes += 1
    assert n_episodes > 50


def test_same_seed_same_worlds_and_seed_none_differs():
    def run(seed):
        env = DisasterZoneVecEnv(TINY, 4)
        env.seed(seed)
        obs = [env.reset()]
        for a in np.random.default_rng(0).integers(0, 4, (50, 4)):
            obs.append(env.step(a)[0])
        return np.array(obs)

    np.testing.assert_array_equal(run(5), run(5))
    assert not np.array_equal(run(5), run(6))


def test_wrapper_observation_equals_the_encoder_on_state_batches():
    for rules in ("v1", "thesis"):
        cfg = EnvConfig(rules=rules, max_battery=7)
        view = {"radius": 2, "time_scalar": True, "time_levels": 4}
        base = DisasterZoneEnv(**cfg.kwargs())
        env = EgocentricObservation(base, **view)
        rng = np.random.default_rng(0)
        got, raw, steps = [], [], []
        for ep in range(15):
            obs, _ = env.reset(seed=ep)
            done = False
            while not done:
                got.append(obs)
                raw.append(base._obs())
                steps.append(base.steps_taken)
                obs, _, term, trunc, _ = env.step(int(rng.integers(4)))
                done = term or trunc
        batch = StateBatch.from_observations(raw, steps=steps)
        want = egocentric_states(batch, max_battery=7, max_steps=100, **view)
        np.testing.assert_array_equal(np.array(got), want)
        assert all(env.observation_space.contains(o) for o in got)
        assert want.shape[1] == egocentric_size(2, 7, 100, True, 4)


def test_egocentric_layout_planes_battery_and_time():
    # A (0,0), obstacle right of it, survivor below, charger diagonal; radius 1: 3x3 window.
    batch = StateBatch.from_maps(["A X\nS C"], batteries=[3])
    batch.steps[:] = 5
    obs = egocentric_states(batch, radius=1, max_battery=4, max_steps=10, time_scalar=True,
                            time_levels=2)[0]
    planes = obs[:36].reshape(4, 3, 3)
    np.testing.assert_array_equal(planes[0], [[0, 0, 0], [0, 0, 1], [0, 0, 0]])  # obstacle
    np.testing.assert_array_equal(planes[1], [[0, 0, 0], [0, 0, 0], [0, 1, 0]])  # survivor
    np.testing.assert_array_equal(planes[2], [[0, 0, 0], [0, 0, 0], [0, 0, 1]])  # charger
    np.testing.assert_array_equal(planes[3], [[1, 1, 1], [1, 0, 0], [1, 0, 0]])  # off-grid
    np.testing.assert_array_equal(obs[36:41], [0, 0, 0, 1, 0])  # battery 3 of 0..4
    assert obs[41] == pytest.approx(0.75)
    assert obs[42] == pytest.approx(0.5)  # 5 of 10 steps left
    np.testing.assert_array_equal(obs[43:], [0, 1])
    # Unknown steps read as 0, unknown battery as full; no step limit, no time features.
    unknown = StateBatch.from_maps(["A X\nS C"], batteries=[-1])
    obs = egocentric_states(unknown, 1, 4, 10, time_scalar=True)[0]
    assert obs[40] == 1 and obs[41] == 1 and obs[42] == 1
    assert egocentric_states(unknown, 1, 4, None, True, 3).shape == (1, 42)


@pytest.mark.filterwarnings("ignore:.*different from the unwrapped")
def test_wrapper_passes_gymnasium_checker_and_make_builds_it():
    env = dzenv.make(view="egocentric", rules="thesis")
    assert isinstance(env, EgocentricObservation)
    check_env(env.unwrapped)
    check_env(EgocentricObservation(DisasterZoneEnv(rules="thesis"), time_scalar=True,
                                    time_levels=2), skip_render_check=True)


def test_bad_arguments():
    with pytest.raises(ValueError, match="n_envs"):
        DisasterZoneVecEnv(TINY, 0)
    with pytest.raises(ValueError, match="infos"):
        DisasterZoneVecEnv(TINY, 2, infos="some")
    with pytest.raises(ValueError, match="radius"):
        EgocentricObservation(DisasterZoneEnv(), radius=0)
    with pytest.raises(ValueError, match="time_levels"):
        DisasterZoneVecEnv(TINY, 2, time_levels=-1)
    env = DisasterZoneVecEnv(TINY, 2)
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.array([0, 1]))
    env.reset()
    with pytest.raises(ValueError, match="actions"):
        env.step(np.array([0, 4]))
