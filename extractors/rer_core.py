"""The rule-learning core of Sun's RER (Rule Extraction and Refinement), free of any agent.

A condition holds, for each symbolic feature (``dzenv.features.FEATURES``), the set of allowed
values as a bitmask (bit ``v`` set = value code ``v`` allowed). A rule is condition -> action.
Each rule carries its positive/negative match statistics (PM, NM) and those of its one-value
variations: the conditions that differ from it by flipping one value of one feature. There are
``N_VARIATIONS`` (one per feature value) and variation ``j`` flips value ``VAR_VALUE[j]`` of
feature ``VAR_FEATURE[j]``: an expansion when the bit is clear, a shrink when it is set.

Rules live in a struct of arrays (``RuleStore``; the kernels take them as one ``Rules``
namedtuple) so that the per-step work (matching, the statistics of rules and variations,
refinement) runs compiled in numba, and an index over the rules' slots (see "the index" below)
finds the rules a step concerns without scanning the store: the thesis preset runs tens of
millions of steps over thousands of rules. See ``docs/rer.md``.
"""

from __future__ import annotations

from collections import namedtuple
from dataclasses import asdict, dataclass

import numpy as np
from numba import njit

from dzenv.features import FEATURES
from dzenv.plumbing.params import Declared, OneOf, Real, declared

N_FEATURES = len(FEATURES)
N_ACTIONS = 4
N_VALUES = np.array([len(f.values) for f in FEATURES], dtype=np.int64)
FULL_MASKS = (np.int64(1) << N_VALUES) - 1
VAR_OFFSET = np.concatenate([[0], np.cumsum(N_VALUES)[:-1]]).astype(np.int64)
N_VARIATIONS = int(N_VALUES.sum())
VAR_FEATURE = np.repeat(np.arange(N_FEATURES), N_VALUES).astype(np.int64)
VAR_VALUE = np.concatenate([np.arange(n) for n in N_VALUES]).astype(np.int64)

FREE, ACTIVE, HIDDEN = 0, 1, 2
DELETIONS = ("paper", "library")
EXTRACT_IF = ("new", "unmatched")
# Slots of the meta array shared with the kernels; the last four are the index's (see "the
# index" below): the condition hash's shift, no free slot below word ``M_HINT``, the first and
# last active rule in order of last match.
M_USED, M_ACTIVE, M_HIDDEN, M_NOW, M_SHIFT, M_HINT, M_FIRST, M_LAST = range(8)
# Statistics are stored divided by decay**episodes (one float, ``scale[0]``, holds its
# inverse, the weight of a new match), so that the end-of-episode decay costs O(1) instead of
# touching every rule's 2 * N_VARIATIONS counters; they are renormalised before overflow.
_RENORMALISE_ABOVE = 1e100


# What each of RERParams's thresholds may hold; the rer extractor and the two-level agent
# declare the same parameters, so they share the table.
RER_CONSTRAINTS = {
    "t_pos": Real(), "gamma": Real(0.0, 1.0), "decay": Real(0.0, 1.0, open_low=True),
    "t_gen": Real(), "t_shrink": Real(), "density": Real(0.0, 1.0),
    "deletion": OneOf(*DELETIONS), "extract_if": OneOf(*EXTRACT_IF),
    "keep_parent": OneOf(True, False)}


@dataclass(frozen=True)
class RERParams:
    """The spec's thresholds, with the CLARION library's / papers' values as defaults."""

    t_pos: float = 0.5          # TD threshold of a positive step
    gamma: float = 0.99         # discount of the TD test
    decay: float = 0.9          # PM, NM *= decay at every episode end
    t_gen: float = 4.0          # generalise when IG(C, all) > t_gen
    t_shrink: float = 1.0       # specialise when IG(C, all) < t_shrink
    density: float = 0.01       # delete when last_match / now <= density
    deletion: str = "paper"     # "paper": delete only if no shrink exists; "library": if none done
    extract_if: str = "new"     # "new": no rule has x's exact condition; "unmatched": none fires
    keep_parent: bool = True    # a generalised rule hides its predecessor, restored on delete

    def __post_init__(self):
        for name, constraint in RER_CONSTRAINTS.items():
            constraint.check(name, getattr(self, name))
        if self.t_shrink > self.t_gen:
            raise ValueError(f"t_shrink ({self.t_shrink}) must not exceed t_gen ({self.t_gen})")

    def kernel_array(self) -> np.ndarray:
        return np.array([self.t_gen, self.t_shrink, self.decay, self.density,
                         float(self.deletion == "library"), float(self.extract_if == "unmatched"),
                         float(self.keep_parent)], dtype=np.float64)

    def asdict(self) -> dict:
        return asdict(self)


THRESHOLDS = tuple(k for k in RERParams.__dataclass_fields__ if k != "gamma")


