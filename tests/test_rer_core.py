"""RER's rule-learning core on hand-made streams whose outcomes are known step by step."""

import hashlib
import math

import numpy as np
import pytest

from extractors.rer_core import (
    ACTIVE,
    FREE,
    HIDDEN,
    M_FIRST,
    M_HINT,
    N_FEATURES,
    RERParams,
    RuleStore,
    _rebuild_index,
    encode,
    information_gain,
    td_positive,
)

X0 = np.zeros(N_FEATURES, dtype=np.int64)          # every feature at value code 0
LEFT = 2                                            # feature index of "left"
WALL = 4                                            # value code of "wall"


def with_value(feature, value, base=X0):
    x = base.copy()
    x[feature] = value
    return x


FAR = with_value(1, 1, with_value(0, 1))            # differs from X0 in two features
# Refinement out of the way, to watch the statistics alone.
NO_REFINE = RERParams(t_gen=1e9, t_shrink=-1e9)


def test_information_gain_by_hand():
    # log2(4/6) - log2(2/6) = log2(2)
    assert information_gain(3, 1, 1, 3) == pytest.approx(1.0)
    # log2(8/9) - log2(2/8) = log2(32/9)
    assert information_gain(7, 0, 1, 5) == pytest.approx(math.log2(32 / 9))
    assert information_gain(0, 0, 0, 0) == 0.0
    assert information_gain(2, 3, 2, 3) == 0.0


def test_td_test():
    p = RERParams()  # t_pos 0.5, gamma 0.99
    assert td_positive(p, 1.0, 0.0, 0.0, False)               # 1.0 > 0.5
    assert not td_positive(p, 0.5, 0.0, 0.0, False)           # not strictly above
    assert td_positive(p, -2.0, -10.0, -7.0, False)           # -2 - 6.93 + 10 = 1.07
    assert not td_positive(p, -2.0, -1.0, 100.0, True)        # terminal, no bootstrap: -1
    assert td_positive(p, -2.0, -1.0, 100.0, False)           # truncated: it bootstraps
    got = td_positive(p, np.array([1.0, 0.0]), np.zeros(2), np.zeros(2), np.zeros(2, bool))
    assert got.tolist() == [True, False]


def test_statistics_of_rule_variations_and_match_all():
    store = RuleStore(NO_REFINE)
    k = store.add_rule(0, encode(X0))
    store.observe(X0, 0, True)                      # matches: rule and 32 variations +1 PM
    store.observe(with_value(LEFT, WALL), 0, False)  # one miss: only the expansion matches
    store.observe(FAR, 0, False)                    # two misses: nothing but match-all
    store.observe(X0, 1, True)                      # another action: not this rule's business
    assert store.stats(k) == (1.0, 0.0)
    assert store.all_rule(0) == (1.0, 2.0)
    assert store.all_rule(1) == (1.0, 0.0)
    assert store.variation_stats(k, LEFT, WALL) == (1.0, 1.0)   # expansion left in {0, wall}
    assert store.variation_stats(k, LEFT, 0) == (0.0, 0.0)      # "drop left's value": matches none
    assert store.variation_stats(k, 5, 3) == (1.0, 0.0)
    store.end_episode()
    assert store.stats(k) == pytest.approx((0.9, 0.0))
    assert store.all_rule(0) == pytest.approx((0.9, 1.8))
    assert store.variation_stats(k, LEFT, WALL) == pytest.approx((0.9, 0.9))


def test_extraction_only_on_positive_steps_and_only_once():
    store = RuleStore(NO_REFINE)
    store.observe(X0, 2, False)
    assert store.n_rules == 0
    store.observe(X0, 2, True)
    assert store.n_rules == 1
    (rule,) = store.rules()
    assert rule.action == 2 and rule.masks == tuple(encode(X0))
    assert (rule.pm, rule.nm) == (0.0, 0.0)          # the spec: a new rule starts at zero
    store.observe(X0, 2, True)                       # same condition exists: no second rule
    store.observe(X0, 3, True)                       # other action: its own rule
    assert sorted(r.action for r in store.rules()) == [2, 3]


