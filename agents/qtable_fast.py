"""The tabular Q-learner compiled with numba: the environment's own rules inside one loop.

The Q-table is an open-addressing hash table on int64 keys: packed states (``dzenv.keys``) or
feature codes (``dzenv.features.feature_code``), as the learner's view says:

- ``slots``: int32[2**b], -1 for empty, else an index into the dense arrays below;
- ``keys``: int64[capacity] and ``vals``: float64[capacity, 4], filled in insertion order.

Slots cost 4 bytes each, so the table can stay at most half full (short probe sequences) for
little memory; the dense arrays hold 40 bytes per state and are reserved once with ``np.empty``
for the whole run. Pages of an ``np.empty`` array are only committed when first written, and the
dense arrays fill front to back, so an over-sized reservation costs address space, not memory:
growing by copying would double the peak instead (tens of millions of states under v1).

The episode is ``dzenv.episode``'s (``reset_episode``, ``step_episode``), the very functions
``DisasterZoneEnv.reset/step`` call, and the loop draws exploration as
``agents.tabular.q_learning`` does, so that one ``np.random.Generator`` gives the same stream of
layouts and actions in both (``tests/test_agents_qtable.py`` checks the two produce the same
table).

``train`` takes its inputs in named groups (``dzenv.episode.World``, ``Learner``, ``Table``,
``Curve``, ``Rates``), built by keyword, so that two swapped constants cannot slip through as
they could in one long list.
"""

from __future__ import annotations

from collections import namedtuple

import numpy as np
from numba import njit

from dzenv.concepts import key_vector
from dzenv.episode import (
    EP_BATTERY,
    EP_COL,
    EP_DEADLINES,
    EP_ROW,
    EP_STEPS,
    ep_length,
    make_trace,
    record_step,
    rescued_of,
    reset_episode,
    step_draw,
    step_episode,
)
from dzenv.features import N_FEATURES, feature_code, symbolic_features
from dzenv.keys import pack_key
from dzenv.world import SURVIVOR

MAX_LOAD = 0.5
_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
# Dense reservations above this many states are not made up front (about 5 GiB of addresses).
MAX_RESERVE = 1 << 27
VIEW_STATE, VIEW_FEATURES = 0, 1

# The learner's constants (epsilon and alpha travel apart, in ``Rates``: they decay).
# ``radix``: the feature code's weights (``dzenv.features.feature_radix``; feature view only).
# ``lam``: 0 for one-step Q-learning, updated at every step; above 0 the episode's steps are
# updated at its end, backwards, towards Peng's lambda-return (see ``_lambda_updates``).
Learner = namedtuple("Learner", "key_view n_battery radix faithful zero_rows alpha gamma "
                                "epsilon_decay epsilon_min alpha_decay alpha_min lam",
                     defaults=(0.0,))
# The hash table (see above); ``train`` returns a new one.
Table = namedtuple("Table", "slots keys vals count shift")
# One row per episode: return, survivors rescued, steps, battery ran out.
Curve = namedtuple("Curve", "returns rescued steps battery_out")
# The rates that decay per episode, carried from one ``train`` call to the next.
Rates = namedtuple("Rates", "epsilon alpha")


@njit(cache=True)
def _slot_of(slots, keys, key, shift):
    """Position in ``slots`` holding ``key``, or the empty position where it would go."""
    mask = slots.size - 1
    pos = np.int64((np.uint64(key) * _GOLDEN) >> np.uint64(shift))
    while True:
        idx = slots[pos]
        if idx < 0 or keys[idx] == key:
            return pos
        pos = (pos + 1) & mask


@njit(cache=True)
def find(slots, keys, key, shift):
    """Dense index of ``key``, or -1."""
    return slots[_slot_of(slots, keys, key, shift)]


@njit(cache=True)
def _rehash(keys, count, n_slots):
    shift = 64 - int(np.log2(n_slots))
    slots = np.full(n_slots, -1, dtype=np.int32)
    for i in range(count):
        slots[_slot_of(slots, keys, keys[i], shift)] = i
    return slots, shift