@declared
class RERThresholds(Declared):
    """RER's thresholds as declared parameters, with the spec's defaults: the part the ``rer``
    extractor and the ``two-level`` agent share. The TD test's discount is the owner's
    (``rer_params(gamma)``)."""

    constraints = {k: RER_CONSTRAINTS[k] for k in THRESHOLDS}
    t_pos: float = 0.5
    decay: float = 0.9
    t_gen: float = 4.0
    t_shrink: float = 1.0
    density: float = 0.01
    deletion: str = "paper"
    extract_if: str = "new"
    keep_parent: bool = True

    def _validate(self) -> None:
        super()._validate()
        self.rer_params(0.99)  # the checks across thresholds (t_shrink <= t_gen)

    def rer_params(self, gamma: float) -> RERParams:
        return RERParams(gamma=gamma, **{k: getattr(self, k) for k in THRESHOLDS})


def information_gain(pm_a, nm_a, pm_b, nm_b):
    """IG(A, B) = log2((PM_A+1)/(PM_A+NM_A+2)) - log2((PM_B+1)/(PM_B+NM_B+2))."""
    return (np.log2((pm_a + 1.0) / (pm_a + nm_a + 2.0))
            - np.log2((pm_b + 1.0) / (pm_b + nm_b + 2.0)))


def td_positive(params: RERParams, reward, q_x_a, max_q_y, terminal):
    """The TD test r + gamma * max_b Q(y, b) - Q(x, a) > t_pos; vectorises over arrays.
    No bootstrap from a terminal next state (a truncated one does bootstrap)."""
    target = reward + np.where(terminal, 0.0, params.gamma * np.asarray(max_q_y))
    return target - q_x_a > params.t_pos


def success_ratio(pm, nm):
    return (pm + 1.0) / (pm + nm + 2.0)


def encode(codes) -> np.ndarray:
    """Feature value codes (``int[N_FEATURES]``) to the one-value-per-feature bitmasks."""
    return (np.int64(1) << np.asarray(codes, dtype=np.int64)).astype(np.int64)


# --- the index ----------------------------------------------------------------------------
# A step must find, among the rules of its action, those matching x and those missing x on one
# feature alone; an episode end, the rules last matched long ago. Scanning every rule made a
# step's cost grow with the store (tens of thousands of rules over the thesis preset's run), so
# the store keeps an index over its slots:
#
# - a hash of every non-free slot's condition: ``ckey`` packs the masks side by side with the
#   action above them (``_cond_key``), chained through ``head``/``nxt``. An exact rule (one
#   value per feature: every rule the spec's thresholds keep) matches x iff its key is x's, and
#   misses x on feature d alone iff its key is x's with d's value changed, so exact rules are
#   found with 1 + N_VARIATIONS - N_FEATURES probes, whatever the store's size;
# - for the general rules (some feature allowing several values), bit-sliced sets over the
#   slots, 64 to a word: ``vbits[j, w]`` bit b set iff the condition of slot 64 w + b allows
#   value ``VAR_VALUE[j]`` of feature ``VAR_FEATURE[j]``, ``gbits[a]`` the general non-free
#   slots of action a, ``gact`` the active ones, ``gsum`` bit w set iff word w holds any. The
#   slots matching x are AND_d vbits[VAR_OFFSET[d] + x_d], and two saturating bitwise counters
#   of misses find those missing x once;
# - ``occ``: the non-free slots, for the lowest free slot (``meta[M_HINT]``: no word below it
#   has one);
# - the active rules in order of last match (``lru_prev``/``lru_next``, ``meta[M_FIRST]`` to
#   ``meta[M_LAST]``), so that density deletion reads only those it deletes.
#
# Every change of a slot's mask, status or action goes through the functions below. The plain
# scans stay as ``_observe_scan``, ``_match_scan``, ``_exists_scan`` and the scan branches of
# ``_alloc``/``_end_episode``: the reference the index is tested against (``RuleStore(
# reference=True)`` runs on them; the index is kept up to date either way).

# The hash of ``_cond_key``'s packed conditions (Fibonacci hashing, as ``agents.qtable_fast``).
_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
# Conditions pack into one int64: the masks take N_VARIATIONS bits, the action the two above.
if N_VARIATIONS + 2 > 63:
    raise RuntimeError(f"{N_VARIATIONS} feature values do not pack into an int64 condition key")


@njit(cache=True)
def _low_bit(x):
    """Position of the lowest set bit of a nonzero int64 word."""
    n = 0
    if (x & 0xFFFFFFFF) == 0:
        n += 32
        x >>= 32
    if (x & 0xFFFF) == 0:
        n += 16
        x >>= 16
    if (x & 0xFF) == 0:
        n += 8
        x >>= 8
    if (x & 0xF) == 0:
        n += 4
        x >>= 4
    if (x & 0x3) == 0:
        n += 2
        x >>= 2
    if (x & 0x1) == 0:
        n += 1
    return n


@njit(cache=True)
def _cond_key(cond, a):
    key = np.int64(a) << N_VARIATIONS
    for d in range(N_FEATURES):
        key |= cond[d] << VAR_OFFSET[d]
    return key


@njit(cache=True)
def _x_key(x, a):
    """``_cond_key`` of x's exact condition."""
    key = np.int64(a) << N_VARIATIONS
    for d in range(N_FEATURES):
        key |= np.int64(1) << (VAR_OFFSET[d] + x[d])
    return key