def test_a_rule_no_better_than_the_baseline_is_deleted():
    # With refinement on, the second visit gives the rule 1/0 against all's 2/1: IG 0.15 < 1,
    # and an exact rule cannot shrink: it goes (both deletion rules agree).
    store = RuleStore()
    store.observe(X0, 2, True)
    store.observe(X0, 2, True)
    assert store.n_rules == 0


def test_extract_if_unmatched_needs_no_rule_to_fire():
    store = RuleStore(RERParams(extract_if="unmatched", t_gen=1e9, t_shrink=-1e9))
    masks = encode(X0)
    masks[LEFT] = (1 << 0) | (1 << WALL)
    store.add_rule(0, masks)
    store.observe(with_value(LEFT, WALL), 0, True)  # covered by the two-valued rule: no new one
    assert store.n_rules == 1
    store.observe(FAR, 0, True)
    assert store.n_rules == 2


def generalisation_stream(store):
    """x0+ (extract R0), 100 negatives far away, z+ (left = wall; extracts R1), x0+."""
    store.observe(X0, 0, True)
    for _ in range(100):
        store.observe(FAR, 0, False)
    store.observe(with_value(LEFT, WALL), 0, True)
    store.observe(X0, 0, True)


def test_generalisation_step():
    # At the last step R0 has PM 1, NM 0 and the match-all rule PM 3, NM 100:
    # IG(R0, all) = log2(2/3) - log2(4/105) = 4.13 > 4, so R0 generalises. Every expansion
    # matched x0 twice... once (PM 1), except "left in {empty, wall}", which also matched z:
    # PM 2, NM 0, IG(C', R0) = log2(3/4) - log2(2/3) = 0.17 >= 0: it wins.
    assert information_gain(1, 0, 3, 100) > 4.0
    store = RuleStore()
    generalisation_stream(store)
    r0 = 0
    assert store.status[r0] == ACTIVE
    assert store.masks[r0, LEFT] == (1 << 0) | (1 << WALL)
    assert all(store.masks[r0, d] == 1 for d in range(N_FEATURES) if d != LEFT)
    assert store.stats(r0) == (2.0, 0.0)            # the variation's statistics carry over
    assert store.variation_stats(r0, 5, 3) == (0.0, 0.0)   # its own variations start afresh
    # R1 (left = wall, exact) survives beside it; R0's old form is kept hidden.
    assert store.n_rules == 2
    assert sorted(store.status[: store.meta[0]].tolist()) == [ACTIVE, ACTIVE, HIDDEN]
    parent = store.parent[r0]
    assert store.status[parent] == HIDDEN and store.masks[parent, LEFT] == 1


def test_no_generalisation_below_threshold():
    store = RuleStore(RERParams(t_gen=4.2))          # IG(R0, all) = 4.13 stays below
    generalisation_stream(store)
    assert store.masks[0, LEFT] == 1


def test_keep_parent_off_keeps_nothing_hidden():
    store = RuleStore(RERParams(keep_parent=False))
    generalisation_stream(store)
    assert store.masks[0, LEFT] == (1 << 0) | (1 << WALL)
    assert (store.status == HIDDEN).sum() == 0


def two_valued_rule(store):
    masks = encode(X0)
    masks[LEFT] = (1 << 0) | (1 << WALL)             # left in {empty, wall}
    return store.add_rule(0, masks)


