"""Sun's two-level learner compiled with numba: the whole episode loop in one function.

The bottom level is ``agents.qtable_fast``'s Q-table (its open-addressing hash table and its
update, faithful or not); the top level is RER's rule store (``extractors.rer_core``, its
indexed kernels), passed in as its ``Rules`` arrays. The episode is ``dzenv.episode``'s
(``reset_episode``, ``step_episode``), the functions ``DisasterZoneEnv`` calls.

A step draws exactly what ``agents.two_level_reference`` (the plain-Python loop the tests hold
this one to) draws, in the same order: exploration from ``rng`` (as plain ``qtable``), the top
level's choices from ``top_rng``. ``tests/test_two_level.py`` checks that both give the same
Q-table, rules, curve and generators' states.

Neither the table nor the rule store grows inside the loop: when the next step might not fit,
``_run`` saves the episode in flight and returns ``_GROW``, and ``train`` makes room and calls
it again (``agents.qtable_fast._run``'s pattern).

Boltzmann draws use ``np.exp`` compiled by numba, libm's exp, where ``agents.two_level_reference``
uses NumPy's. They agree on every value tried on this project's machines (x86-64 with AVX2);
NumPy builds for AVX512F compute exp with their own SIMD code, which may differ by an ulp, and a
draw then changes only if the uniform number falls within that ulp of a boundary of the
cumulative weights.
"""

from __future__ import annotations

from collections import namedtuple

import numpy as np
from numba import njit