@njit(cache=True)
def _first_of(s, key):
    """The first slot of ``key``'s hash chain (follow ``nxt``, compare ``ckey``)."""
    return s.head[np.int64((np.uint64(key) * _GOLDEN) >> np.uint64(s.meta[M_SHIFT]))]


@njit(cache=True)
def _is_general(s, i):
    for d in range(N_FEATURES):
        m = s.masks[i, d]
        if m & (m - 1):
            return True
    return False


@njit(cache=True)
def _index_condition(s, i):
    """Non-free slot ``i``'s condition joins the hash and, if general, the bit slices."""
    key = _cond_key(s.masks[i], s.action[i])
    s.ckey[i] = key
    b = np.int64((np.uint64(key) * _GOLDEN) >> np.uint64(s.meta[M_SHIFT]))
    s.nxt[i] = s.head[b]
    s.head[b] = i
    if _is_general(s, i):
        w = i >> 6
        bit = np.int64(1) << (i & 63)
        for j in range(N_VARIATIONS):
            if (s.masks[i, VAR_FEATURE[j]] >> VAR_VALUE[j]) & 1:
                s.vbits[j, w] |= bit
            else:
                s.vbits[j, w] &= ~bit
        s.gbits[s.action[i], w] |= bit
        if s.status[i] == ACTIVE:
            s.gact[w] |= bit
        s.gsum[w >> 6] |= np.int64(1) << (w & 63)


@njit(cache=True)
def _unindex_condition(s, i):
    """Slot ``i``'s condition leaves the hash and the bit slices (before it changes, or the
    slot is freed)."""
    b = np.int64((np.uint64(s.ckey[i]) * _GOLDEN) >> np.uint64(s.meta[M_SHIFT]))
    k = s.head[b]
    if k == i:
        s.head[b] = s.nxt[i]
    else:
        while s.nxt[k] != i:
            k = s.nxt[k]
        s.nxt[k] = s.nxt[i]
    s.nxt[i] = -1
    w = i >> 6
    bit = np.int64(1) << (i & 63)
    if s.gbits[s.action[i], w] & bit:
        s.gbits[s.action[i], w] &= ~bit
        s.gact[w] &= ~bit
        if (s.gbits[0, w] | s.gbits[1, w] | s.gbits[2, w] | s.gbits[3, w]) == 0:
            s.gsum[w >> 6] &= ~(np.int64(1) << (w & 63))


@njit(cache=True)
def _lru_append(s, i):
    """Active rule ``i``, matched now (or just made), goes last in the order of last match."""
    t = s.meta[M_LAST]
    s.lru_prev[i] = t
    s.lru_next[i] = -1
    if t >= 0:
        s.lru_next[t] = i
    else:
        s.meta[M_FIRST] = i
    s.meta[M_LAST] = i


@njit(cache=True)
def _lru_remove(s, i):
    p, n = s.lru_prev[i], s.lru_next[i]
    if p >= 0:
        s.lru_next[p] = n
    else:
        s.meta[M_FIRST] = n
    if n >= 0:
        s.lru_prev[n] = p
    else:
        s.meta[M_LAST] = p


@njit(cache=True)
def _index_new(s, i):
    """Slot ``i``, just filled (by ``_alloc``): its condition and, if active, its place last
    in the order of last match."""
    _index_condition(s, i)
    if s.status[i] == ACTIVE:
        _lru_append(s, i)


@njit(cache=True)
def _vacate(s, i):
    """Slot ``i`` becomes free: out of every part of the index (call before its status
    changes)."""
    _unindex_condition(s, i)
    if s.status[i] == ACTIVE:
        _lru_remove(s, i)
    w = i >> 6
    s.occ[w] &= ~(np.int64(1) << (i & 63))
    if w < s.meta[M_HINT]:
        s.meta[M_HINT] = w


@njit(cache=True)
def _rebuild_index(s):
    """The index from scratch (after the arrays grow)."""
    s.vbits[:] = 0
    s.gbits[:] = 0
    s.gact[:] = 0
    s.gsum[:] = 0
    s.occ[:] = 0
    s.head[:] = -1
    s.nxt[:] = -1
    s.meta[M_HINT] = 0
    s.meta[M_FIRST] = -1
    s.meta[M_LAST] = -1
    used = s.meta[M_USED]
    for i in range(used):
        if s.status[i] != FREE:
            s.occ[i >> 6] |= np.int64(1) << (i & 63)
            _index_condition(s, i)
    # Ties of last match in any order: density deletion frees all of them or none.
    order = np.argsort(s.last[:used], kind="mergesort")
    for i in order:
        if s.status[i] == ACTIVE:
            _lru_append(s, i)


@njit(cache=True)
def _exists(s, cond, a):
    """Whether an active rule of action ``a`` has the condition ``cond`` exactly."""
    key = _cond_key(cond, a)
    k = _first_of(s, key)
    while k >= 0:
        if s.ckey[k] == key and s.status[k] == ACTIVE:
            return True
        k = s.nxt[k]
    return False