@njit(cache=True)
def _insert(slots, keys, vals, count, shift, key):
    """Add ``key`` (absent) with zero Q-values at dense index ``count``; the caller has made
    sure there is room (``_room``), so no array is replaced here."""
    keys[count] = key
    vals[count, :] = 0.0
    slots[_slot_of(slots, keys, key, shift)] = count
    return count


@njit(cache=True)
def build(keys, vals, count):
    """A slot array for the first ``count`` dense entries (keys must be distinct)."""
    n_slots = 16
    while count > MAX_LOAD * n_slots:
        n_slots *= 2
    return _rehash(keys, count, n_slots)


@njit(cache=True)
def lookup_many(slots, keys, vals, shift, query):
    """Q-vectors of ``query`` keys; zeros for keys not in the table (the learner's Q init)."""
    out = np.zeros((query.size, vals.shape[1]))
    for i in range(query.size):
        idx = find(slots, keys, query[i], shift)
        if idx >= 0:
            out[i] = vals[idx]
    return out


@njit(cache=True)
def _argmax4(vals, idx):
    if idx < 0:
        return 0
    best = 0
    for a in range(1, 4):
        if vals[idx, a] > vals[idx, best]:
            best = a
    return best


@njit(cache=True)
def _max4(vals, idx):
    if idx < 0:
        return 0.0
    m = vals[idx, 0]
    for a in range(1, 4):
        if vals[idx, a] > m:
            m = vals[idx, a]
    return m


@njit(cache=True)
def _state_key(world, learner, grid_code, row, col, battery, grid, steps, deadlines):
    n_cols = grid.shape[1]
    if learner.key_view == VIEW_FEATURES:
        b = min(battery, world.battery_cap)
        # A radix longer than the rules' vocabulary keys on concepts too (dzenv.concepts).
        if learner.radix.size > N_FEATURES:
            return feature_code(key_vector(grid, row, col, b, world.max_battery, steps,
                                           world.step_limit, deadlines), learner.radix)
        return feature_code(symbolic_features(grid, row, col, b, world.max_battery),
                            learner.radix)
    b = 0 if learner.n_battery == 1 else min(battery, world.battery_cap)
    return (grid_code * grid.size + row * n_cols + col) * learner.n_battery + b


# ``_run``'s in-flight episode, kept in int64 arrays while the table grows: these slots, and
# the episode kernel's counters (``dzenv.episode``) in ``ep``.
_EP, _ACTIVE, _GRID_CODE, _KEY, _IDX, _LEN = range(6)
_DONE, _GROW = 0, 1
# A step inserts at most two rows (the updated one, and with ``zero_rows`` the acted-on one).
_PER_STEP = 2


@njit(cache=True)
def _lambda_updates(vals, learner, alpha, moves, rewards, n, last_idx, terminated):
    """Update the episode's ``n`` steps (``moves``: their rows and actions), last first,
    towards Peng's lambda-return G_t = r_t + gamma ((1 - lam) max Q(s_t+1) + lam G_t+1): it
    bootstraps from the next state's greedy value as one-step Q-learning does and from the rest
    of the episode as Monte Carlo does. A key that merges states (the feature view) makes the
    next row's value an average over states the agent may not be in; the longer return leans
    on it less. ``last_idx``: the row after the last step (-1 when absent)."""
    gamma, lam = learner.gamma, learner.lam
    nxt = 0.0 if terminated else _max4(vals, last_idx)
    g = nxt
    for t in range(n - 1, -1, -1):
        idx, action = moves[0, t], moves[1, t]
        g = rewards[t] + gamma * ((1.0 - lam) * nxt + lam * g)
        vals[idx, action] += alpha * (g - vals[idx, action])
        nxt = _max4(vals, idx)