def test_specialisation_step():
    # "unmatched": step 1 extracts no exact rule for left = wall (the two-valued rule covers
    # it); with "new" it would, and the shrink of step 2 would merge into that rule.
    store = RuleStore(RERParams(extract_if="unmatched"))
    k = two_valued_rule(store)
    # Step 1: left = wall, positive. Rule 1/0, all 1/0: IG(C, all) = 0 < 1, so it tries to
    # shrink: dropping empty gives 1/0 (IG 0), dropping wall 0/0 (IG < 0): no shrink is > 0.
    store.observe(with_value(LEFT, WALL), 0, True)
    assert store.status[k] == ACTIVE and store.masks[k, LEFT] == 17   # papers: it stays
    # Step 2: left = empty, negative. Rule 1/1, all 1/1: IG 0 < 1. "Drop empty" stays 1/0:
    # IG = log2(2/3) - log2(2/4) = 0.415 > 0, the best shrink: the rule becomes left = wall.
    store.observe(X0, 0, False)
    assert store.status[k] == ACTIVE
    assert store.masks[k, LEFT] == 1 << WALL
    assert store.stats(k) == (1.0, 0.0)
    assert store.n_rules == 1


def test_library_deletion_deletes_when_no_shrink_happens():
    store = RuleStore(RERParams(deletion="library", extract_if="unmatched"))
    k = two_valued_rule(store)
    store.observe(with_value(LEFT, WALL), 0, True)   # as step 1 above: no shrink is > 0
    assert store.status[k] == FREE and store.n_rules == 0


def test_deletion_when_shrinking_would_empty_a_dimension():
    for deletion in ("paper", "library"):
        store = RuleStore(RERParams(deletion=deletion))
        k = store.add_rule(1, encode(X0))            # one value everywhere: cannot shrink
        store.observe(X0, 1, False)                  # 0/1 against all 0/1: IG 0 < 1
        assert store.status[k] == FREE, deletion
    store = RuleStore()
    k = store.add_rule(1, encode(X0), pm=5.0)        # a good exact rule survives
    store.observe(X0, 1, False)                      # 5/1 vs 0/1: IG = log2(6/8 * 3) > 1
    assert store.status[k] == ACTIVE


def test_density_deletion():
    # A rule last matched at step 1 goes once last/now <= 0.01, checked at episode ends.
    store = RuleStore()
    store.observe(X0, 0, True)                       # step 1: extracted, last match 1
    for step in range(2, 101):
        store.observe(FAR, 1, False)                 # another action: no rule involved
        if step in (99, 100):
            store.end_episode()
            assert store.n_rules == (1 if step == 99 else 0), step   # 1/99 > .01, 1/100 not
    store2 = RuleStore(RERParams(density=0.005))
    store2.observe(X0, 0, True)
    for _ in range(99):
        store2.observe(FAR, 1, False)
    store2.end_episode()
    assert store2.n_rules == 1


def test_density_deletion_frees_hidden_predecessors():
    store = RuleStore()
    generalisation_stream(store)                    # 103 steps; R0' and R1 last matched 103/102
    for _ in range(20_000):
        store.observe(FAR, 1, False)
    store.end_episode()
    assert store.n_rules == 0 and (store.status != FREE).sum() == 0


def random_stream(seed, n):
    # 72 states (up in 2 values, survivor and charger in 6); action 0 succeeds where survivor
    # and charger are both code 0, whatever "up" says: rare enough (1/36) for IG > 4.
    rng = np.random.default_rng(seed)
    codes = np.zeros((n, N_FEATURES), dtype=np.int64)
    codes[:, 0] = rng.integers(0, 2, n)
    codes[:, 5] = rng.integers(0, 6, n)
    codes[:, 6] = rng.integers(0, 6, n)
    actions = rng.integers(0, 4, n)
    positive = (codes[:, 5] == 0) & (codes[:, 6] == 0) & (actions == 0)
    ends = np.zeros(n, dtype=bool)
    ends[199::200] = True
    ends[-1] = True
    return codes, actions, positive, ends


def snapshot(store):
    return [(r.action, r.masks, r.pm, r.nm) for r in store.rules()]


