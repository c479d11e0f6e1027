"""Observation views, state keys, StateBatch, and get_state/set_state."""

import numpy as np
import pytest

import dzenv
from dzenv.batch import StateBatch
from dzenv.env import DisasterZoneEnv, DZState
from dzenv.features import FEATURES, describe
from dzenv.keys import key_space_size, unpack_key
from dzenv.layout import parse_map
from dzenv.wrappers import FlatObservation, StateKeyObservation, SymbolicObservation

UP, DOWN, LEFT, RIGHT = 0, 1, 2, 3


def sym_env(layout, **kwargs):
    return SymbolicObservation(DisasterZoneEnv(layout=layout, **kwargs))


# --- symbolic view -------------------------------------------------------------------------
def test_symbolic_view_declares_names_and_labels():
    env = SymbolicObservation(DisasterZoneEnv())
    assert env.feature_names == ("up", "down", "left", "right", "here", "survivor", "charger",
                                 "battery", "survivor_path", "charger_path")
    assert len(env.value_labels) == len(env.feature_names)
    assert list(env.observation_space.nvec) == [len(v) for v in env.value_labels]
    for labels in env.value_labels[:4]:
        assert set(labels) == {"empty", "obstacle", "survivor", "charger", "wall"}
    for labels in env.value_labels[5:7]:
        assert {"none", "here", "up", "down", "left", "right"} == set(labels)
    assert set(env.value_labels[7]) == {"critical", "low", "medium", "high"}


def test_symbolic_features_by_hand():
    #  . X .
    #  S A C       agent at (1, 1)
    #  . . .
    env = sym_env(". X .\nS A C\n. . .")
    obs, _ = env.reset(seed=0)
    d = describe(obs)
    assert d == {"up": "obstacle", "down": "empty", "left": "survivor", "right": "charger",
                 "here": "empty", "survivor": "left", "charger": "right", "battery": "high",
                 "survivor_path": "left", "charger_path": "right"}


def test_symbolic_walls_here_and_directions():
    # agent in the corner (0, 0): walls up and left; the survivor two rows down and two
    # columns right is a tie of the axes, which reads vertical ("down")
    env = sym_env("A . C\n. . .\n. . S")
    obs, _ = env.reset(seed=0)
    d = describe(obs)
    assert (d["up"], d["left"], d["down"], d["right"]) == ("wall", "wall", "empty", "empty")
    assert d["survivor"] == "down" and d["charger"] == "right"
    # standing on the charger: here = charger, charger direction = here
    env.unwrapped.set_state(DZState(env.unwrapped.get_state().grid, (0, 2), 20))
    d = describe(env.observation(env.unwrapped._obs()))
    assert d["here"] == "charger" and d["charger"] == "here" and d["right"] == "wall"


def test_nearest_survivor_wins_and_longer_axis_names_it():
    # survivors at (0, 3) (distance 1 + 3 = 4) and (3, 0) (distance 2 + 0 = 2) from (1, 0)
    env = sym_env(". . . S\nA . . .\n. . . .\nS . . .")
    obs, _ = env.reset(seed=0)
    assert describe(obs)["survivor"] == "down"
    # no chargers at all, and no survivors once set so: direction "none"
    assert describe(obs)["charger"] == "none"
    env.unwrapped.set_state(DZState(np.zeros((4, 4), np.int8), (1, 0), 20))
    assert describe(env.observation(env.unwrapped._obs()))["survivor"] == "none"


@pytest.mark.parametrize(
    # max_battery 20: critical <= 5 (a quarter), low <= 10, medium <= 15, high above
    "battery, level",
    [(0, "critical"), (1, "critical"), (5, "critical"), (6, "low"), (10, "low"),
     (11, "medium"), (15, "medium"), (16, "high"), (20, "high")],
)
def test_battery_levels(battery, level):
    env = sym_env("A S")
    env.reset(seed=0)
    env.unwrapped.set_state(DZState(np.array([[0, 2]], np.int8), (0, 0), battery))
    assert describe(env.observation(env.unwrapped._obs()))["battery"] == level


def test_thesis_overcharged_battery_reads_high():
    env = sym_env("C S\n. A", rules="thesis", max_battery=4)
    env.reset(seed=0)
    env.unwrapped.set_state(DZState(env.unwrapped.get_state().grid, (0, 0), 4))
    obs, *_ = env.step(UP)  # bump on the charger: 4 + 3 = 7 > max_battery
    assert describe(obs)["battery"] == "high"
    assert env.observation_space.contains(obs)


