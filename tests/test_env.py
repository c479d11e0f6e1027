"""The environment's public face: registration, checkers, seeding, validation, rendering."""

import warnings

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import dzenv
from dzenv.env import DisasterZoneEnv
from dzenv.world import CHARGER, EMPTY, OBSTACLE, SURVIVOR, sample_layout

RULES = ["v1", "thesis"]
VIEWS = [None, "flat", "symbolic", "key"]


# --- registration and make -----------------------------------------------------------------
@pytest.mark.parametrize("env_id", ["DisasterZone-v0", "dzenv:DisasterZone-v0"])
def test_gymnasium_make_with_kwargs(env_id):
    env = gymnasium.make(env_id, size=5, n_obstacles=3, rules="thesis", max_steps=7)
    cfg = env.unwrapped.config
    assert (cfg.n_rows, cfg.n_cols, cfg.n_obstacles, cfg.thesis, cfg.max_steps) == (
        5, 5, 3, True, 7)
    obs, info = env.reset(seed=0)
    assert obs["grid"].shape == (5, 5)
    assert set(info) >= {"agent_pos", "battery", "survivors_left", "hit_obstacle", "rescued"}


def test_defaults_match_the_thesis_setup():
    cfg = DisasterZoneEnv().config
    assert (cfg.size, cfg.n_obstacles, cfg.n_survivors, cfg.n_chargers, cfg.max_battery,
            cfg.max_steps, cfg.rules, cfg.layout) == (4, 5, 4, 2, 20, 100, "v1", None)


def test_dzenv_make_routes_kwargs():
    # Config fields build the config; everything else (render_mode) goes to gymnasium.make.
    env = dzenv.make(size=3, n_obstacles=1, n_survivors=1, n_chargers=1, render_mode="ansi")
    env.reset(seed=0)
    assert env.unwrapped.config.size == 3 and isinstance(env.render(), str)
    env = dzenv.make(dzenv.EnvConfig(max_battery=7), view="flat", rules="thesis")
    assert env.unwrapped.config.max_battery == 7 and env.unwrapped.config.thesis
    with pytest.raises(ValueError, match="view must be one of"):
        dzenv.make(view="pixels")


# --- checkers ------------------------------------------------------------------------------
# Warnings the checkers always give here, by design: a view is a wrapper, and the base grid
# is a 2-D Box that SB3 would like flattened (that is what the flat view is for).
EXPECTED_WARNINGS = ("different from the unwrapped version", "unconventional shape")


@pytest.mark.parametrize("rules", RULES)
@pytest.mark.parametrize("view", VIEWS)
def test_gymnasium_and_sb3_checkers_pass(rules, view):
    render_mode = "rgb_array" if view is None else "ansi"
    env = dzenv.make(view=view, rules=rules, render_mode=render_mode)
    target = env.unwrapped if view is None else env
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        gym_check_env(target, skip_render_check=False)
        sb3_check_env(target, warn=True)
    unexpected = [str(w.message) for w in caught
                  if not any(e in str(w.message) for e in EXPECTED_WARNINGS)]
    assert unexpected == []


@pytest.mark.filterwarnings("ignore::UserWarning")
def test_sb3_dqn_trains_on_the_flat_view():
    from stable_baselines3 import DQN

    env = dzenv.make(view="flat")
    model = DQN("MlpPolicy", env, learning_starts=32, buffer_size=256, batch_size=16,
                train_freq=4, seed=0, device="cpu")
    model.learn(total_timesteps=128)
    action, _ = model.predict(env.reset(seed=0)[0], deterministic=True)
    assert env.action_space.contains(int(action))


# --- seeding -------------------------------------------------------------------------------
def _trajectory(seed, n=60):
    env = DisasterZoneEnv()
    obs, _ = env.reset(seed=seed)
    actions = np.random.default_rng(seed).integers(0, 4, n)
    out = [(obs["grid"].tobytes(), tuple(obs["agent"]), int(obs["battery"][0]))]
    for a in actions:
        obs, r, term, trunc, _ = env.step(int(a))
        out.append((obs["grid"].tobytes(), tuple(obs["agent"]), int(obs["battery"][0]), r,
                    term, trunc))
        if term or trunc:
            obs, _ = env.reset()  # unseeded: continues the seeded stream
            out.append((obs["grid"].tobytes(), tuple(obs["agent"])))
    return out


