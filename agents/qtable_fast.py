"""The tabular Q-learner compiled with numba: the environment's own rules inside one loop.

The Q-table is an open-addressing hash table on packed int64 state keys (``dzenv.keys``):

- ``slots``: int32[2**b], -1 for empty, else an index into the dense arrays below;
- ``keys``: int64[capacity] and ``vals``: float64[capacity, 4], filled in insertion order.

Slots cost 4 bytes each, so the table can stay at most half full (short probe sequences) for
little memory; the dense arrays hold 40 bytes per state and are reserved once with ``np.empty``
for the whole run. Pages of an ``np.empty`` array are only committed when first written, and the
dense arrays fill front to back, so an over-sized reservation costs address space, not memory:
growing by copying would double the peak instead (tens of millions of states under v1).

The episode loop mirrors ``DisasterZoneEnv.reset/step`` and ``agents.tabular.q_learning`` call for
call, so that one ``np.random.Generator`` gives the same stream of layouts and actions in both
(``tests/test_agents_qtable.py`` checks the two produce the same table).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from dzenv.keys import pack_key
from dzenv.world import count_survivors, is_terminal, sample_layout, step_world

MAX_LOAD = 0.5
_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
# Dense reservations above this many states are not made up front (about 5 GiB of addresses).
MAX_RESERVE = 1 << 27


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
def insert(slots, keys, vals, count, shift, key):
    """Add ``key`` (absent) with zero Q-values.

    Returns ``(index, slots, keys, vals, count, shift)``: the arrays are new ones when they grew.
    """
    if count == keys.size:
        new_keys = np.empty(max(2 * keys.size, 16), dtype=np.int64)
        new_vals = np.empty((new_keys.size, vals.shape[1]), dtype=np.float64)
        new_keys[:count] = keys[:count]
        new_vals[:count] = vals[:count]
        keys, vals = new_keys, new_vals
    keys[count] = key
    vals[count, :] = 0.0
    slots[_slot_of(slots, keys, key, shift)] = count
    count += 1
    if count > MAX_LOAD * slots.size:
        slots, shift = _rehash(keys, count, 2 * slots.size)
    return count - 1, slots, keys, vals, count, shift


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
def train(rng, n_episodes, fixed_grid, fixed_row, fixed_col, use_fixed,
          n_obstacles, n_survivors, n_chargers, max_battery, max_steps, thesis, rewards, corner,
          battery_cap, n_battery, faithful, alpha, gamma, epsilon, epsilon_decay, epsilon_min,
          slots, keys, vals, count, shift, out_return, out_rescued, out_steps, out_battery):
    """Run ``n_episodes`` of epsilon-greedy Q-learning; curve rows go to the ``out_*`` arrays.

    Returns ``(slots, keys, vals, count, shift, epsilon)``, the table and epsilon to carry on.
    """
    n_rows, n_cols = fixed_grid.shape
    for ep in range(n_episodes):
        if use_fixed:
            grid = fixed_grid.copy()
            row, col = fixed_row, fixed_col
        else:
            grid, row, col = sample_layout(rng, n_rows, n_cols, n_obstacles, n_survivors,
                                           n_chargers, corner)
        battery = max_battery
        steps = 0
        left = count_survivors(grid)
        start = left
        total = 0.0
        key = pack_key(grid, row, col, min(battery, battery_cap), n_battery)
        idx = find(slots, keys, key, shift)
        while True:
            if rng.random() < epsilon:
                action = rng.integers(0, 4)
            else:
                action = _argmax4(vals, idx)
            row, col, battery, reward, hit, rescued = step_world(
                grid, row, col, battery, action, max_battery, thesis, rewards)
            steps += 1
            if rescued:
                left -= 1
            total += reward
            terminated = is_terminal(left, battery)
            truncated = steps >= max_steps
            key2 = pack_key(grid, row, col, min(battery, battery_cap), n_battery)
            if faithful:
                # The listing updates the post-step state's row, bootstrapping from that row too.
                idx2 = find(slots, keys, key2, shift)
                if idx2 < 0:
                    idx2, slots, keys, vals, count, shift = insert(slots, keys, vals, count,
                                                                   shift, key2)
                target = reward if terminated else reward + gamma * _max4(vals, idx2)
                vals[idx2, action] += alpha * (target - vals[idx2, action])
            else:
                idx2 = -1
                boot = 0.0
                if not terminated:
                    idx2 = find(slots, keys, key2, shift)
                    boot = _max4(vals, idx2)
                if idx < 0:
                    idx, slots, keys, vals, count, shift = insert(slots, keys, vals, count,
                                                                  shift, key)
                    if key2 == key:
                        idx2 = idx
                vals[idx, action] += alpha * (reward + gamma * boot - vals[idx, action])
            key, idx = key2, idx2
            if terminated or truncated:
                break
        out_return[ep] = total
        out_rescued[ep] = start - left
        out_steps[ep] = steps
        out_battery[ep] = battery <= 0
        epsilon = max(epsilon_min, epsilon * epsilon_decay)
    return slots, keys, vals, count, shift, epsilon