@pytest.mark.parametrize("rules", ["v1", "thesis"])
def test_symbolic_values_stay_in_range_on_random_play(rules):
    env = SymbolicObservation(DisasterZoneEnv(rules=rules, size=5, n_obstacles=8))
    rng = np.random.default_rng(0)
    obs, _ = env.reset(seed=0)
    for _ in range(500):
        assert env.observation_space.contains(obs)
        obs, _, term, trunc, _ = env.step(int(rng.integers(4)))
        if term or trunc:
            obs, _ = env.reset()


# --- flat view -----------------------------------------------------------------------------
@pytest.mark.parametrize("rules", ["v1", "thesis"])
def test_flat_view_is_one_hot_consistent(rules):
    env = FlatObservation(DisasterZoneEnv(rules=rules, max_battery=6))
    base = env.unwrapped
    rng = np.random.default_rng(1)
    obs, _ = env.reset(seed=1)
    for _ in range(300):
        s = base.get_state()
        n = s.grid.size
        cells = obs[: 4 * n].reshape(n, 4)
        assert np.all(cells.sum(axis=1) == 1)
        assert np.array_equal(cells.argmax(axis=1), s.grid.ravel())
        agent = obs[4 * n : 5 * n]
        assert agent.sum() == 1 and agent.argmax() == s.agent_pos[0] * 4 + s.agent_pos[1]
        battery = obs[5 * n : -1]
        assert battery.sum() == 1 and battery.argmax() == min(s.battery, 6)
        assert obs[-1] == pytest.approx(s.battery / 6)
        assert env.observation_space.contains(obs)
        obs, _, term, trunc, _ = env.step(int(rng.integers(4)))
        if term or trunc:
            obs, _ = env.reset()


# --- state key -----------------------------------------------------------------------------
@pytest.mark.parametrize("with_battery", [True, False])
@pytest.mark.parametrize("rules", ["v1", "thesis"])
def test_state_key_round_trips(rules, with_battery):
    env = StateKeyObservation(DisasterZoneEnv(rules=rules), with_battery=with_battery)
    base = env.unwrapped
    cfg = base.config
    rng = np.random.default_rng(2)
    key, _ = env.reset(seed=2)
    seen = {}
    for _ in range(300):
        s = base.get_state()
        assert env.observation_space.contains(key)
        grid, row, col, battery = unpack_key(key, cfg.n_rows, cfg.n_cols, env.n_battery)
        assert np.array_equal(grid, s.grid) and (row, col) == s.agent_pos
        assert battery == (s.battery if with_battery else -1)
        # a key stands for one state only
        state_id = (s.grid.tobytes(), s.agent_pos, s.battery if with_battery else None)
        assert seen.setdefault(key, state_id) == state_id
        key, _, term, trunc, _ = env.step(int(rng.integers(4)))
        if term or trunc:
            key, _ = env.reset()


def test_key_space_refuses_grids_too_big_for_int64():
    assert key_space_size(4, 4, 21) == 4**16 * 16 * 21
    with pytest.raises(ValueError, match="int64"):
        key_space_size(6, 6, 1)
    with pytest.raises(ValueError, match="int64"):
        StateKeyObservation(DisasterZoneEnv(size=6))


# --- StateBatch ----------------------------------------------------------------------------
@pytest.mark.parametrize("rules", ["v1", "thesis"])
def test_state_batch_matches_the_wrappers(rules):
    base = DisasterZoneEnv(rules=rules, max_battery=8)
    flat, sym = FlatObservation(base), SymbolicObservation(base)
    key = StateKeyObservation(base)
    cfg = base.config
    rng = np.random.default_rng(3)
    observations = [base.reset(seed=3)[0]]
    for _ in range(200):
        obs, _, term, trunc, _ = base.step(int(rng.integers(4)))
        observations.append(obs)
        if term or trunc:
            observations.append(base.reset()[0])
    batch = StateBatch.from_observations(observations)
    assert len(batch) == len(observations)
    assert np.array_equal(batch.symbolic(8), np.stack([sym.observation(o) for o in observations]))
    assert np.array_equal(batch.flat(8), np.stack([flat.observation(o) for o in observations]))
    keys = batch.keys(key.n_battery)
    assert keys.tolist() == [key.observation(o) for o in observations]
    back = StateBatch.from_keys(keys, cfg.n_rows, cfg.n_cols, key.n_battery)
    for f in ("grids", "rows", "cols", "batteries"):
        assert np.array_equal(getattr(back, f), getattr(batch, f))
    for i in (0, len(batch) - 1):
        o = batch.observation(i)
        assert all(np.array_equal(o[k], observations[i][k]) for k in o)


def test_state_batch_unknown_battery_reads_as_full():
    grid, (r, c) = parse_map("A S\n. C")
    unknown = StateBatch(grid[None], [r], [c], [-1])
    full = StateBatch(grid[None], [r], [c], [20])
    assert np.array_equal(unknown.symbolic(20), full.symbolic(20))
    assert np.array_equal(unknown.flat(20), full.flat(20))
    # a key without battery does not see it either way
    assert unknown.keys(1).tolist() == full.keys(1).tolist()