@njit(cache=True)
def _exists_scan(s, cond, a, skip):
    """``_exists`` by a scan of every slot but ``skip`` (the reference)."""
    for i in range(s.meta[M_USED]):
        if i == skip or s.status[i] != ACTIVE or s.action[i] != a:
            continue
        same = True
        for d in range(cond.size):
            if s.masks[i, d] != cond[d]:
                same = False
                break
        if same:
            return True
    return False


@njit(cache=True)
def _alloc(s, scan):
    """The lowest free slot below ``meta[M_USED]``, else the next one up; marked occupied."""
    used = s.meta[M_USED]
    i = used
    if scan:
        for k in range(used):
            if s.status[k] == FREE:
                i = k
                break
    else:
        n_words = (used + 63) >> 6
        w = s.meta[M_HINT]
        while w < n_words:
            free = ~s.occ[w]
            if free != 0:
                k = (w << 6) + _low_bit(free)
                if k < used:
                    i = k
                break
            w += 1
        s.meta[M_HINT] = w
    if i == used:
        s.meta[M_USED] += 1
    s.occ[i >> 6] |= np.int64(1) << (i & 63)
    return i


# --- compiled kernels ---------------------------------------------------------------------
# ``_observe`` and ``_match_into`` run once per step and are inlined into their callers: a call
# that passes the store's two dozen arrays costs about a microsecond (measured in
# ``agents.two_level_fast``'s loop, about a quarter of a step).

@njit(cache=True)
def _ig(pm_a, nm_a, pm_b, nm_b):
    return (np.log2((pm_a + 1.0) / (pm_a + nm_a + 2.0))
            - np.log2((pm_b + 1.0) / (pm_b + nm_b + 2.0)))


@njit(cache=True)
def _popcount(x):
    n = 0
    while x:
        x &= x - 1
        n += 1
    return n


@njit(cache=True)
def _free_chain(s, i):
    """Free rule ``i`` and the hidden predecessors it keeps (density deletion)."""
    _vacate(s, i)
    if s.status[i] == ACTIVE:
        s.meta[M_ACTIVE] -= 1
    else:
        s.meta[M_HIDDEN] -= 1
    s.status[i] = FREE
    p = s.parent[i]
    s.parent[i] = -1
    while p >= 0:
        _vacate(s, p)
        s.status[p] = FREE
        s.meta[M_HIDDEN] -= 1
        q = s.parent[p]
        s.parent[p] = -1
        p = q


@njit(cache=True)
def _delete(s, i):
    """Delete active rule ``i``; its hidden predecessor, if any, comes back."""
    _vacate(s, i)
    s.status[i] = FREE
    s.meta[M_ACTIVE] -= 1
    p = s.parent[i]
    s.parent[i] = -1
    if p >= 0:
        s.status[p] = ACTIVE
        s.last[p] = s.meta[M_NOW]
        s.meta[M_HIDDEN] -= 1
        s.meta[M_ACTIVE] += 1
        if s.gbits[s.action[p], p >> 6] & (np.int64(1) << (p & 63)):
            s.gact[p >> 6] |= np.int64(1) << (p & 63)
        _lru_append(s, p)


@njit(cache=True)
def _count(pm, nm, i, j, positive, inc):
    """One match of statistics ``(pm, nm)[i, j]``. Only the count that changes is touched:
    adding 0.0 changes no value, but statistics left alone for many renormalisations are
    subnormal, and an addition that returns a subnormal costs a hundred-odd cycles."""
    if positive:
        pm[i, j] += inc
    else:
        nm[i, j] += inc


@njit(cache=True)
def _count_exact(s, i, x, positive, inc):
    """Statistics of rule ``i``, which matches x."""
    if positive:
        s.pm[i] += inc
    else:
        s.nm[i] += inc
    for j in range(N_VARIATIONS):
        # Every variation matches x except the one that drops x's own value.
        if VAR_VALUE[j] != x[VAR_FEATURE[j]]:
            _count(s.vpm, s.vnm, i, j, positive, inc)