from agents.qtable_fast import (
    _PER_STEP,
    MAX_LOAD,
    VIEW_FEATURES,
    Table,
    _argmax4,
    _grown_slots,
    _insert,
    _max4,
    _rehash,
    find,
)
from dzenv.episode import (
    EP_BATTERY,
    EP_COL,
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
from extractors.rer_core import M_NOW, N_ACTIONS, _end_episode, _match_into, _needs_room, _observe

# The top level's constants. ``stochastic``: mode "stochastic" (else "weighted"); ``t_pos``
# and ``gamma``: RER's TD test.
Top = namedtuple("Top", "stochastic p_rules temperature w_bottom w_rules t_pos gamma")

# ``_run``'s in-flight episode while it returns for room; ``dzenv.episode``'s counters stay in
# ``ep`` and the state's features in ``x``.
_EP, _ACTIVE, _GRID_CODE, _KEY, _IDX, _N_TOP, _N_STEPS = range(7)
_DONE, _GROW = 0, 1


@njit(cache=True)
def _boltzmann(values, allowed, temperature, rng):
    """NumPy's ``_boltzmann`` of ``agents.two_level_reference``, operation for operation:
    weights exp(v - max v) of v = values / temperature (-inf where not allowed), then the first
    action whose running sum of weights exceeds a uniform draw times their sum."""
    v = np.empty(4)
    for a in range(4):
        v[a] = values[a] / temperature if allowed[a] else -np.inf
    w = np.exp(v - v.max())
    cum = np.empty(4)
    acc = 0.0
    for a in range(4):
        acc += w[a]
        cum[a] = acc
    u = rng.random() * acc  # NumPy sums 4 values left to right too: acc is w.sum()
    i = 0
    while i < 4 and cum[i] <= u:
        i += 1
    return min(i, 3)


@njit(cache=True)
def _choose(s, top, x, vals, idx, top_rng, hit, ratio):
    """Exploitation step: ``(action, 1 if the rules took part else 0)``; ``hit``, ``ratio``:
    room for ``_match_into``'s answer."""
    _match_into(s, x, hit, ratio)
    if not (hit[0] or hit[1] or hit[2] or hit[3]):
        return _argmax4(vals, idx), 0
    if top.stochastic:
        if top_rng.random() >= top.p_rules:
            return _argmax4(vals, idx), 0
        return _boltzmann(ratio, hit, top.temperature, top_rng), 1
    q = np.zeros(4)
    if idx >= 0:
        q[:] = vals[idx]
    span = q.max() - q.min()
    value = np.empty(4)
    for a in range(4):
        qn = (q[a] - q.min()) / span if span > 0 else 0.5
        value[a] = top.w_bottom * qn + top.w_rules * (ratio[a] if hit[a] else 0.0)
    allowed = np.ones(4, dtype=np.bool_)
    return _boltzmann(value, allowed, top.temperature, top_rng), 1


@njit(cache=True)
def _key(world, learner, grid_code, row, col, battery, n_cols, n_cells, x):
    """The bottom level's key of the state whose features are ``x``: their code on the feature
    view (the features of the battery clipped to ``battery_cap`` are those of the battery),
    else the packed state (``dzenv.keys.pack_key``) from the grid's part ``grid_code``."""
    if learner.key_view == VIEW_FEATURES:
        return feature_code(x, learner.radix)
    b = 0 if learner.n_battery == 1 else min(battery, world.battery_cap)
    return (grid_code * n_cells + row * n_cols + col) * learner.n_battery + b


@njit(cache=True)
def _run(rng, top_rng, n_episodes, world, learner, top, slots, keys, vals, qmeta, s, episode,
         ep, x, rates, grid, curve, trace):
    """The training loop proper; ``qmeta`` is ``[count, shift]`` of the Q-table, ``rates``
    ``[epsilon, alpha, the episode's return so far]``. Returns ``_GROW`` (the episode in flight
    saved in ``episode``, ``ep``, ``x``) when the Q-table or the rule store might not hold the
    next step, ``_DONE`` at the end."""
    n_cols = grid.shape[1]
    n_cells = grid.size
    count, shift = qmeta[0], qmeta[1]
    limit = min(keys.size, np.int64(MAX_LOAD * slots.size))
    capacity = s.status.size
    faithful = learner.faithful
    gamma = learner.gamma
    epsilon, alpha = rates[0], rates[1]
    n_top, n_steps = episode[_N_TOP], episode[_N_STEPS]
    rule_hit = np.zeros(N_ACTIONS, dtype=np.bool_)
    rule_ratio = np.zeros(N_ACTIONS)
    n_done = episode[_EP]
    # A call per step costs a third of the loop's time (measured): make it only when recording.
    tracing = trace.actions.size > 0
    while n_done < n_episodes:
        if episode[_ACTIVE]:
            grid_code, key, idx = episode[_GRID_CODE], episode[_KEY], episode[_IDX]
            total = rates[2]
        else:
            reset_episode(world, rng, grid, ep)
            total = 0.0
            # The grid's part of the packed key, kept up to date as survivors are rescued.
            grid_code = pack_key(grid, 0, 0, 0, 1) // n_cells
            x[:] = symbolic_features(grid, ep[EP_ROW], ep[EP_COL], ep[EP_BATTERY],
                                     world.max_battery)
            key = _key(world, learner, grid_code, ep[EP_ROW], ep[EP_COL], ep[EP_BATTERY],
                       n_cols, n_cells, x)
            idx = find(slots, keys, key, shift)
        while True:
            if count + _PER_STEP > limit or _needs_room(s.meta, capacity):
                episode[_EP], episode[_ACTIVE] = n_done, 1
                episode[_GRID_CODE], episode[_KEY], episode[_IDX] = grid_code, key, idx
                episode[_N_TOP], episode[_N_STEPS] = n_top, n_steps
                qmeta[0] = count
                rates[0], rates[1], rates[2] = epsilon, alpha, total
                return _GROW
            if rng.random() < epsilon:
                action = rng.integers(0, 4)
            else:
                if idx < 0 and learner.zero_rows:
                    # As plain qtable: a zero row for a state acted on greedily (faithful only).
                    idx = _insert(slots, keys, vals, count, shift, key)
                    count += 1
                action, used_top = _choose(s, top, x, vals, idx, top_rng, rule_hit,
                                           rule_ratio)
                n_top += used_top
            reward, terminated, truncated, hit, rescued = step_episode(
                world, grid, ep, action, step_draw(world, rng))
            row, col, battery = ep[EP_ROW], ep[EP_COL], ep[EP_BATTERY]
            if rescued:
                grid_code -= np.int64(SURVIVOR) << np.int64(2 * (row * n_cols + col))
            total += reward
            n_steps += 1
            if tracing:
                record_step(trace, ep, action, reward, terminated, truncated, hit, rescued)
            x2 = symbolic_features(grid, row, col, battery, world.max_battery)
            key2 = _key(world, learner, grid_code, row, col, battery, n_cols, n_cells, x2)
            idx2 = find(slots, keys, key2, shift)
            # RER's TD test on the values before this step's update, as Sun's loop orders it.
            q_xa = vals[idx, action] if idx >= 0 else 0.0
            target = reward + (0.0 if terminated else top.gamma * _max4(vals, idx2))
            s.meta[M_NOW] += 1
            _observe(s, x, action, target - q_xa > top.t_pos)
            if faithful:
                # The listing updates the post-step state's row, bootstrapping from that row too.
                if idx2 < 0:
                    idx2 = _insert(slots, keys, vals, count, shift, key2)
                    count += 1
                target = reward if terminated else reward + gamma * _max4(vals, idx2)
                vals[idx2, action] += alpha * (target - vals[idx2, action])
            else:
                boot = 0.0 if terminated else _max4(vals, idx2)
                if idx < 0:
                    idx = _insert(slots, keys, vals, count, shift, key)
                    count += 1
                    if key2 == key:
                        idx2 = idx
                vals[idx, action] += alpha * (reward + gamma * boot - vals[idx, action])
            key, idx = key2, idx2
            x[:] = x2
            if terminated or truncated:
                break
        episode[_ACTIVE] = 0
        _end_episode(s, False)
        curve.returns[n_done] = total
        curve.rescued[n_done] = rescued_of(ep)
        curve.steps[n_done] = ep[EP_STEPS]
        curve.battery_out[n_done] = ep[EP_BATTERY] <= 0
        epsilon = max(learner.epsilon_min, epsilon * learner.epsilon_decay)
        alpha = max(learner.alpha_min, alpha * learner.alpha_decay)
        n_done += 1
    episode[_EP] = n_done
    episode[_N_TOP], episode[_N_STEPS] = n_top, n_steps
    qmeta[0] = count
    rates[0], rates[1] = epsilon, alpha
    return _DONE


def train(rng, top_rng, n_episodes, world, learner, top, table, store, curve, rates,
          trace=None):
    """Run ``n_episodes`` of the two-level learner; curve rows go to ``curve``'s arrays
    (``agents.qtable_fast.Curve``), the first steps to ``trace`` (``dzenv.episode.Trace``, or
    None).

    ``world`` is ``dzenv.episode.World``; ``learner``, ``table``, ``rates`` are
    ``agents.qtable_fast``'s groups, ``top`` a ``Top``; ``store`` the ``RuleStore``, which
    learns in place (and grows). Returns ``(table, rates, n_top, n_steps)``: the new ``Table``,
    the ``Rates`` to carry on with, and the steps in which the rules took part, of all steps.
    """
    slots, keys, vals, count, shift = table
    qmeta = np.array([count, shift], dtype=np.int64)
    episode = np.zeros(7, dtype=np.int64)
    ep = np.zeros(ep_length(*world.fixed_grid.shape), dtype=np.int64)
    x = np.zeros(N_FEATURES, dtype=np.int64)
    state = np.array([rates.epsilon, rates.alpha, 0.0])
    grid = np.empty_like(world.fixed_grid)
    if trace is None:
        trace = make_trace(0)
    while _run(rng, top_rng, n_episodes, world, learner, top, slots, keys, vals, qmeta,
               store.kernel_arrays, episode, ep, x, state, grid, curve, trace) == _GROW:
        count = int(qmeta[0])
        if count + _PER_STEP > keys.size:
            size = max(2 * keys.size, count + _PER_STEP, 16)
            new_keys, new_vals = np.empty(size, np.int64), np.empty((size, vals.shape[1]))
            new_keys[:count], new_vals[:count] = keys[:count], vals[:count]
            keys, vals = new_keys, new_vals
        if count + _PER_STEP > MAX_LOAD * slots.size:
            slots, qmeta[1] = _rehash(keys, count, _grown_slots(
                slots.size, count, int(episode[_EP]), n_episodes))
        store.ensure_room()
    return (Table(slots, keys, vals, int(qmeta[0]), int(qmeta[1])),
            type(rates)(float(state[0]), float(state[1])), int(episode[_N_TOP]),
            int(episode[_N_STEPS]))
