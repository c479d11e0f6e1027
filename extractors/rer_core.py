"""The rule-learning core of Sun's RER (Rule Extraction and Refinement), free of any agent.

A condition holds, for each symbolic feature (``dzenv.features.FEATURES``), the set of allowed
values as a bitmask (bit ``v`` set = value code ``v`` allowed). A rule is condition -> action.
Each rule carries its positive/negative match statistics (PM, NM) and those of its one-value
variations: the conditions that differ from it by flipping one value of one feature. There are
``N_VARIATIONS`` (one per feature value) and variation ``j`` flips value ``VAR_VALUE[j]`` of
feature ``VAR_FEATURE[j]``: an expansion when the bit is clear, a shrink when it is set.

Rules live in a struct of arrays (``RuleStore``) so that the per-step work (matching, the
statistics of rules and variations, refinement) runs compiled in numba: a step touches every
rule of the chosen action, and the thesis preset runs millions of steps. See ``docs/rer.md``.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
from numba import njit

from dzenv.features import FEATURES
from dzenv.params import Declared, OneOf, Real, declared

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
# Slots of the meta array shared with the kernels.
M_USED, M_ACTIVE, M_HIDDEN, M_NOW = 0, 1, 2, 3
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


# --- compiled kernels ---------------------------------------------------------------------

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
def _alloc(status, meta):
    for i in range(meta[M_USED]):
        if status[i] == FREE:
            return i
    i = meta[M_USED]
    meta[M_USED] += 1
    return i


@njit(cache=True)
def _free_chain(i, status, parent, meta):
    """Free rule ``i`` and the hidden predecessors it keeps (density deletion)."""
    if status[i] == ACTIVE:
        meta[M_ACTIVE] -= 1
    else:
        meta[M_HIDDEN] -= 1
    status[i] = FREE
    p = parent[i]
    parent[i] = -1
    while p >= 0:
        status[p] = FREE
        meta[M_HIDDEN] -= 1
        q = parent[p]
        parent[p] = -1
        p = q


@njit(cache=True)
def _delete(i, status, parent, last, meta):
    """Delete active rule ``i``; its hidden predecessor, if any, comes back."""
    status[i] = FREE
    meta[M_ACTIVE] -= 1
    p = parent[i]
    parent[i] = -1
    if p >= 0:
        status[p] = ACTIVE
        last[p] = meta[M_NOW]
        meta[M_HIDDEN] -= 1
        meta[M_ACTIVE] += 1


@njit(cache=True)
def _find(masks, action, status, meta, cond, a, skip):
    """Index of an active rule of action ``a`` whose condition equals ``cond``, else -1."""
    for i in range(meta[M_USED]):
        if i == skip or status[i] != ACTIVE or action[i] != a:
            continue
        same = True
        for d in range(cond.size):
            if masks[i, d] != cond[d]:
                same = False
                break
        if same:
            return i
    return -1


@njit(cache=True)
def _observe(masks, action, status, parent, last, pm, nm, vpm, vnm, all_stats, meta, scale,
             params, n_values, var_feature, var_value, x, a, positive):
    """One step (x, a, positive): statistics, extraction, then refinement of the matched rules.

    ``meta[M_NOW]`` must already hold this step's number (1-based). The caller guarantees
    enough free capacity (``needs_room``). Returns the number of rules of action ``a`` that
    matched x before extraction."""
    t_gen, t_shrink = params[0], params[1]
    library_delete = params[4] > 0.5
    extract_unmatched = params[5] > 0.5
    keep_parent = params[6] > 0.5
    n_feat = x.size
    n_var = var_feature.size
    inc_p = scale[0] if positive else 0.0
    inc_n = scale[0] - inc_p
    all_stats[0, a] += inc_p
    all_stats[1, a] += inc_n
    now = meta[M_NOW]
    matched = np.empty(meta[M_USED], dtype=np.int64)
    n_matched = 0
    for i in range(meta[M_USED]):
        if status[i] == FREE or action[i] != a:
            continue
        misses = 0
        miss_dim = -1
        for d in range(n_feat):
            if (masks[i, d] >> x[d]) & 1 == 0:
                misses += 1
                miss_dim = d
                if misses > 1:
                    break
        if misses == 0:
            pm[i] += inc_p
            nm[i] += inc_n
            for j in range(n_var):
                # Every variation matches x except the one that drops x's own value.
                if var_value[j] != x[var_feature[j]]:
                    vpm[i, j] += inc_p
                    vnm[i, j] += inc_n
            if status[i] == ACTIVE:
                last[i] = now
                matched[n_matched] = i
                n_matched += 1
        elif misses == 1:
            # Only the expansion that adds x's value where it is missing matches x.
            off = 0
            for d in range(miss_dim):
                off += n_values[d]
            j = off + x[miss_dim]
            vpm[i, j] += inc_p
            vnm[i, j] += inc_n

    if positive:
        cond = np.empty(n_feat, dtype=np.int64)
        for d in range(n_feat):
            cond[d] = np.int64(1) << x[d]
        if (n_matched == 0) if extract_unmatched else (_find(masks, action, status, meta,
                                                             cond, a, -1) < 0):
            k = _alloc(status, meta)
            masks[k] = cond
            action[k] = a
            status[k] = ACTIVE
            parent[k] = -1
            last[k] = now
            pm[k] = 0.0
            nm[k] = 0.0
            vpm[k] = 0.0
            vnm[k] = 0.0
            meta[M_ACTIVE] += 1

    cond = np.empty(n_feat, dtype=np.int64)
    g = 1.0 / scale[0]
    for m in range(n_matched):
        i = matched[m]
        if status[i] != ACTIVE:  # deleted as a duplicate earlier in this loop
            continue
        ig_all = _ig(pm[i] * g, nm[i] * g, all_stats[0, a] * g, all_stats[1, a] * g)
        if ig_all > t_gen:
            best_j = -1
            best = -np.inf
            for j in range(n_var):
                d = var_feature[j]
                if (masks[i, d] >> var_value[j]) & 1 == 0:
                    v = _ig(vpm[i, j] * g, vnm[i, j] * g, pm[i] * g, nm[i] * g)
                    if v > best:
                        best, best_j = v, j
            if best_j >= 0 and best >= 0.0:
                _replace(i, best_j, True, keep_parent, cond, masks, action, status, parent,
                         last, pm, nm, vpm, vnm, meta, var_feature, var_value)
        elif ig_all < t_shrink:
            best_j = -1
            best = -np.inf
            for j in range(n_var):
                d = var_feature[j]
                if (masks[i, d] >> var_value[j]) & 1 == 1 and _popcount(masks[i, d]) > 1:
                    v = _ig(vpm[i, j] * g, vnm[i, j] * g, pm[i] * g, nm[i] * g)
                    if v > best:
                        best, best_j = v, j
            if best_j >= 0 and best > 0.0:
                _replace(i, best_j, False, keep_parent, cond, masks, action, status, parent,
                         last, pm, nm, vpm, vnm, meta, var_feature, var_value)
            elif best_j < 0 or library_delete:
                _delete(i, status, parent, last, meta)
    return n_matched


@njit(cache=True)
def _replace(i, j, expand, keep_parent, cond, masks, action, status, parent, last, pm, nm,
             vpm, vnm, meta, var_feature, var_value):
    """Variation ``j`` of rule ``i`` takes its place (its statistics become the rule's; the new
    rule's own variations start from zero, their history being unknown)."""
    for d in range(cond.size):
        cond[d] = masks[i, d]
    cond[var_feature[j]] ^= np.int64(1) << var_value[j]
    if _find(masks, action, status, meta, cond, action[i], i) >= 0:
        # The variation already exists as a rule: the two merge into the existing one.
        _free_chain(i, status, parent, meta)
        return
    if expand and keep_parent:
        k = _alloc(status, meta)
        masks[k] = masks[i]
        action[k] = action[i]
        status[k] = HIDDEN
        parent[k] = parent[i]
        last[k] = last[i]
        pm[k] = pm[i]
        nm[k] = nm[i]
        vpm[k] = vpm[i]
        vnm[k] = vnm[i]
        parent[i] = k
        meta[M_HIDDEN] += 1
    masks[i] = cond
    pm[i] = vpm[i, j]
    nm[i] = vnm[i, j]
    vpm[i] = 0.0
    vnm[i] = 0.0


@njit(cache=True)
def _end_episode(status, parent, last, pm, nm, vpm, vnm, all_stats, meta, scale, params):
    decay, density = params[2], params[3]
    now = meta[M_NOW]
    scale[0] /= decay
    if scale[0] > _RENORMALISE_ABOVE:
        g = 1.0 / scale[0]
        scale[0] = 1.0
        all_stats *= g
        for i in range(meta[M_USED]):
            if status[i] != FREE:
                pm[i] *= g
                nm[i] *= g
                vpm[i] *= g
                vnm[i] *= g
    if now > 0:
        for i in range(meta[M_USED]):
            if status[i] == ACTIVE and last[i] / now <= density:
                _free_chain(i, status, parent, meta)


@njit(cache=True)
def _needs_room(meta, capacity):
    # A step adds at most one extracted rule and one hidden predecessor per matched rule.
    return capacity - meta[M_ACTIVE] - meta[M_HIDDEN] < meta[M_ACTIVE] + 1


@njit(cache=True)
def _replay(masks, action, status, parent, last, pm, nm, vpm, vnm, all_stats, meta, scale,
            params, n_values, var_feature, var_value, feats, actions, positive, episode_end,
            start):
    """Steps ``start..`` of a recorded stream; returns where it stopped (the end, or a step
    that needs more capacity first)."""
    capacity = status.size
    for t in range(start, actions.size):
        if _needs_room(meta, capacity):
            return t
        meta[M_NOW] += 1
        _observe(masks, action, status, parent, last, pm, nm, vpm, vnm, all_stats, meta,
                 scale, params, n_values, var_feature, var_value, feats[t], actions[t],
                 positive[t])
        if episode_end[t]:
            _end_episode(status, parent, last, pm, nm, vpm, vnm, all_stats, meta, scale,
                         params)
    return actions.size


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


class RuleStore:
    """RER's rules and their statistics, grown on demand; feed it with ``observe`` and
    ``end_episode`` (one step at a time) or ``replay`` (a recorded stream)."""

    def __init__(self, params: RERParams | None = None, capacity: int = 64):
        self.params = params or RERParams()
        self._params = self.params.kernel_array()
        self.all_stats = np.zeros((2, N_ACTIONS))  # match-all rule per action: PM row, NM row
        self.meta = np.zeros(4, dtype=np.int64)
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

    def _ensure_room(self) -> None:
        while _needs_room(self.meta, len(self.status)):
            self._allocate(2 * len(self.status))

    def _arrays(self):
        return (self.masks, self.action, self.status, self.parent, self.last, self.pm, self.nm,
                self.vpm, self.vnm, self.all_stats, self.meta, self.scale, self._params,
                N_VALUES, VAR_FEATURE, VAR_VALUE)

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
        self._ensure_room()
        self.meta[M_NOW] += 1
        x = np.ascontiguousarray(codes, dtype=np.int64)
        return int(_observe(*self._arrays(), x, int(action), bool(positive)))

    def add_rule(self, action: int, masks, pm: float = 0.0, nm: float = 0.0) -> int:
        """Put a rule in by hand (tests, seeding known rules); returns its slot."""
        masks = np.asarray(masks, dtype=np.int64)
        if masks.shape != (N_FEATURES,) or (masks <= 0).any() or (masks > FULL_MASKS).any():
            raise ValueError(f"masks must be {N_FEATURES} non-empty value bitmasks within "
                             f"{FULL_MASKS.tolist()}, got {masks.tolist()}")
        self._ensure_room()
        k = int(_alloc(self.status, self.meta))
        self.masks[k], self.action[k], self.status[k], self.parent[k] = masks, action, ACTIVE, -1
        self.last[k] = self.now
        self.pm[k], self.nm[k] = pm * self.scale[0], nm * self.scale[0]
        self.vpm[k] = self.vnm[k] = 0.0
        self.meta[M_ACTIVE] += 1
        return k

    def end_episode(self) -> None:
        _end_episode(self.status, self.parent, self.last, self.pm, self.nm, self.vpm, self.vnm,
                     self.all_stats, self.meta, self.scale, self._params)

    def replay(self, codes, actions, positive, episode_end) -> None:
        """A recorded stream: ``codes[T, N_FEATURES]``, ``actions[T]``, ``positive[T]``,
        ``episode_end[T]`` (True on an episode's last step)."""
        codes = np.ascontiguousarray(codes, dtype=np.int64)
        actions = np.ascontiguousarray(actions, dtype=np.int64)
        positive = np.ascontiguousarray(positive, dtype=np.bool_)
        episode_end = np.ascontiguousarray(episode_end, dtype=np.bool_)
        t = 0
        while t < len(actions):
            self._ensure_room()
            t = int(_replay(*self._arrays(), codes, actions, positive, episode_end, t))

    def match_actions(self, codes) -> tuple[np.ndarray, np.ndarray]:
        """For one state: per action, whether an active rule matches and the best success
        ratio among those that do (0 where none)."""
        x = np.ascontiguousarray(codes, dtype=np.int64)
        return _match(self.masks, self.action, self.status, self.pm, self.nm, self.meta, x)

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


@njit(cache=True)
def _match(masks, action, status, pm, nm, meta, x):
    hit = np.zeros(N_ACTIONS, dtype=np.bool_)
    best = np.zeros(N_ACTIONS)
    for i in range(meta[M_USED]):
        if status[i] != ACTIVE:
            continue
        ok = True
        for d in range(x.size):
            if (masks[i, d] >> x[d]) & 1 == 0:
                ok = False
                break
        if ok:
            a = action[i]
            r = (pm[i] + 1.0) / (pm[i] + nm[i] + 2.0)
            if not hit[a] or r > best[a]:
                best[a] = r
            hit[a] = True
    return hit, best