@njit(cache=True, inline="always")
def _observe(s, x, a, positive):
    """One step (x, a, positive): statistics, extraction, then refinement of the matched rules.

    ``meta[M_NOW]`` must already hold this step's number (1-based). The caller guarantees
    enough free capacity (``_needs_room``). Returns the number of active rules of action ``a``
    that matched x before extraction."""
    inc = s.scale[0]
    s.all_stats[0 if positive else 1, a] += inc
    now = s.meta[M_NOW]
    rows = s.scratch[:N_FEATURES]
    for d in range(N_FEATURES):
        rows[d] = VAR_OFFSET[d] + x[d]
    matched = s.scratch[2 * N_FEATURES:]
    n_matched = 0
    # General rules, through the bit slices.
    for w2 in range(s.gsum.size):
        words = s.gsum[w2]
        while words != 0:
            w = (w2 << 6) + _low_bit(words)
            words &= words - 1
            own = s.gbits[a, w]
            if own == 0:
                continue
            # Bitwise counters of the features x misses, saturating at two: once every slot
            # of the word misses twice, none of them concerns this step.
            once = np.int64(0)
            twice = np.int64(0)
            for d in range(N_FEATURES):
                miss = own & ~s.vbits[rows[d], w]
                twice |= once & miss
                once |= miss
                if twice == own:
                    break
            if twice == own:
                continue
            one = once & ~twice
            while one != 0:
                b = _low_bit(one)
                one &= one - 1
                for d in range(N_FEATURES):
                    if (s.vbits[rows[d], w] >> b) & 1 == 0:
                        # Only the expansion that adds x's value where it is missing matches.
                        _count(s.vpm, s.vnm, (w << 6) + b, rows[d], positive, inc)
                        break
            exact = own & ~once
            while exact != 0:
                i = (w << 6) + _low_bit(exact)
                exact &= exact - 1
                _count_exact(s, i, x, positive, inc)
                if s.status[i] == ACTIVE:
                    matched[n_matched] = i
                    n_matched += 1
    # Exact rules, through the hash: x's own condition, then x's with one value changed.
    key = _x_key(x, a)
    i = _first_of(s, key)
    while i >= 0:
        if s.ckey[i] == key:
            _count_exact(s, i, x, positive, inc)
            if s.status[i] == ACTIVE:
                matched[n_matched] = i
                n_matched += 1
        i = s.nxt[i]
    for d in range(N_FEATURES):
        for v in range(N_VALUES[d]):
            if v == x[d]:
                continue
            other = key ^ (np.int64(1) << rows[d]) ^ (np.int64(1) << (VAR_OFFSET[d] + v))
            i = _first_of(s, other)
            while i >= 0:
                if s.ckey[i] == other:
                    _count(s.vpm, s.vnm, i, rows[d], positive, inc)
                i = s.nxt[i]
    # Refinement visits the matched rules in slot order, as the scan did.
    for m in range(1, n_matched):
        i = matched[m]
        k = m
        while k > 0 and matched[k - 1] > i:
            matched[k] = matched[k - 1]
            k -= 1
        matched[k] = i
    for m in range(n_matched):
        i = matched[m]
        s.last[i] = now
        if s.lru_next[i] >= 0:
            _lru_remove(s, i)
            _lru_append(s, i)
    _refine(s, x, a, positive, matched, n_matched, False)
    return n_matched


@njit(cache=True)
def _observe_scan(s, x, a, positive):
    """``_observe`` by a scan of every slot: the reference of the indexed kernel."""
    inc = s.scale[0]
    s.all_stats[0 if positive else 1, a] += inc
    now = s.meta[M_NOW]
    matched = np.empty(s.meta[M_USED], dtype=np.int64)
    n_matched = 0
    for i in range(s.meta[M_USED]):
        if s.status[i] == FREE or s.action[i] != a:
            continue
        misses = 0
        miss_dim = -1
        for d in range(N_FEATURES):
            if (s.masks[i, d] >> x[d]) & 1 == 0:
                misses += 1
                miss_dim = d
                if misses > 1:
                    break
        if misses == 0:
            _count_exact(s, i, x, positive, inc)
            if s.status[i] == ACTIVE:
                s.last[i] = now
                matched[n_matched] = i
                n_matched += 1
        elif misses == 1:
            _count(s.vpm, s.vnm, i, VAR_OFFSET[miss_dim] + x[miss_dim], positive, inc)
    # The order of last match, kept for the indexed kernels that may follow.
    for m in range(n_matched):
        i = matched[m]
        if s.lru_next[i] >= 0:
            _lru_remove(s, i)
            _lru_append(s, i)
    _refine(s, x, a, positive, matched, n_matched, True)
    return n_matched


@njit(cache=True)
def _refine(s, x, a, positive, matched, n_matched, scan):
    """Extraction, then refinement of the ``matched`` rules (``_observe``'s second half);
    ``scan``: find conditions and free slots by scans (the reference)."""
    t_gen, t_shrink = s.params[0], s.params[1]
    library_delete = s.params[4] > 0.5
    extract_unmatched = s.params[5] > 0.5
    keep_parent = s.params[6] > 0.5
    cond = s.scratch[N_FEATURES:2 * N_FEATURES]
    if positive:
        for d in range(N_FEATURES):
            cond[d] = np.int64(1) << x[d]
        if extract_unmatched:
            extract = n_matched == 0
        else:
            extract = not (_exists_scan(s, cond, a, -1) if scan else _exists(s, cond, a))
        if extract:
            k = _alloc(s, scan)
            s.masks[k] = cond
            s.action[k] = a
            s.status[k] = ACTIVE
            s.parent[k] = -1
            s.last[k] = s.meta[M_NOW]
            s.pm[k] = 0.0
            s.nm[k] = 0.0
            s.vpm[k] = 0.0
            s.vnm[k] = 0.0
            s.meta[M_ACTIVE] += 1
            _index_new(s, k)

    g = 1.0 / s.scale[0]
    for m in range(n_matched):
        i = matched[m]
        if s.status[i] != ACTIVE:  # deleted as a duplicate earlier in this loop
            continue
        ig_all = _ig(s.pm[i] * g, s.nm[i] * g, s.all_stats[0, a] * g, s.all_stats[1, a] * g)
        if ig_all > t_gen:
            best_j = -1
            best = -np.inf
            for j in range(N_VARIATIONS):
                d = VAR_FEATURE[j]
                if (s.masks[i, d] >> VAR_VALUE[j]) & 1 == 0:
                    v = _ig(s.vpm[i, j] * g, s.vnm[i, j] * g, s.pm[i] * g, s.nm[i] * g)
                    if v > best:
                        best, best_j = v, j
            if best_j >= 0 and best >= 0.0:
                _replace(s, i, best_j, True, keep_parent, cond, scan)
        elif ig_all < t_shrink:
            best_j = -1
            best = -np.inf
            for j in range(N_VARIATIONS):
                d = VAR_FEATURE[j]
                if (s.masks[i, d] >> VAR_VALUE[j]) & 1 == 1 and _popcount(s.masks[i, d]) > 1:
                    v = _ig(s.vpm[i, j] * g, s.vnm[i, j] * g, s.pm[i] * g, s.nm[i] * g)
                    if v > best:
                        best, best_j = v, j
            if best_j >= 0 and best > 0.0:
                _replace(s, i, best_j, False, keep_parent, cond, scan)
            elif best_j < 0 or library_delete:
                _delete(s, i)