def test_same_seed_same_layouts_and_trajectories():
    assert _trajectory(7) == _trajectory(7)


def test_different_seeds_differ():
    starts = set()
    for seed in range(30):
        obs, _ = DisasterZoneEnv().reset(seed=seed)
        starts.add((obs["grid"].tobytes(), tuple(obs["agent"])))
    # 30 draws from C(16,5)*C(11,4)*C(7,2)*5 layouts: a collision would be astonishing
    assert len(starts) == 30
    assert _trajectory(1) != _trajectory(2)


def test_unseeded_resets_continue_the_stream():
    a, b = DisasterZoneEnv(), DisasterZoneEnv()
    a.reset(seed=3)
    b.reset(seed=3)
    grids = [(a.reset()[0]["grid"].tobytes(), b.reset()[0]["grid"].tobytes()) for _ in range(5)]
    assert all(x == y for x, y in grids)
    assert len({x for x, _ in grids}) > 1  # and the layouts do change from reset to reset


def test_fixed_layout_ignores_the_seed():
    layout = "A S . C\n. X . .\n. . C .\nX . . S"
    env = DisasterZoneEnv(layout=layout)
    for seed in (0, 1, 2):
        obs, info = env.reset(seed=seed)
        assert dzenv.format_grid(obs["grid"], tuple(obs["agent"])) == layout
        assert info["survivors_left"] == 2
    cfg = env.config
    assert (cfg.n_rows, cfg.n_cols, cfg.n_obstacles, cfg.n_survivors, cfg.n_chargers) == (
        4, 4, 2, 2, 2)


def test_non_square_layout():
    env = DisasterZoneEnv(layout="A . S\nC X .")
    obs, _ = env.reset(seed=0)
    assert obs["grid"].shape == (2, 3)
    assert env.observation_space.contains(obs)


def test_sampled_layouts_have_the_counts_and_a_free_agent_cell():
    env = DisasterZoneEnv(size=5, n_obstacles=6, n_survivors=3, n_chargers=2)
    for seed in range(50):
        obs, info = env.reset(seed=seed)
        g = obs["grid"]
        assert [(g == k).sum() for k in (OBSTACLE, SURVIVOR, CHARGER)] == [6, 3, 2]
        assert g[tuple(obs["agent"])] == EMPTY
        assert info["survivors_left"] == 3


def test_placement_is_uniform_over_cells():
    # 3x3, one of each element: every cell should host each kind (and the agent) ~1/9 of the
    # time. 9000 seeded draws: the expected count is 1000, sd ~31; 150 is ~5 sd.
    rng = np.random.default_rng(0)
    counts = np.zeros((5, 9))
    for _ in range(9000):
        grid, r, c = sample_layout(rng, 3, 3, 1, 1, 1)
        flat = grid.ravel()
        for kind in (OBSTACLE, SURVIVOR, CHARGER):
            counts[kind, np.flatnonzero(flat == kind)[0]] += 1
        counts[4, r * 3 + c] += 1
    assert np.abs(counts[1:] - 1000).max() < 150


# --- bad input -----------------------------------------------------------------------------
@pytest.mark.parametrize(
    "kwargs, message",
    [
        (dict(size=3, n_obstacles=5, n_survivors=3, n_chargers=1), "need 10 cells.*3x3 grid has 9"),
        (dict(size=1), "size must be an integer in 2..32, got 1"),
        (dict(size=4.0), "size must be an integer"),
        (dict(size=True), "size must be an integer"),
        (dict(n_obstacles=-1), "n_obstacles must be an integer >= 0"),
        (dict(n_survivors=0), "n_survivors must be an integer >= 1"),
        (dict(n_chargers=-2), "n_chargers must be an integer >= 0"),
        (dict(max_battery=0), "max_battery must be an integer in 1..10000"),
        (dict(max_battery=-5), "max_battery must be an integer in 1..10000"),
        (dict(max_steps=0), "max_steps must be an integer in 1..1000000 or null"),
        (dict(rules="v2"), "rules must be one of v1, thesis; got 'v2'"),
        (dict(rules=None), "rules must be one of"),
        (dict(layout="A S\n. . ."), "row 2 has 3 cells, row 1 has 2"),
        (dict(layout="A Q\n. S"), "unknown symbol 'Q'"),
        (dict(layout="A  S"), "unknown symbol ''"),
        (dict(layout="S .\n. C"), "exactly one agent 'A', found 0"),
        (dict(layout="A A\nS ."), "exactly one agent 'A', found 2"),
        (dict(layout="A .\nC X"), "at least one survivor"),
        (dict(layout=""), "layout is empty"),
        (dict(layout=42), "layout must be a map string"),
        (dict(render_mode="human"), "render_mode must be None, 'ansi' or 'rgb_array'"),
    ],
)
def test_bad_kwargs_name_the_problem(kwargs, message):
    with pytest.raises(ValueError, match=message):
        DisasterZoneEnv(**kwargs)


