"""Hand-computed transitions on map strings, clause by clause, under both rule sets.

Every expected number is worked out in a comment from the issue's rules, never by calling the
code under test. ``max_battery=10`` throughout keeps the penalty arithmetic small:
penalty = 10 - battery after the step.
"""

import numpy as np
import pytest

from dzenv.world import CHARGER, EMPTY, OBSTACLE, SURVIVOR

UP, DOWN, LEFT, RIGHT = 0, 1, 2, 3
BOTH = pytest.mark.parametrize("rules", ["v1", "thesis"])

OPEN = """\
. . .
. A .
. . S"""


def step(env, action):
    obs, reward, terminated, truncated, info = env.step(action)
    return reward, terminated, truncated, info


@BOTH
@pytest.mark.parametrize(
    "action, target", [(UP, (0, 1)), (DOWN, (2, 1)), (LEFT, (1, 0)), (RIGHT, (1, 2))]
)
def test_action_order_is_up_down_left_right(map_env, rules, action, target):
    env = map_env(OPEN, rules, max_battery=10)
    reward, terminated, truncated, info = step(env, action)
    assert info["agent_pos"] == target
    # empty cell: battery 10 -> 9; reward -2 - (10 - 9) = -3
    assert info["battery"] == 9
    assert reward == -3.0
    assert not info["hit_obstacle"] and not info["rescued"]
    assert not terminated and not truncated


@BOTH
def test_move_cost_and_low_battery_penalty(map_env, rules):
    env = map_env(OPEN, rules, max_battery=20, battery=10)
    reward, *_, info = step(env, LEFT)
    # battery 10 -> 9; reward -2 - (20 - 9) = -13
    assert info["battery"] == 9
    assert reward == -13.0


@BOTH
@pytest.mark.parametrize("action", [UP, LEFT])
def test_border_bump_enters_own_cell(map_env, rules, action):
    env = map_env("A .\n. S", rules, max_battery=10)
    reward, terminated, _, info = step(env, action)
    # off the grid: stays at (0, 0), an empty cell, so an ordinary step
    # battery 10 -> 9; reward -2 - (10 - 9) = -3; no obstacle hit
    assert info["agent_pos"] == (0, 0)
    assert info["battery"] == 9
    assert reward == -3.0
    assert not info["hit_obstacle"] and not terminated


def test_v1_obstacle_blocks_and_costs(map_env):
    env = map_env("A X\nS .", "v1", max_battery=10)
    reward, *_, info = step(env, RIGHT)
    # blocked: stays at (0, 0); battery 10 -> 9; reward -3 - (10 - 9) = -4
    assert info["agent_pos"] == (0, 0)
    assert info["hit_obstacle"] and not info["rescued"]
    assert info["battery"] == 9
    assert reward == -4.0
    assert env.get_state().grid[0, 1] == OBSTACLE


def test_thesis_walks_onto_obstacle(map_env):
    env = map_env("A X\nS .", "thesis", max_battery=10)
    reward, *_, info = step(env, RIGHT)
    # the listing moves the agent anyway: now at (0, 1) on top of the obstacle, same -3
    # battery 10 -> 9; reward -3 - (10 - 9) = -4
    assert info["agent_pos"] == (0, 1)
    assert info["hit_obstacle"]
    assert info["battery"] == 9
    assert reward == -4.0
    assert env.get_state().grid[0, 1] == OBSTACLE  # the obstacle stays put underneath


def test_thesis_obstacle_to_obstacle_and_border_bump_on_obstacle(map_env):
    env = map_env("A X X\nS . .", "thesis", max_battery=10, pos=(0, 1), battery=5)
    reward, *_, info = step(env, RIGHT)
    # from an obstacle onto the next obstacle: moves to (0, 2)
    # battery 5 -> 4; reward -3 - (10 - 4) = -9
    assert info["agent_pos"] == (0, 2) and info["hit_obstacle"]
    assert info["battery"] == 4 and reward == -9.0
    reward, *_, info = step(env, UP)
    # border bump while standing on an obstacle = entering the obstacle again
    # battery 4 -> 3; reward -3 - (10 - 3) = -10
    assert info["agent_pos"] == (0, 2) and info["hit_obstacle"]
    assert info["battery"] == 3 and reward == -10.0