@njit(cache=True)
def _replace(s, i, j, expand, keep_parent, cond, scan):
    """Variation ``j`` of rule ``i`` takes its place (its statistics become the rule's; the new
    rule's own variations start from zero, their history being unknown)."""
    for d in range(N_FEATURES):
        cond[d] = s.masks[i, d]
    cond[VAR_FEATURE[j]] ^= np.int64(1) << VAR_VALUE[j]
    a = s.action[i]
    if _exists_scan(s, cond, a, i) if scan else _exists(s, cond, a):
        # The variation already exists as a rule: the two merge into the existing one.
        _free_chain(s, i)
        return
    if expand and keep_parent:
        k = _alloc(s, scan)
        s.masks[k] = s.masks[i]
        s.action[k] = a
        s.status[k] = HIDDEN
        s.parent[k] = s.parent[i]
        s.last[k] = s.last[i]
        s.pm[k] = s.pm[i]
        s.nm[k] = s.nm[i]
        s.vpm[k] = s.vpm[i]
        s.vnm[k] = s.vnm[i]
        s.parent[i] = k
        s.meta[M_HIDDEN] += 1
        _index_new(s, k)
    _unindex_condition(s, i)
    s.masks[i] = cond
    _index_condition(s, i)
    s.pm[i] = s.vpm[i, j]
    s.nm[i] = s.vnm[i, j]
    s.vpm[i] = 0.0
    s.vnm[i] = 0.0


@njit(cache=True)
def _end_episode(s, scan):
    decay, density = s.params[2], s.params[3]
    now = s.meta[M_NOW]
    s.scale[0] /= decay
    if s.scale[0] > _RENORMALISE_ABOVE:
        g = 1.0 / s.scale[0]
        s.scale[0] = 1.0
        all_stats = s.all_stats
        all_stats *= g
        for i in range(s.meta[M_USED]):
            if s.status[i] != FREE:
                s.pm[i] *= g
                s.nm[i] *= g
                s.vpm[i] *= g
                s.vnm[i] *= g
    if now > 0:
        if scan:
            for i in range(s.meta[M_USED]):
                if s.status[i] == ACTIVE and s.last[i] / now <= density:
                    _free_chain(s, i)
        else:
            # In order of last match: the rules to delete come first. Deleting one changes no
            # other, so the order of deletion leaves the same store as the scan.
            i = s.meta[M_FIRST]
            while i >= 0 and s.last[i] / now <= density:
                _free_chain(s, i)
                i = s.meta[M_FIRST]


@njit(cache=True)
def _needs_room(meta, capacity):
    # A step adds at most one extracted rule and one hidden predecessor per matched rule.
    return capacity - meta[M_ACTIVE] - meta[M_HIDDEN] < meta[M_ACTIVE] + 1


@njit(cache=True)
def _step(s, x, a, positive, scan):
    """``RuleStore.observe``'s kernel: the clock, then the step."""
    s.meta[M_NOW] += 1
    if scan:
        return _observe_scan(s, x, a, positive)
    return _observe(s, x, a, positive)


@njit(cache=True)
def _replay(s, feats, actions, positive, episode_end, start, scan):
    """Steps ``start..`` of a recorded stream; returns where it stopped (the end, or a step
    that needs more capacity first)."""
    capacity = s.status.size
    for t in range(start, actions.size):
        if _needs_room(s.meta, capacity):
            return t
        _step(s, feats[t], actions[t], positive[t], scan)
        if episode_end[t]:
            _end_episode(s, scan)
    return actions.size


@njit(cache=True)
def _match(s, x):
    """Per action: whether an active rule matches x, and the best success ratio among those
    that do."""
    hit = np.zeros(N_ACTIONS, dtype=np.bool_)
    best = np.zeros(N_ACTIONS)
    _match_into(s, x, hit, best)
    return hit, best


