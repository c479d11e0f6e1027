"""The concepts of ``dzenv.concepts`` against a plain-Python search written from their
definitions, on random layouts (hypothesis), and the Q-table keyed on them."""

from collections import deque

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dzenv.concepts import CONCEPTS, KEY_VOCABULARY, concept_features, key_vector
from dzenv.episode import NO_DEADLINES
from dzenv.features import DIRECTION_LABELS, FEATURES, symbolic_features
from dzenv.world import CHARGER, OBSTACLE, SURVIVOR, sample_layout

MOVES = ((-1, 0), (1, 0), (0, -1), (0, 1))


def distances(grid, start):
    """Path lengths from ``start`` around obstacles, and the first move (Up, Down, Left, Right
    tried in that order) of the first shortest path found to each cell."""
    n_rows, n_cols = grid.shape
    dist, first = {start: 0}, {start: None}
    queue = deque([start])
    while queue:
        r, c = queue.popleft()
        for a, (dr, dc) in enumerate(MOVES):
            nxt = (r + dr, c + dc)
            if not (0 <= nxt[0] < n_rows and 0 <= nxt[1] < n_cols) or nxt in dist \
                    or grid[nxt] == OBSTACLE:
                continue
            dist[nxt] = dist[(r, c)] + 1
            first[nxt] = a if first[(r, c)] is None else first[(r, c)]
            queue.append(nxt)
    order = sorted(dist, key=lambda cell: (dist[cell], list(dist).index(cell)))
    return dist, first, order


def reference(grid, row, col, battery, max_battery, steps=0, step_limit=0, deadlines=None):
    """``deadlines``: {cell: step count} of the survivors that have one."""
    deadlines = deadlines or {}
    n_rows, n_cols = grid.shape
    survivors = [tuple(p) for p in np.argwhere(grid == SURVIVOR)]
    chargers = [tuple(p) for p in np.argwhere(grid == CHARGER)]
    far = float("inf")

    def to_charger(cell):
        dist = distances(grid, cell)[0]
        return min((dist[c] for c in chargers if c in dist), default=far)

    def chain(cell):
        left, cur, total = [s for s in survivors if s != cell], cell, 0
        while True:
            dist = distances(grid, cur)[0]
            reach = [s for s in left if s in dist]
            if not reach:
                return total
            nxt = min(reach, key=lambda s: (dist[s], survivors.index(s)))
            total += dist[nxt]
            left.remove(nxt)
            cur = nxt

    dist, first, order = distances(grid, (row, col))
    affordable, spare_level, safe, urgent, least, reserve, timely, most = 0, 0, 0, 0, far, 0, 0, 0

    def made_after(x, t):
        made, cur, left = 1, x, [s for s in survivors if s != x]
        while True:
            dist_cur = distances(grid, cur)[0]
            ok = [s for s in left if s in dist_cur
                  and (s not in deadlines or t + dist_cur[s] <= deadlines[s])]
            if not ok:
                return made
            nxt = min(ok, key=lambda s: (dist_cur[s], survivors.index(s)))
            t += dist_cur[nxt]
            made += 1
            left.remove(nxt)
            cur = nxt
    for cell in order:
        if grid[cell] != SURVIVOR or dist[cell] > battery:
            continue
        slack = deadlines[cell] - steps - dist[cell] if cell in deadlines else far
        if slack < 0:
            continue
        after = min(to_charger(cell), chain(cell))
        spare = battery - dist[cell] - after
        if spare >= 0 and not affordable:
            affordable = 2 + first[cell]
            spare_level = next(i for i, top in enumerate((0, 2, 5, float("inf")), 1)
                               if spare <= top)
            reserve = int(spare >= (dist[cell] + after) / 5)
        if spare >= 0 and slack < least:
            urgent, least = 2 + first[cell], slack
        if spare >= 0 and deadlines:
            made = made_after(cell, steps + dist[cell])
            if made > most:
                timely, most = 2 + first[cell], made
        if spare >= (dist[cell] + after) / 5 and not safe:
            safe = 2 + first[cell]
    bump = 0
    for a, (dr, dc) in enumerate(MOVES):
        r, c = row + dr, col + dc
        if not (0 <= r < n_rows and 0 <= c < n_cols) or grid[r, c] == OBSTACLE:
            bump = 1 + a
            break
    left, limit = max(step_limit - steps, 0), step_limit  # a quarter or less: "critical"
    time_left = 3 if limit <= 0 else (0 if 4 * left <= limit else 1 if 2 * left <= limit else
                                      2 if 4 * left <= 3 * limit else 3)
    return [affordable, spare_level, int(battery >= max_battery), bump, time_left, safe, urgent,
            reserve, timely if deadlines else affordable]