def test_replay_equals_step_by_step_and_is_deterministic():
    stream = random_stream(0, 20_000)
    a, b, c = RuleStore(), RuleStore(), RuleStore(capacity=2)
    a.replay(*stream)
    b.replay(*stream)
    codes, actions, positive, ends = stream
    for t in range(len(actions)):
        c.observe(codes[t], actions[t], positive[t])
        if ends[t]:
            c.end_episode()
    assert snapshot(a) == snapshot(b) == snapshot(c)
    assert a.n_rules > 0
    # "up" does not matter on this stream: a rule allowing both its values appears.
    assert any(r.masks[0] == 0b11 and r.action == 0 for r in a.rules())


def test_statistics_survive_renormalisation():
    store = RuleStore(RERParams(decay=0.5, t_gen=1e9, t_shrink=-1e9))
    k = store.add_rule(0, encode(X0), pm=5.0)
    for _ in range(400):                             # 0.5**400: far past the renormalisation
        store.observe(FAR, 1, False)
        store.end_episode()
        store.observe(X0, 0, True)
    pm, nm = store.stats(k)
    assert pm == pytest.approx(2.0) and nm == 0.0    # the fixed point of pm = 0.5 pm + 1
    assert np.isfinite(store.pm).all()


def test_bad_parameters():
    with pytest.raises(ValueError, match="deletion"):
        RERParams(deletion="sometimes")
    with pytest.raises(ValueError, match="extract_if"):
        RERParams(extract_if="always")
    with pytest.raises(ValueError, match="decay"):
        RERParams(decay=0.0)
    with pytest.raises(ValueError, match="masks"):
        RuleStore().add_rule(0, np.zeros(N_FEATURES, dtype=np.int64))


