"""Ceilings and floors on the held-out layouts: what an optimal agent and random play reach.

    python -m benchmarks.scripts.ceilings                          # thesis preset sizes, v1, seed 0
    python -m benchmarks.scripts.ceilings --reward-rescue 20 --seeds 0 1 2 3 4

For each evaluation seed, on the layouts of ``dzenv.evaluate.evaluate_policy(..., n, seed)``:
the rescue-objective and the return-objective oracles' rescue rate and return (as evaluated,
episodes played), uniform random play (the ``random`` agent), how many survivors a BFS from the
start can reach at all, an independent exact search of the best rescue count (breadth-first
over (cell, rescued set, battery) with ``step_world`` on concrete grids, within the step
limit), and how many held-out start layouts a training run of N episodes would have seen.

Normalised return: ``(return - random) / (return-objective oracle - random)``, 0 for uniform
random play and 1 for the best return any policy reaches (``normalised_return``).
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from collections import deque

import numpy as np
from numba import njit

from agents import make_agent
from agents.oracle import OracleAgent
from benchmarks.stats import bootstrap_ci
from dzenv.batch import StateBatch
from dzenv.config import EnvConfig
from dzenv.env import DisasterZoneEnv
from dzenv.evaluate import eval_seed, evaluate_policy
from dzenv.world import OBSTACLE, SURVIVOR, is_terminal, sample_layout, step_world

FORMULA = ("normalised return = (return - random return) / (return-optimal oracle return - "
           "random return): 0 = uniform random play, 1 = the best return any policy reaches")


def normalised_return(ret, random_ret, oracle_ret):
    """0 for uniform random play, 1 for the return-objective oracle (on the same layouts)."""
    gap = np.asarray(oracle_ret, dtype=float) - np.asarray(random_ret, dtype=float)
    if np.any(gap <= 0):
        raise ValueError(f"the oracle's return must exceed random play's; got oracle "
                         f"{oracle_ret!r}, random {random_ret!r}")
    return (np.asarray(ret, dtype=float) - random_ret) / gap


def heldout_layouts(cfg: EnvConfig, n: int, seed: int):
    """``(grid, (row, col))`` of each held-out episode's start, as ``evaluate_policy`` plays it."""
    env = DisasterZoneEnv(**cfg.kwargs())
    out = []
    for i in range(n):
        env.reset(seed=eval_seed(seed, i))
        s = env.get_state()
        out.append((s.grid.copy(), tuple(int(x) for x in s.agent_pos)))
    return out


def reachable_survivors(grid, pos, thesis: bool) -> int:
    """Survivors a walk from ``pos`` can reach, ignoring battery and steps (v1: around
    obstacles; thesis rules walk onto them)."""
    n_rows, n_cols = grid.shape
    seen, todo, found = {pos}, deque([pos]), 0
    while todo:
        r, c = todo.popleft()
        found += grid[r, c] == SURVIVOR
        for dr, dc in ((-1, 0), (1, 0), (0, -1), (0, 1)):
            nxt = (r + dr, c + dc)
            if 0 <= nxt[0] < n_rows and 0 <= nxt[1] < n_cols and nxt not in seen \
                    and (thesis or grid[nxt] != OBSTACLE):
                seen.add(nxt)
                todo.append(nxt)
    return int(found)