@BOTH
def test_rescue_rewards_and_empties_the_cell(map_env, rules):
    env = map_env("A S\n. S", rules, max_battery=10, battery=9)
    reward, terminated, _, info = step(env, RIGHT)
    # +4 (the listing's max(5 - int(1.0), 1) is 4 too); battery 9 -> 8
    # reward 4 - (10 - 8) = 2
    assert info["rescued"] and not info["hit_obstacle"]
    assert info["agent_pos"] == (0, 1)
    assert info["battery"] == 8
    assert reward == 2.0
    assert env.get_state().grid[0, 1] == EMPTY
    assert info["survivors_left"] == 1 and not terminated
    # walking back and forth over the emptied cell is an ordinary move now
    step(env, LEFT)
    reward, *_, info = step(env, RIGHT)
    # battery 8 -> 7 -> 6; reward -2 - (10 - 6) = -6
    assert not info["rescued"] and reward == -6.0


@BOTH
def test_rescuing_the_last_survivor_terminates(map_env, rules):
    env = map_env("A S", rules, max_battery=10)
    reward, terminated, truncated, info = step(env, RIGHT)
    # battery 10 -> 9; reward 4 - (10 - 9) = 3
    assert reward == 3.0
    assert info["survivors_left"] == 0
    assert terminated and not truncated


@BOTH
def test_charging_below_the_cap_is_the_same_in_both(map_env, rules):
    env = map_env("A C\nS .", rules, max_battery=10, battery=5)
    reward, *_, info = step(env, RIGHT)
    # charger: battery 5 + 3 = 8 (below the cap either way); reward -2 - (10 - 8) = -4
    assert info["agent_pos"] == (0, 1)
    assert info["battery"] == 8
    assert reward == -4.0
    assert env.get_state().grid[0, 1] == CHARGER  # chargers are not used up


def test_v1_charging_is_capped(map_env):
    env = map_env("A C\nS .", "v1", max_battery=10, battery=9)
    reward, *_, info = step(env, RIGHT)
    # 9 + 3 = 12, capped at 10; reward -2 - (10 - 10) = -2
    assert info["battery"] == 10 and reward == -2.0


def test_thesis_overcharge_turns_the_penalty_into_a_bonus(map_env):
    env = map_env("A C\nS .", "thesis", max_battery=10, battery=9)
    reward, *_, info = step(env, RIGHT)
    # 9 + 3 = 12, no cap; reward -2 - (10 - 12) = 0
    assert info["battery"] == 12 and reward == 0.0


@pytest.mark.parametrize(
    "rules, expected",
    [
        # v1: the battery stays at 10, each bump pays -2 - 0 = -2
        ("v1", [(10, -2.0), (10, -2.0), (10, -2.0)]),
        # thesis: battery 10 + 3k after k bumps; reward -2 - (10 - (10 + 3k)) = 3k - 2
        ("thesis", [(13, 1.0), (16, 4.0), (19, 7.0)]),
    ],
)
def test_border_bump_on_a_charger_charges_camping(map_env, rules, expected):
    env = map_env("C .\nA S", rules, max_battery=10, pos=(0, 0))
    for battery, reward in expected:
        r, *_, info = step(env, UP)
        assert info["agent_pos"] == (0, 0)
        assert (info["battery"], r) == (battery, reward)


def test_v1_obstacle_bump_while_on_a_charger_charges(map_env):
    # The spec reads literally: "the agent's cell after the move" is the charger it stayed on.
    env = map_env("A C X\nS . .", "v1", max_battery=10, pos=(0, 1), battery=5)
    reward, *_, info = step(env, RIGHT)
    # blocked, stays on the charger: battery 5 + 3 = 8; reward -3 - (10 - 8) = -5
    assert info["agent_pos"] == (0, 1) and info["hit_obstacle"]
    assert info["battery"] == 8 and reward == -5.0