@njit(cache=True, inline="always")
def _match_into(s, x, hit, best):
    """``_match`` into the caller's arrays (zeroed here): compiled loops keep theirs."""
    for a in range(N_ACTIONS):
        hit[a] = False
        best[a] = 0.0
    rows = s.scratch[:N_FEATURES]
    for d in range(N_FEATURES):
        rows[d] = VAR_OFFSET[d] + x[d]
    for w2 in range(s.gsum.size):
        words = s.gsum[w2]
        while words != 0:
            w = (w2 << 6) + _low_bit(words)
            words &= words - 1
            m = s.gact[w]
            for d in range(N_FEATURES):
                if m == 0:
                    break
                m &= s.vbits[rows[d], w]
            while m != 0:
                i = (w << 6) + _low_bit(m)
                m &= m - 1
                _best_ratio(s, i, hit, best)
    for a in range(N_ACTIONS):
        key = _x_key(x, a)
        i = _first_of(s, key)
        while i >= 0:
            if s.ckey[i] == key and s.status[i] == ACTIVE:
                _best_ratio(s, i, hit, best)
            i = s.nxt[i]


@njit(cache=True)
def _best_ratio(s, i, hit, best):
    a = s.action[i]
    r = (s.pm[i] + 1.0) / (s.pm[i] + s.nm[i] + 2.0)
    if not hit[a] or r > best[a]:
        best[a] = r
    hit[a] = True


@njit(cache=True)
def _match_scan(s, x):
    """``_match`` by a scan of every slot: the reference."""
    hit = np.zeros(N_ACTIONS, dtype=np.bool_)
    best = np.zeros(N_ACTIONS)
    for i in range(s.meta[M_USED]):
        if s.status[i] != ACTIVE:
            continue
        ok = True
        for d in range(x.size):
            if (s.masks[i, d] >> x[d]) & 1 == 0:
                ok = False
                break
        if ok:
            _best_ratio(s, i, hit, best)
    return hit, best


# --- the Python face ----------------------------------------------------------------------

@dataclass(frozen=True)
class LearnedRule:
    """An active rule, read out of the store."""

    action: int
    masks: tuple[int, ...]  # allowed values per feature, as bitmasks
    pm: float
    nm: float
    ig: float               # IG(C, all) against the action's match-all rule

    @property
    def ratio(self) -> float:
        return float(success_ratio(self.pm, self.nm))

    def values(self) -> list[tuple[int, ...]]:
        """Allowed value codes per feature."""
        return [tuple(v for v in range(int(n)) if (m >> v) & 1)
                for m, n in zip(self.masks, N_VALUES, strict=True)]


# The store's arrays as the kernels take them: the rules, then the index over their slots.
# ``scratch``: the kernels' working space (no allocation per step): the rows of x's values,
# a condition, the matched slots.
Rules = namedtuple("Rules", "masks action status parent last pm nm vpm vnm all_stats meta scale "
                            "params vbits gbits gact gsum occ head nxt ckey lru_prev lru_next "
                            "scratch")