def test_empty_state_batch():
    empty = StateBatch(np.zeros((0, 4, 4), np.int8), [], [], [])
    assert len(empty) == 0
    assert empty.flat(20).shape == (0, 4 * 16 + 16 + 21 + 1)
    assert empty.symbolic(20).shape == (0, len(FEATURES))
    with pytest.raises(ValueError, match="same length"):
        StateBatch(np.zeros((2, 4, 4), np.int8), [0], [0, 1], [1, 2])


# --- get_state / set_state -----------------------------------------------------------------
def test_get_state_before_reset():
    with pytest.raises(RuntimeError, match="reset"):
        DisasterZoneEnv().get_state()


def test_set_get_round_trip_and_copies():
    env = DisasterZoneEnv()
    env.reset(seed=0)
    grid, _ = parse_map("A S . C\n. X . .\n. . C .\nX . . S")
    state = DZState(grid, (2, 3), 7, 12)
    env.set_state(state)
    got = env.get_state()
    assert np.array_equal(got.grid, grid)
    assert (got.agent_pos, got.battery, got.steps) == ((2, 3), 7, 12)
    grid[0, 1] = 0  # the caller's array is not the env's
    got.grid[0, 3] = 0  # nor is the returned one
    again = env.get_state()
    assert again.grid[0, 1] == 2 and again.grid[0, 3] == 3


@pytest.mark.parametrize(
    "rules, expected",
    [
        # v1: blocked, stays on the charger: 6 + 3 = 9; reward -3 - (10 - 9) = -4
        ("v1", ((2, 2), 9, -4.0)),
        # thesis: steps off the charger onto the obstacle: 6 - 1 = 5; -3 - (10 - 5) = -8
        ("thesis", ((2, 3), 5, -8.0)),
    ],
)
def test_action_from_a_set_state(rules, expected):
    env = DisasterZoneEnv(rules=rules, max_battery=10, max_steps=50)
    env.reset(seed=0)
    grid, _ = parse_map(". . . .\n. . . .\n. . C X\nS . A .")
    # on the obstacle at (2, 3), one step before the limit; Left enters the charger (2, 2):
    # 7 + 3 = 10 under both rules (at the cap); reward -2 - (10 - 10) = -2
    env.set_state(DZState(grid, (2, 3), 7, 49))
    _, r, term, trunc, info = env.step(LEFT)
    assert (info["agent_pos"], info["battery"], r) == ((2, 2), 10, -2.0)
    assert trunc and not term
    # a fresh situation: on the charger, Right into the obstacle
    env.set_state(DZState(grid, (2, 2), 6, 0))
    _, r, term, trunc, info = env.step(RIGHT)
    assert info["hit_obstacle"] and not term and not trunc
    assert (info["agent_pos"], info["battery"], r) == expected


@pytest.mark.parametrize(
    "state, message",
    [
        (DZState(np.zeros((3, 3), np.int8), (0, 0), 5), "grid shape"),
        (DZState(np.full((4, 4), 4, np.int8), (0, 0), 5), "grid codes"),
        (DZState(np.zeros((4, 4), np.int8), (4, 0), 5), "off the grid"),
        (DZState(np.zeros((4, 4), np.int8), (0, -1), 5), "off the grid"),
        (DZState(np.zeros((4, 4), np.int8), (0, 0), -1), "battery must lie in 0..20"),
        (DZState(np.zeros((4, 4), np.int8), (0, 0), 21), "battery must lie in 0..20"),
        (DZState(np.zeros((4, 4), np.int8), (0, 0), 5, -3), "steps must be at least 0"),
    ],
)
def test_bad_set_state(state, message):
    env = DisasterZoneEnv()
    env.reset(seed=0)
    with pytest.raises(ValueError, match=message):
        env.set_state(state)


def test_set_state_updates_survivor_count_and_termination():
    env = DisasterZoneEnv(max_battery=10)
    env.reset(seed=0)
    grid = np.zeros((4, 4), np.int8)
    grid[0, 1] = 2
    env.set_state(DZState(grid, (0, 0), 10))
    _, r, term, _, info = env.step(RIGHT)
    # the one survivor: rescued, episode over; reward 4 - (10 - 9) = 3
    assert info["survivors_left"] == 0 and term and r == 3.0


def test_make_views_are_the_wrappers():
    assert isinstance(dzenv.make(view="symbolic"), SymbolicObservation)
    assert isinstance(dzenv.make(view="flat"), FlatObservation)
    assert isinstance(dzenv.make(view="key"), StateKeyObservation)