def test_bad_kwargs_through_gymnasium_make():
    with pytest.raises(ValueError, match="rules must be one of"):
        gymnasium.make("DisasterZone-v0", rules="faithful")


@pytest.mark.parametrize("action", [4, -1, "0", 1.5, None, np.int64(7)])
def test_bad_action(action):
    env = DisasterZoneEnv()
    env.reset(seed=0)
    with pytest.raises(ValueError, match="action must be 0 Up, 1 Down, 2 Left or 3 Right"):
        env.step(action)


def test_numpy_integer_actions_are_accepted():
    env = DisasterZoneEnv()
    env.reset(seed=0)
    for a in (np.int64(0), np.int32(1), np.array(2)):
        env.step(a)


def test_step_before_reset():
    with pytest.raises(RuntimeError, match="reset"):
        DisasterZoneEnv().step(0)


# --- rendering -----------------------------------------------------------------------------
def test_ansi_render_shows_symbols_battery_and_survivors():
    env = DisasterZoneEnv(layout="A S . C\n. X . .\n. . C .\nX . . S", render_mode="ansi",
                          max_battery=20)
    env.reset(seed=0)
    assert env.render() == ("A S . C\n. X . .\n. . C .\nX . . S\n"
                            "battery 20/20  survivors left 2\n")
    env.step(3)  # Right: rescue at (0, 1), battery 19
    assert env.render() == (". A . C\n. X . .\n. . C .\nX . . S\n"
                            "battery 19/20  survivors left 1\n")


def test_no_render_mode_renders_nothing():
    env = DisasterZoneEnv()
    env.reset(seed=0)
    assert env.render() is None


def test_rgb_render_tells_the_kinds_apart():
    env = DisasterZoneEnv(layout="A X\nS C", render_mode="rgb_array")
    env.reset(seed=0)
    img = env.render()
    assert img.dtype == np.uint8 and img.ndim == 3 and img.shape[2] == 3
    cell = img.shape[1] // 2  # two columns
    assert img.shape[0] > 2 * cell  # room for the battery bar below the grid

    def colour(r, c, inset=3):  # near a cell's corner: off the agent's marker
        return tuple(img[r * cell + inset, c * cell + inset])

    def centre(r, c):
        return tuple(img[r * cell + cell // 2, c * cell + cell // 2])

    empty, obstacle, survivor, charger = colour(0, 0), colour(0, 1), colour(1, 0), colour(1, 1)
    assert len({empty, obstacle, survivor, charger, centre(0, 0)}) == 5  # the agent too
    env.step(1)  # Down: rescue at (1, 0), the agent now stands there
    img = env.render()
    assert colour(1, 0) == empty and centre(1, 0) != empty
    assert centre(0, 0) == empty


# --- the speed benchmark runs (its figures are for humans, not for asserts) ----------------
def test_env_speed_benchmark_prints_three_paths(capsys):
    from benchmarks.scripts.env_speed import main

    main(["--steps", "300", "--fast-steps", "3000", "--rules", "thesis"])
    out = capsys.readouterr().out
    assert "rules=thesis" in out
    assert out.count("steps/s") == 3
    with pytest.raises(SystemExit) as exc:
        main(["--size", "1"])
    assert exc.value.code == 2