@njit(cache=True)
def _search(grid, row, col, max_battery, battery_cap, max_steps, thesis, rewards):
    """The most survivors any action sequence rescues: breadth-first over (cell, rescued set,
    battery), each layer one step, so a state is reached within the limit iff its first
    reach is; terminal states are not expanded."""
    n_rows, n_cols = grid.shape
    k = 0
    for v in grid.ravel():
        if v == SURVIVOR:
            k += 1
    surv = np.empty(k, np.int64)
    j = 0
    for p in range(n_rows * n_cols):
        if grid[p // n_cols, p % n_cols] == SURVIVOR:
            surv[j] = p
            j += 1
    seen = np.zeros((n_rows * n_cols, 1 << k, battery_cap + 1), np.bool_)
    frontier = [(row * n_cols + col, 0, max_battery)]
    seen[row * n_cols + col, 0, max_battery] = True
    best = 0
    for _ in range(max_steps):
        nxt = []
        for p, m, b in frontier:
            left = k
            for i in range(k):
                if m & (1 << i):
                    left -= 1
            if is_terminal(left, b):
                continue
            g = grid.copy()
            for i in range(k):
                if m & (1 << i):
                    g[surv[i] // n_cols, surv[i] % n_cols] = 0
            for a in range(4):
                g2 = g.copy()
                r2, c2, b2, _, _, resc = step_world(g2, p // n_cols, p % n_cols, b, a,
                                                    max_battery, thesis, rewards)
                p2, m2 = r2 * n_cols + c2, m
                if resc:
                    for i in range(k):
                        if surv[i] == p2:
                            m2 = m | (1 << i)
                b2 = min(max(b2, 0), battery_cap)
                if not seen[p2, m2, b2]:
                    seen[p2, m2, b2] = True
                    nxt.append((p2, m2, b2))
                    n = 0
                    for i in range(k):
                        if m2 & (1 << i):
                            n += 1
                    best = max(best, n)
        frontier = nxt
        if len(frontier) == 0:
            break
    return best


def exact_best_rescues(grid, pos, cfg: EnvConfig) -> int:
    return int(_search(np.ascontiguousarray(grid, dtype=np.int8), pos[0], pos[1],
                       cfg.max_battery, cfg.battery_cap, cfg.max_steps, cfg.thesis,
                       cfg.rewards))


def n_layouts(cfg: EnvConfig) -> int:
    """How many distinct start layouts ``sample_layout`` can draw."""
    cells = cfg.n_rows * cfg.n_cols - (1 if cfg.corner else 0)
    out = 1
    for count in (cfg.n_obstacles, cfg.n_survivors, cfg.n_chargers):
        out *= math.comb(cells, count)
        cells -= count
    return out * (1 if cfg.corner else cells)


@njit(cache=True)
def _sample_layouts(rng, n, n_rows, n_cols, n_obstacles, n_survivors, n_chargers, corner):
    out = np.empty((n, n_rows * n_cols + 1), np.int8)
    for i in range(n):
        grid, r, c = sample_layout(rng, n_rows, n_cols, n_obstacles, n_survivors, n_chargers,
                                   corner)
        out[i, :-1] = grid.ravel()
        out[i, -1] = r * n_cols + c
    return out


def layout_key(grid, pos) -> bytes:
    n_cols = grid.shape[1]
    return grid.astype(np.int8).tobytes() + bytes([pos[0] * n_cols + pos[1]])


def training_layouts(cfg: EnvConfig, n: int, train_seed: int) -> set[bytes]:
    """``n`` layouts drawn with ``sample_layout`` from a fresh ``default_rng(train_seed)``. The
    qtable learner draws its layouts from the same generator between its action draws, so this
    is the same distribution and size of set, not the very same layouts."""
    rows = _sample_layouts(np.random.default_rng(train_seed), n, cfg.n_rows, cfg.n_cols,
                           cfg.n_obstacles, cfg.n_survivors, cfg.n_chargers, cfg.corner)
    return {row.tobytes() for row in rows}


def measure(cfg: EnvConfig, n: int, seed: int, training: dict) -> dict:
    """One evaluation seed's figures; ``training`` maps (train seed, N) to a layout set."""
    layouts = heldout_layouts(cfg, n, seed)
    survivors = np.array([(g == SURVIVOR).sum() for g, _ in layouts])
    row = {"seed": seed}
    t0 = time.perf_counter()
    for objective in ("rescue", "return"):
        oracle = OracleAgent(cfg, objective=objective)
        res = evaluate_policy(oracle.predict, cfg, n, seed)
        row[f"{objective}_rescue"], row[f"{objective}_return"] = (res["rescue_rate"],
                                                                  res["mean_return"])
        if objective == "rescue":
            starts = StateBatch(np.array([g for g, _ in layouts]), [p[0] for _, p in layouts],
                                [p[1] for _, p in layouts], np.full(n, cfg.max_battery),
                                np.zeros(n, np.int64))
            plan_rescued = np.array([oracle.decode(v)[0] for v in oracle.value(starts)])
    row["oracle_s"] = time.perf_counter() - t0
    res = evaluate_policy(make_agent("random", cfg, seed=seed).predict, cfg, n, seed)
    row["random_rescue"], row["random_return"] = res["rescue_rate"], res["mean_return"]
    reach = np.array([reachable_survivors(g, p, cfg.thesis) for g, p in layouts])
    exact = np.array([exact_best_rescues(g, p, cfg) for g, p in layouts])
    row["all_reachable"] = float((reach == survivors).mean())
    row["none_reachable"] = float((reach == 0).mean())
    row["survivors_reachable"] = float(reach.sum() / survivors.sum())
    row["reach_rate"] = float((reach / survivors).mean())
    row["exact_rate"] = float((exact / survivors).mean())
    row["plan_rate"] = float((plan_rescued / survivors).mean())
    row["plan_vs_exact_layouts"] = int((plan_rescued != exact).sum())
    row["plan_vs_reach_layouts"] = int((plan_rescued != reach).sum())
    keys = [layout_key(g, p) for g, p in layouts]
    row["overlap"] = {}
    for (train_seed, n_train), seen in training.items():
        hit = np.array([k in seen for k in keys])
        row["overlap"][train_seed, n_train] = (int(hit.sum()), len(seen))
        if train_seed == seed:  # the study pairs training seed k with evaluation seed k
            row["unseen_plan_rate", n_train] = float((plan_rescued / survivors)[~hit].mean())
    return row


def _ci(values, digits: int = 3) -> str:
    point, low, high = bootstrap_ci(values)
    return f"{point:.{digits}f} [{low:.{digits}f}, {high:.{digits}f}]"


def report(cfg: EnvConfig, n: int, rows: list[dict]) -> str:
    out = [f"Config: {cfg.kwargs()}", "",
           f"{n} held-out layouts per seed (`evaluate_policy(..., {n}, seed)`).", "",
           "| seed | rescue-obj. oracle rescue | its return | return-obj. oracle rescue | "
           "its return | random rescue | random return | rescue-obj. norm. return |",
           "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        norm = normalised_return(r["rescue_return"], r["random_return"], r["return_return"])
        out.append(f"| {r['seed']} | {r['rescue_rescue']:.3f} | {r['rescue_return']:.1f} | "
                   f"{r['return_rescue']:.3f} | {r['return_return']:.1f} | "
                   f"{r['random_rescue']:.3f} | {r['random_return']:.1f} | {norm:.3f} |")
    if len(rows) > 1:
        col = {k: [r[k] for r in rows] for k in rows[0] if isinstance(k, str)}
        norms = [normalised_return(r["rescue_return"], r["random_return"], r["return_return"])
                 for r in rows]
        out.append(f"| mean [95% CI] | {_ci(col['rescue_rescue'])} | "
                   f"{_ci(col['rescue_return'], 1)} | {_ci(col['return_rescue'])} | "
                   f"{_ci(col['return_return'], 1)} | {_ci(col['random_rescue'])} | "
                   f"{_ci(col['random_return'], 1)} | {_ci(norms)} |")
    out += ["", FORMULA, "",
            "| seed | all survivors reachable | none reachable | survivors reachable | "
            "BFS-reachable rate | exact-search rate | oracle plan rate | plan - exact | "
            "layouts plan != exact | layouts plan != BFS |",
            "|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        out.append(f"| {r['seed']} | {r['all_reachable']:.3f} | {r['none_reachable']:.3f} | "
                   f"{r['survivors_reachable']:.3f} | {r['reach_rate']:.3f} | "
                   f"{r['exact_rate']:.3f} | {r['plan_rate']:.3f} | "
                   f"{r['plan_rate'] - r['exact_rate']:+.4f} | {r['plan_vs_exact_layouts']} | "
                   f"{r['plan_vs_reach_layouts']} |")
    out += ["", "BFS-reachable: survivors a walk from the start reaches, ignoring battery and "
            "steps (an upper bound). Exact search: breadth-first over (cell, rescued set, "
            "battery) on concrete grids within the step limit. Oracle plan: the rescue count "
            "of the rescue-objective plan's value at the start state.", "",
            f"Held-out start layouts among N training layouts ({n_layouts(cfg):,} possible "
            "layouts; N drawn by `sample_layout` from a fresh `default_rng(train seed)`, "
            "the generator and distribution the qtable learner draws from, though its draws "
            "interleave with action draws, so not its very layouts):", "",
            "| seed | N training episodes | held-out layouts seen, per train seed | mean share | "
            "expected share 1-(1-1/L)^N | oracle plan rate on the unseen (train seed = seed) |",
            "|---|---|---|---|---|---|"]
    n_trains = sorted({n_train for _, n_train in rows[0]["overlap"]})
    for r in rows:
        for n_train in n_trains:
            hits = {s: h for (s, nt), (h, _) in r["overlap"].items() if nt == n_train}
            expect = -math.expm1(n_train * math.log1p(-1 / n_layouts(cfg)))
            unseen = r.get(("unseen_plan_rate", n_train))
            listed = ", ".join(f"{s}: {h}" for s, h in hits.items())
            out.append(f"| {r['seed']} | {n_train:,} | {listed} | "
                       f"{np.mean(list(hits.values())) / n:.4f} | {expect:.4f} | "
                       f"{'-' if unseen is None else f'{unseen:.3f}'} |")
    distinct = {key: d for key, (_, d) in rows[0]["overlap"].items()}
    out += ["", "Distinct layouts among the N drawn, per (train seed, N): "
            + ", ".join(f"{key}: {d:,}" for key, d in distinct.items())]
    return "\n".join(out)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--rules", choices=["v1", "thesis"], default="v1")
    ap.add_argument("--reward-rescue", type=float, default=None,
                    help="rescue reward (default: the thesis's 4)")
    ap.add_argument("--reward-move", type=float, default=None)
    ap.add_argument("--reward-obstacle", type=float, default=None)
    ap.add_argument("--size", type=int, default=4)
    ap.add_argument("--n-obstacles", type=int, default=5)
    ap.add_argument("--n-survivors", type=int, default=4)
    ap.add_argument("--n-chargers", type=int, default=2)
    ap.add_argument("--max-battery", type=int, default=20)
    ap.add_argument("--max-steps", type=int, default=100)
    ap.add_argument("--episodes", type=int, default=1000, help="held-out layouts per seed")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0], help="evaluation seeds")
    ap.add_argument("--train-episodes", type=int, nargs="+", default=[1_000_500],
                    help="training layouts to count the held-out overlap in")
    ap.add_argument("--train-seeds", type=int, nargs="+", default=[0],
                    help="training runs' seeds (the qtable agent's generator seed)")
    args = ap.parse_args(argv)
    rewards = {f"reward_{k}": getattr(args, f"reward_{k}")
               for k in ("move", "obstacle", "rescue") if getattr(args, f"reward_{k}") is not None}
    try:
        cfg = EnvConfig(size=args.size, n_obstacles=args.n_obstacles,
                        n_survivors=args.n_survivors, n_chargers=args.n_chargers,
                        max_battery=args.max_battery, max_steps=args.max_steps,
                        rules=args.rules, **rewards)
        if any(n < 1 for n in args.train_episodes) or any(s < 0 for s in args.train_seeds):
            raise ValueError(f"--train-episodes must be positive and --train-seeds >= 0, got "
                             f"{args.train_episodes} and {args.train_seeds}")
        training = {(s, n): training_layouts(cfg, n, s)
                    for s in args.train_seeds for n in args.train_episodes}
        rows = []
        for seed in args.seeds:
            t0 = time.perf_counter()
            rows.append(measure(cfg, args.episodes, seed, training))
            print(f"seed {seed}: {time.perf_counter() - t0:.1f} s", file=sys.stderr)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(report(cfg, args.episodes, rows))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