class RuleStore:
    """RER's rules and their statistics, grown on demand; feed it with ``observe`` and
    ``end_episode`` (one step at a time) or ``replay`` (a recorded stream).

    ``reference=True`` finds rules by scanning every slot instead of through the index: the
    plain kernels the indexed ones are tested against (same rules, same slots, same
    statistics), slower as the store grows."""

    def __init__(self, params: RERParams | None = None, capacity: int = 64,
                 reference: bool = False):
        self.params = params or RERParams()
        self.reference = bool(reference)
        self._params = self.params.kernel_array()
        self.all_stats = np.zeros((2, N_ACTIONS))  # match-all rule per action: PM row, NM row
        self.meta = np.zeros(8, dtype=np.int64)
        self.scale = np.ones(1)  # see _RENORMALISE_ABOVE
        self._allocate(capacity)

    def _allocate(self, capacity: int) -> None:
        old = getattr(self, "status", None)
        fields = {
            "masks": np.zeros((capacity, N_FEATURES), dtype=np.int64),
            "action": np.zeros(capacity, dtype=np.int64),
            "status": np.zeros(capacity, dtype=np.int8),
            "parent": np.full(capacity, -1, dtype=np.int64),
            "last": np.zeros(capacity, dtype=np.int64),
            "pm": np.zeros(capacity),
            "nm": np.zeros(capacity),
            "vpm": np.zeros((capacity, N_VARIATIONS)),
            "vnm": np.zeros((capacity, N_VARIATIONS)),
        }
        if old is not None:
            n = len(old)
            for name, arr in fields.items():
                arr[:n] = getattr(self, name)
        for name, arr in fields.items():
            setattr(self, name, arr)
        # The index, rebuilt for the new size: a hash table at most half full.
        n_words = -(-capacity // 64)
        n_buckets = 16
        while n_buckets < 2 * capacity:
            n_buckets *= 2
        self.meta[M_SHIFT] = 64 - n_buckets.bit_length() + 1
        self.kernel_arrays = Rules(
            self.masks, self.action, self.status, self.parent, self.last, self.pm, self.nm,
            self.vpm, self.vnm, self.all_stats, self.meta, self.scale, self._params,
            vbits=np.zeros((N_VARIATIONS, n_words), dtype=np.int64),
            gbits=np.zeros((N_ACTIONS, n_words), dtype=np.int64),
            gact=np.zeros(n_words, dtype=np.int64),
            gsum=np.zeros(-(-n_words // 64), dtype=np.int64),
            occ=np.zeros(n_words, dtype=np.int64),
            head=np.full(n_buckets, -1, dtype=np.int64),
            nxt=np.full(capacity, -1, dtype=np.int64),
            ckey=np.zeros(capacity, dtype=np.int64),
            lru_prev=np.full(capacity, -1, dtype=np.int64),
            lru_next=np.full(capacity, -1, dtype=np.int64),
            scratch=np.zeros(2 * N_FEATURES + capacity, dtype=np.int64))
        _rebuild_index(self.kernel_arrays)

    @property
    def capacity(self) -> int:
        return len(self.status)

    def ensure_room(self) -> None:
        """Grow until the next step fits (compiled loops call it when they return for room)."""
        while _needs_room(self.meta, len(self.status)):
            self._allocate(2 * len(self.status))

    @property
    def now(self) -> int:
        """Steps observed so far: the clock of density deletion."""
        return int(self.meta[M_NOW])

    @property
    def n_rules(self) -> int:
        return int(self.meta[M_ACTIVE])

    def is_positive(self, reward, q_x_a, max_q_y, terminal):
        return td_positive(self.params, reward, q_x_a, max_q_y, terminal)

    def observe(self, codes, action: int, positive: bool) -> int:
        """One step with feature codes ``codes``; returns how many rules of ``action`` matched."""
        self.ensure_room()
        x = np.ascontiguousarray(codes, dtype=np.int64)
        return int(_step(self.kernel_arrays, x, int(action), bool(positive), self.reference))

    def add_rule(self, action: int, masks, pm: float = 0.0, nm: float = 0.0) -> int:
        """Put a rule in by hand (tests, seeding known rules); returns its slot."""
        masks = np.asarray(masks, dtype=np.int64)
        if masks.shape != (N_FEATURES,) or (masks <= 0).any() or (masks > FULL_MASKS).any():
            raise ValueError(f"masks must be {N_FEATURES} non-empty value bitmasks within "
                             f"{FULL_MASKS.tolist()}, got {masks.tolist()}")
        self.ensure_room()
        k = int(_alloc(self.kernel_arrays, self.reference))
        self.masks[k], self.action[k], self.status[k], self.parent[k] = masks, action, ACTIVE, -1
        self.last[k] = self.now
        self.pm[k], self.nm[k] = pm * self.scale[0], nm * self.scale[0]
        self.vpm[k] = self.vnm[k] = 0.0
        self.meta[M_ACTIVE] += 1
        _index_new(self.kernel_arrays, k)
        return k

    def end_episode(self) -> None:
        _end_episode(self.kernel_arrays, self.reference)

    def replay(self, codes, actions, positive, episode_end) -> None:
        """A recorded stream: ``codes[T, N_FEATURES]``, ``actions[T]``, ``positive[T]``,
        ``episode_end[T]`` (True on an episode's last step)."""
        codes = np.ascontiguousarray(codes, dtype=np.int64)
        actions = np.ascontiguousarray(actions, dtype=np.int64)
        positive = np.ascontiguousarray(positive, dtype=np.bool_)
        episode_end = np.ascontiguousarray(episode_end, dtype=np.bool_)
        t = 0
        while t < len(actions):
            self.ensure_room()
            t = int(_replay(self.kernel_arrays, codes, actions, positive, episode_end, t,
                            self.reference))

    def match_actions(self, codes) -> tuple[np.ndarray, np.ndarray]:
        """For one state: per action, whether an active rule matches and the best success
        ratio among those that do (0 where none)."""
        x = np.ascontiguousarray(codes, dtype=np.int64)
        return (_match_scan if self.reference else _match)(self.kernel_arrays, x)

    def all_rule(self, action: int) -> tuple[float, float]:
        """(PM, NM) of the match-all rule of ``action``."""
        g = 1.0 / self.scale[0]
        return float(self.all_stats[0, action] * g), float(self.all_stats[1, action] * g)

    def stats(self, i: int) -> tuple[float, float]:
        """(PM, NM) of the rule in slot ``i``."""
        g = 1.0 / self.scale[0]
        return float(self.pm[i] * g), float(self.nm[i] * g)

    def variation_stats(self, i: int, feature: int, value: int) -> tuple[float, float]:
        """(PM, NM) of the variation of rule ``i`` that flips ``value`` of ``feature``."""
        j = int(VAR_OFFSET[feature] + value)
        g = 1.0 / self.scale[0]
        return float(self.vpm[i, j] * g), float(self.vnm[i, j] * g)

    def rules(self) -> list[LearnedRule]:
        """Active rules in slot order (deterministic for a given stream)."""
        out = []
        for i in np.flatnonzero(self.status[: self.meta[M_USED]] == ACTIVE):
            a = int(self.action[i])
            pm, nm = self.stats(i)
            ig = float(information_gain(pm, nm, *self.all_rule(a)))
            out.append(LearnedRule(a, tuple(int(m) for m in self.masks[i]), pm, nm, ig))
        return out