def test_thesis_obstacle_next_to_a_charger_costs(map_env):
    env = map_env("A C X\nS . .", "thesis", max_battery=10, pos=(0, 1), battery=5)
    reward, *_, info = step(env, RIGHT)
    # moves off the charger onto the obstacle: battery 5 - 1 = 4; reward -3 - (10 - 4) = -9
    assert info["agent_pos"] == (0, 2) and info["hit_obstacle"]
    assert info["battery"] == 4 and reward == -9.0


@BOTH
def test_battery_death_terminates(map_env, rules):
    env = map_env(OPEN, rules, max_battery=10, battery=2)
    reward, terminated, _, info = step(env, LEFT)
    # battery 2 -> 1: still alive; reward -2 - (10 - 1) = -11
    assert info["battery"] == 1 and reward == -11.0 and not terminated
    reward, terminated, truncated, info = step(env, RIGHT)
    # battery 1 -> 0: dead; reward -2 - (10 - 0) = -12
    assert info["battery"] == 0 and reward == -12.0
    assert terminated and not truncated


@BOTH
def test_reaching_a_charger_on_the_last_unit_does_not_die(map_env, rules):
    env = map_env("A C\nS .", rules, max_battery=10, battery=1)
    reward, terminated, _, info = step(env, RIGHT)
    # charger: 1 + 3 = 4; reward -2 - (10 - 4) = -8
    assert info["battery"] == 4 and reward == -8.0 and not terminated


@BOTH
def test_truncation_at_max_steps(map_env, rules):
    env = map_env(OPEN, rules, max_battery=10, max_steps=3)
    flags = [step(env, UP)[1:3] for _ in range(3)]
    # up, then two border bumps: battery 10 -> 7, nobody rescued, so only step 3 (= max_steps)
    # ends the episode, by truncation
    assert flags == [(False, False), (False, False), (False, True)]
    assert env.get_state().steps == 3


@BOTH
def test_termination_and_truncation_together(map_env, rules):
    env = map_env(OPEN, rules, max_battery=10, max_steps=1, battery=1)
    _, terminated, truncated, info = step(env, UP)
    assert info["battery"] == 0
    assert terminated and truncated


@BOTH
def test_walked_trajectory_on_the_issue_map(map_env, rules):
    # The issue's example map, max_battery 20 (the default).
    layout = "A S . C\n. X . .\n. . C .\nX . . S"
    env = map_env(layout, rules)
    # Right: rescue at (0, 1); battery 19; reward 4 - 1 = 3
    # Down: (1, 1) is X. v1: blocked at (0, 1); thesis: onto (1, 1). battery 18; -3 - 2 = -5
    # Down: v1 from (0, 1) hits X again: battery 17; -3 - 3 = -6
    #       thesis from (1, 1) to (2, 1), empty: battery 17; -2 - 3 = -5
    # Right: v1 to (0, 2): battery 16; -2 - 4 = -6
    #        thesis to (2, 2), a charger: battery 20; -2 - 0 = -2
    if rules == "v1":
        expected = [((0, 1), 19, 3.0), ((0, 1), 18, -5.0), ((0, 1), 17, -6.0),
                    ((0, 2), 16, -6.0)]
    else:
        expected = [((0, 1), 19, 3.0), ((1, 1), 18, -5.0), ((2, 1), 17, -5.0),
                    ((2, 2), 20, -2.0)]
    got = []
    for a in (RIGHT, DOWN, DOWN, RIGHT):
        reward, _, _, info = step(env, a)
        got.append((info["agent_pos"], info["battery"], reward))
    assert got == expected
    grid = env.get_state().grid
    assert int((grid == SURVIVOR).sum()) == 1 and grid[0, 1] == EMPTY
    assert np.array_equal(grid == OBSTACLE, np.array(
        [[0, 0, 0, 0], [0, 1, 0, 0], [0, 0, 0, 0], [1, 0, 0, 0]], dtype=bool))