@njit(cache=True)
def _run(rng, n_episodes, world, learner, slots, keys, vals, meta, episode, ep, rates, grid,
         curve, trace, moves, rewards):
    """The training loop proper. It never replaces an array: when the table could fill up
    within the next step it saves the episode in flight to ``episode`` and returns ``_GROW``,
    and ``train`` makes room (see ``_grown_slots``) and calls it again, so the loop itself
    holds no growth code. ``meta`` is ``[count, shift]``, ``rates`` ``[epsilon, alpha, the
    episode's return so far]``; ``moves`` and ``rewards`` hold the episode's steps so far when
    ``learner.lam`` defers its updates to its end.
    """
    n_cols = grid.shape[1]
    count, shift = meta[0], meta[1]
    limit = min(keys.size, np.int64(MAX_LOAD * slots.size))
    faithful = learner.faithful
    gamma = learner.gamma
    epsilon, alpha = rates[0], rates[1]
    n_done = episode[_EP]
    # A call per step costs a third of the loop's time (measured): make it only when recording.
    tracing = trace.actions.size > 0
    deferred = learner.lam > 0.0 and not faithful
    while n_done < n_episodes:
        if episode[_ACTIVE]:
            grid_code, key, idx = episode[_GRID_CODE], episode[_KEY], episode[_IDX]
            total, n_moves = rates[2], episode[_LEN]
        else:
            reset_episode(world, rng, grid, ep)
            total, n_moves = 0.0, 0
            # The grid's part of the packed key (``dzenv.keys.pack_key``), kept up to date as
            # survivors are rescued instead of re-packing every cell at every step.
            grid_code = pack_key(grid, 0, 0, 0, 1) // grid.size
            key = _state_key(world, learner, grid_code, ep[EP_ROW], ep[EP_COL], ep[EP_BATTERY],
                             grid, ep[EP_STEPS], ep[EP_DEADLINES:])
            idx = find(slots, keys, key, shift)
        while True:
            if count + _PER_STEP > limit:
                episode[_EP], episode[_ACTIVE] = n_done, 1
                episode[_GRID_CODE], episode[_KEY], episode[_IDX] = grid_code, key, idx
                episode[_LEN] = n_moves
                meta[0] = count
                rates[0], rates[1], rates[2] = epsilon, alpha, total
                return _GROW
            if rng.random() < epsilon:
                action = rng.integers(0, 4)
            else:
                if idx < 0 and learner.zero_rows:
                    # The listing's _get_q stored a zero row for a state it acted greedily on.
                    idx = _insert(slots, keys, vals, count, shift, key)
                    count += 1
                action = _argmax4(vals, idx)
            reward, terminated, truncated, hit, rescued = step_episode(
                world, grid, ep, action, step_draw(world, rng))
            if tracing:
                record_step(trace, ep, action, reward, terminated, truncated, hit, rescued)
            row, col = ep[EP_ROW], ep[EP_COL]
            if rescued:
                grid_code -= np.int64(SURVIVOR) << np.int64(2 * (row * n_cols + col))
            total += reward
            key2 = _state_key(world, learner, grid_code, row, col, ep[EP_BATTERY], grid,
                              ep[EP_STEPS], ep[EP_DEADLINES:])
            if faithful:
                # The listing updates the post-step state's row, bootstrapping from that row too.
                idx2 = find(slots, keys, key2, shift)
                if idx2 < 0:
                    idx2 = _insert(slots, keys, vals, count, shift, key2)
                    count += 1
                target = reward if terminated else reward + gamma * _max4(vals, idx2)
                vals[idx2, action] += alpha * (target - vals[idx2, action])
            elif deferred:
                if idx < 0:
                    idx = _insert(slots, keys, vals, count, shift, key)
                    count += 1
                moves[0, n_moves], moves[1, n_moves] = idx, action
                rewards[n_moves] = reward
                n_moves += 1
                idx2 = find(slots, keys, key2, shift)
            else:
                idx2 = -1
                boot = 0.0
                if not terminated:
                    idx2 = find(slots, keys, key2, shift)
                    boot = _max4(vals, idx2)
                if idx < 0:
                    idx = _insert(slots, keys, vals, count, shift, key)
                    count += 1
                    if key2 == key:
                        idx2 = idx
                vals[idx, action] += alpha * (reward + gamma * boot - vals[idx, action])
            key, idx = key2, idx2
            if terminated or truncated:
                if deferred:
                    _lambda_updates(vals, learner, alpha, moves, rewards, n_moves, idx2,
                                    terminated)
                break
        episode[_ACTIVE] = 0
        curve.returns[n_done] = total
        curve.rescued[n_done] = rescued_of(ep)
        curve.steps[n_done] = ep[EP_STEPS]
        curve.battery_out[n_done] = ep[EP_BATTERY] <= 0
        epsilon = max(learner.epsilon_min, epsilon * learner.epsilon_decay)
        alpha = max(learner.alpha_min, alpha * learner.alpha_decay)
        n_done += 1
    episode[_EP] = n_done
    meta[0] = count
    rates[0], rates[1] = epsilon, alpha
    return _DONE