@st.composite
def states(draw):
    size = draw(st.integers(2, 7))
    cells = size * size
    n_survivors = draw(st.integers(1, max(1, cells // 4)))
    n_obstacles = draw(st.integers(0, cells - 1 - n_survivors))
    n_chargers = draw(st.integers(0, cells - 1 - n_survivors - n_obstacles))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    grid, row, col = sample_layout(rng, size, size, n_obstacles, n_survivors, n_chargers)
    max_battery = draw(st.integers(1, 20))
    step_limit = draw(st.sampled_from([0, 1, 7, 100]))
    steps = draw(st.integers(0, max(step_limit, 5)))
    deadlines = np.zeros(cells, dtype=np.int64)
    if draw(st.booleans()):  # some survivors with deadlines, some of them out of reach
        for cell in np.flatnonzero(grid.ravel() == SURVIVOR):
            deadlines[cell] = draw(st.sampled_from([0, steps + 1, steps + 3, steps + 30]))
    return (grid, int(row), int(col), draw(st.integers(0, max_battery)), max_battery, steps,
            step_limit, deadlines)


@settings(max_examples=300, deadline=None)
@given(states())
def test_concepts_match_their_definitions(state):
    grid, row, col, battery, max_battery, steps, step_limit, deadlines = state
    got = concept_features(grid, row, col, battery, max_battery, steps, step_limit,
                           deadlines).tolist()
    n_cols = grid.shape[1]
    timed = {(int(i) // n_cols, int(i) % n_cols): int(d) for i, d in enumerate(deadlines) if d}
    assert got == reference(grid, row, col, battery, max_battery, steps, step_limit, timed)
    # Without deadlines an empty array and one of zeros read the same.
    if not timed:
        assert got == concept_features(grid, row, col, battery, max_battery, steps, step_limit,
                                       NO_DEADLINES).tolist()
    vector = key_vector(grid, row, col, battery, max_battery, steps, step_limit, deadlines)
    assert vector[:len(FEATURES)].tolist() == symbolic_features(
        grid, row, col, battery, max_battery).tolist()
    assert len(vector) == len(KEY_VOCABULARY)


def test_affordable_path_by_hand():
    from dzenv.layout import parse_map

    grid, (row, col) = parse_map("""
        C S . A S .
        X X X X X X
        . . . . . S""")
    first = DIRECTION_LABELS.index

    def concepts(battery, steps=0, limit=0, deadlines=NO_DEADLINES):
        return concept_features(grid, row, col, battery, 10, steps, limit, deadlines)

    # Right survivor: 1 step, then the chain to the left one (3) beats its charger (4): 4.
    # Left survivor: 2 steps, then its charger (1): 3. The walled-off one never counts.
    assert concepts(4, 0, 0)[0] == first("right")
    assert concepts(3, 0, 0)[0] == first("left")
    assert concepts(2, 0, 0)[0] == first("none")
    grid[0, 4] = 0  # the left one is the last reachable: 2 steps and nothing after
    assert concepts(2, 0, 0)[0] == first("left")
    assert concepts(1, 0, 0)[0] == first("none")
    # battery 10 with the right one needing 4: 6 spare ("6+"); full; Up is the border
    grid[0, 4] = 2
    assert concepts(10, 0, 0)[1:5].tolist() == [4, 1, 1, 3]
    # time left: 30 of 100 steps is "low" (<= 1/2), 10 "critical" (<= 1/4)
    assert concepts(10, 70, 100)[4] == 1
    assert concepts(10, 90, 100)[4] == 0
    assert concepts(5, 0, 0)[1].tolist() == 2  # 1 spare: "1-2"


def test_deadlines_by_hand():
    from dzenv.layout import parse_map

    grid, (row, col) = parse_map("""
        S . A . . S
        . . . . . C""")
    first = DIRECTION_LABELS.index
    deadlines = np.zeros(grid.size, dtype=np.int64)

    def concepts(steps=0):
        return concept_features(grid, row, col, 10, 10, steps, 100, deadlines)

    # No deadlines: the nearer one (left, 2 steps) is affordable and none is urgent.
    assert concepts()[[0, 6]].tolist() == [first("left"), first("none")]
    deadlines[5] = 9  # the right one (3 steps away) waits until step 9: urgent
    assert concepts()[[0, 6]].tolist() == [first("left"), first("right")]
    deadlines[0] = 12  # the left one waits longer: 12 - 2 = 10 to spare against 9 - 3 = 6
    assert concepts()[[0, 6]].tolist() == [first("left"), first("right")]
    # At step 7 the right one (due at 9, 3 steps away) cannot be made: skipped by all.
    assert concepts(7)[[0, 6]].tolist() == [first("left"), first("left")]
    deadlines[0] = 8  # neither can be made from step 7
    assert concepts(7)[[0, 5, 6]].tolist() == [first("none")] * 3


def test_planned_features_are_marked():
    planned = {f.name for f in KEY_VOCABULARY if f.planned}
    assert planned == {"survivor_path", "charger_path", "affordable_path", "spare",
                       "safe_path", "urgent_path", "reserve", "timely_path"}
    assert [f.name for f in CONCEPTS] == ["affordable_path", "spare", "full", "bump",
                                          "time_left", "safe_path", "urgent_path", "reserve",
                                          "timely_path"]


def test_qtable_on_concepts_keys_states_and_round_trips(tmp_path):
    from agents.base import load_agent
    from agents.qtable import QTableAgent
    from dzenv.batch import StateBatch
    from dzenv.config import EnvConfig

    cfg = EnvConfig(size=4, n_obstacles=3, n_survivors=3, n_chargers=1, max_battery=10,
                    max_steps=40)
    names = ["affordable_path", "charger_path", "full", "bump", "time_left"]
    agents = [QTableAgent(cfg, seed=3, key_features=names) for _ in range(2)]
    for a in agents:
        a.learn(300)
    assert np.array_equal(agents[0].table_q_values(), agents[1].table_q_values())
    a = agents[0]
    assert a.key_space == 6 * 6 * 2 * 5 * 4 and 0 < a.n_states <= a.key_space
    rng = np.random.default_rng(0)
    layouts = [sample_layout(rng, 4, 4, 3, 3, 1) for _ in range(200)]
    states = StateBatch(np.array([g for g, _, _ in layouts]), [r for _, r, _ in layouts],
                        [c for _, _, c in layouts], rng.integers(0, 11, 200),
                        rng.integers(0, 41, 200))
    keys = a.state_keys(states)
    one = [a.key_of(states.grids[i], states.rows[i], states.cols[i], states.batteries[i],
                    states.steps[i]) for i in range(len(states))]
    assert keys.tolist() == one
    a.save(tmp_path / "agent")
    back = load_agent(tmp_path / "agent")
    assert np.array_equal(back.action_values(states), a.action_values(states))


def test_two_level_refuses_a_concept_key():
    from agents.two_level import TwoLevelAgent
    from dzenv.config import EnvConfig

    with pytest.raises(ValueError, match="two-level keys its table on the rules' vocabulary"):
        TwoLevelAgent(EnvConfig(), key_features=["affordable_path", "bump"])