def structured_stream(seed, n):
    """Steps whose outcome depends on the action and one feature (survivor's direction),
    the other features drifting over few values: rules are extracted, generalise, shrink,
    merge and are deleted, hidden predecessors come back, slots are freed and reused."""
    rng = np.random.default_rng(seed)
    codes = np.zeros((n, N_FEATURES), dtype=np.int64)
    codes[:, 0] = rng.integers(0, 3, n)              # up
    codes[:, 2] = rng.integers(0, 5, n)              # left
    codes[:, 5] = rng.integers(2, 6, n)              # survivor: up, down, left, right
    codes[:, 7] = rng.integers(0, 4, n)              # battery
    actions = rng.integers(0, 4, n)
    towards = actions == codes[:, 5] - 2
    positive = rng.random(n) < np.where(towards, 0.8, 0.05)
    ends = np.zeros(n, dtype=bool)
    lengths = np.cumsum(rng.integers(20, 60, n // 20))
    ends[lengths[lengths < n]] = True
    ends[-1] = True
    return codes, actions, positive, ends


RULE_FIELDS = ("masks", "action", "status", "parent", "last", "pm", "nm", "vpm", "vnm")
# Thresholds that exercise every path of refinement on structured_stream: generalisation with
# hidden predecessors, shrinks, merges, both deletion rules and both extraction tests, density
# deletion, renormalisation (decay 0.5 passes 1e100 within the stream).
STREAM_PARAMS = [
    RERParams(),
    RERParams(t_gen=1.0, t_shrink=0.5),
    RERParams(t_gen=0.5, t_shrink=0.3, deletion="library", extract_if="unmatched"),
    RERParams(t_gen=1.0, t_shrink=0.5, keep_parent=False, decay=0.5, density=0.05),
]


def same_store(a, b):
    n = a.meta[0]
    return (all(np.array_equal(getattr(a, f)[:n], getattr(b, f)[:n]) for f in RULE_FIELDS)
            and np.array_equal(a.meta[:4], b.meta[:4])      # used, active, hidden, now
            and np.array_equal(a.all_stats, b.all_stats)
            and np.array_equal(a.scale, b.scale))


def index_is_rebuilt_index(store):
    """The index kept up to date step by step equals one built afresh from the rules."""
    s = store.kernel_arrays
    fresh = s._replace(**{f: getattr(s, f).copy() for f in INDEX_FIELDS}, meta=s.meta.copy())
    _rebuild_index(fresh)
    general = np.zeros(s.vbits.shape[1] * 64, dtype=bool)
    general[: store.meta[0]] = [store.status[i] != FREE and
                                any(bin(int(m)).count("1") > 1 for m in store.masks[i])
                                for i in range(store.meta[0])]
    bits = np.unpackbits(s.vbits.view(np.uint8), axis=1, bitorder="little")
    fresh_bits = np.unpackbits(fresh.vbits.view(np.uint8), axis=1, bitorder="little")
    same_bits = np.array_equal(bits[:, general], fresh_bits[:, general]) and all(
        np.array_equal(getattr(s, f), getattr(fresh, f)) for f in ("gbits", "gact", "gsum", "occ"))

    def chained(t):
        return sorted(i for b in range(t.head.size) for i in _follow(t.nxt, t.head[b]))

    non_free = np.flatnonzero(store.status != FREE).tolist()
    lru = list(_follow(s.lru_next, store.meta[M_FIRST]))
    no_free_below_hint = all(s.occ[w] == -1 for w in range(store.meta[M_HINT]))
    return (same_bits and chained(s) == chained(fresh) == non_free and no_free_below_hint
            and sorted(lru) == np.flatnonzero(store.status == ACTIVE).tolist()
            and all(np.diff(store.last[lru]) >= 0))


INDEX_FIELDS = ("vbits", "gbits", "gact", "gsum", "occ", "head", "nxt", "ckey", "lru_prev",
                "lru_next")


def _follow(nxt, k):
    while k >= 0:
        yield int(k)
        k = nxt[k]


@pytest.mark.parametrize("params", STREAM_PARAMS, ids=range(len(STREAM_PARAMS)))
def test_the_index_finds_what_the_scan_finds(params):
    stream = structured_stream(1, 30_000)
    indexed = RuleStore(params, capacity=2)
    scanned = RuleStore(params, capacity=2, reference=True)
    indexed.replay(*stream)
    scanned.replay(*stream)
    assert same_store(indexed, scanned)
    assert index_is_rebuilt_index(indexed)
    assert indexed.n_rules > 50 and indexed.capacity >= 512


def test_the_index_matches_as_the_scan_step_by_step():
    params = STREAM_PARAMS[1]
    codes, actions, positive, ends = structured_stream(2, 6_000)
    indexed = RuleStore(params, capacity=2)
    scanned = RuleStore(params, capacity=2, reference=True)
    saw_hidden = False
    for t in range(len(actions)):
        for x in (codes[t], codes[t - 1]):
            hit, best = indexed.match_actions(x)
            hit_ref, best_ref = scanned.match_actions(x)
            assert np.array_equal(hit, hit_ref) and np.array_equal(best, best_ref), t
        assert indexed.observe(codes[t], actions[t], positive[t]) == \
            scanned.observe(codes[t], actions[t], positive[t])
        if ends[t]:
            indexed.end_episode()
            scanned.end_episode()
        saw_hidden |= indexed.meta[2] > 0
    assert same_store(indexed, scanned) and index_is_rebuilt_index(indexed) and saw_hidden
    # Rules put in by hand, and duplicates of active conditions, are indexed too.
    k = indexed.add_rule(1, encode(codes[0]))
    scanned.add_rule(1, encode(codes[0]))
    assert indexed.match_actions(codes[0])[0][1] and index_is_rebuilt_index(indexed)
    assert same_store(indexed, scanned) and indexed.status[k] == ACTIVE


def test_the_rules_learnt_are_those_of_the_scanning_store_before_the_index():
    # Computed with the store of commit 6f5044c, which scanned every rule at every step.
    store = RuleStore(STREAM_PARAMS[1], capacity=2)
    store.replay(*structured_stream(0, 30_000))
    assert store.meta[:3].tolist() == [1780, 454, 1271]     # slots used, active, hidden
    rules = repr([(r.action, r.masks, r.pm, r.nm) for r in store.rules()])
    assert hashlib.sha256(rules.encode()).hexdigest()[:16] == "8030afd50248d805"