def _grown_slots(n_slots, count, episodes_done, n_episodes):
    """The next slot-array size: room for the rows the run will likely hold by its end (new rows
    per episode so far, times the episodes left), between 2 and 8 times the current size.
    Doubling alone meant about twenty rehashes of a growing table in the thesis's run; a table
    sized for the whole run from the start trained 10-20% faster. The layout of the slots
    changes nothing else."""
    expect = count + 1.1 * count / max(episodes_done, 1) * (n_episodes - episodes_done)
    grown = 2 * n_slots
    while grown < 8 * n_slots and MAX_LOAD * grown < expect:
        grown *= 2
    return grown


def train(rng, n_episodes, world, learner, table, curve, rates, trace=None):
    """Run ``n_episodes`` of epsilon-greedy Q-learning; curve rows go to ``curve``'s arrays.

    ``world``, ``learner``, ``table``, ``curve``, ``rates`` are the named groups above;
    ``trace`` (``dzenv.episode.Trace``, optional) records the first steps played. Returns
    ``(table, rates)``: the new ``Table`` and the ``Rates`` to carry on with.
    """
    trace = make_trace(0) if trace is None else trace
    slots, keys, vals, count, shift = table
    meta = np.array([count, shift], dtype=np.int64)
    episode = np.zeros(6, dtype=np.int64)
    # Room for one episode's steps when updates wait for its end (a step limit bounds it; the
    # compiled loop checks no bounds, so an unbounded episode must not get here).
    if learner.lam > 0.0 and world.step_limit <= 0:
        raise ValueError(f"lam {learner.lam} needs a step limit; the world has none")
    room = world.step_limit if learner.lam > 0.0 else 0
    moves, rewards = np.zeros((2, room), np.int64), np.zeros(room)
    ep = np.zeros(ep_length(*world.fixed_grid.shape), dtype=np.int64)
    state = np.array([rates.epsilon, rates.alpha, 0.0])
    grid = np.empty_like(world.fixed_grid)
    while _run(rng, n_episodes, world, learner, slots, keys, vals, meta, episode, ep, state,
               grid, curve, trace, moves, rewards) == _GROW:
        count = int(meta[0])
        if count + _PER_STEP > keys.size:
            size = max(2 * keys.size, count + _PER_STEP, 16)
            new_keys, new_vals = np.empty(size, np.int64), np.empty((size, vals.shape[1]))
            new_keys[:count], new_vals[:count] = keys[:count], vals[:count]
            keys, vals = new_keys, new_vals
        if count + _PER_STEP > MAX_LOAD * slots.size:
            slots, meta[1] = _rehash(keys, count, _grown_slots(
                slots.size, count, int(episode[_EP]), n_episodes))
    return Table(slots, keys, vals, int(meta[0]), int(meta[1])), \
        Rates(float(state[0]), float(state[1]))
