"""Is the exact oracle exact on a world of the ladder, and what does a layout cost it?

    python -m benchmarks.scripts.oracle_check --world battery8 --layouts 200
    python -m benchmarks.scripts.oracle_check --world battery8 --slip --layouts 20 --rollouts 1000

Deterministic moves: on each held-out layout (``dzenv.evaluate``'s, of ``--seed``) the rescue
oracle's planned count against an independent search (``benchmarks.scripts.ceilings``:
breadth-first over (cell, rescued set, battery) on concrete grids with ``step_world``), with
the CPU seconds and the plan's memory per layout. Under slip: the oracle's own expected rescues,
return and episode length (its policy's distribution carried forward exactly,
``OracleAgent.outcome``) against a Monte Carlo estimate of the same policy (``--rollouts``
episodes per layout): a z-score per layout, which should look like draws of a standard normal.
Losses are rare events (a flat battery a few episodes in a thousand, costing several survivors
and thousands of return), so a sample's own variance is a poor scale: most samples hold too
few of them and read as too good. The rescues and the length are bounded, and their z-scores
take the largest variance a variable within those bounds can have at the exact mean
(Bhatia-Davis: (max - mean)(mean - min)), a conservative scale; the return's use the sample's
variance, which the rare losses can leave too small.
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np

from agents.oracle import OracleAgent, plan_bytes
from benchmarks.scripts.ceilings import exact_best_rescues, heldout_layouts
from dzenv.batch import StateBatch
from dzenv.env import DisasterZoneEnv
from dzenv.layout import format_grid
from dzenv.rollout import rollout
from dzenv.world import SURVIVOR
from dzenv.worlds import WORLDS, world


def _start(grid, pos, cfg) -> StateBatch:
    return StateBatch(grid[None], [pos[0]], [pos[1]], [cfg.max_battery], [0])


def deterministic(cfg, layouts) -> str:
    mismatches, seconds, rescued, possible = 0, [], 0, 0
    OracleAgent(cfg).best_value(*layouts[0], steps_left=cfg.max_steps)  # compile, untimed
    for grid, pos in layouts:
        oracle = OracleAgent(cfg)  # a fresh cache: every layout planned, and timed, cold
        t0 = time.process_time()
        planned, _ = oracle.best_value(grid, pos, steps_left=cfg.max_steps)
        seconds.append(time.process_time() - t0)
        exact = exact_best_rescues(grid, pos, cfg)
        mismatches += planned != exact
        rescued += planned
        possible += int((grid == SURVIVOR).sum())
    s = np.array(seconds)
    return (f"{len(layouts)} layouts: the oracle's planned rescues differ from the independent "
            f"search on {mismatches}; planned {rescued} of {possible} survivors "
            f"({rescued / possible:.4f}); CPU s per layout median {np.median(s):.3f}, 95th "
            f"percentile {np.percentile(s, 95):.3f}, max {s.max():.3f} (layout {s.argmax()}); "
            f"plan {plan_bytes(cfg) / 2**20:.1f} MiB per layout")


def monte_carlo(cfg, layouts, rollouts: int, seed: int) -> str:
    zs = {"rescued": [], "return": [], "steps": []}
    # Where every rollout gave the same figure there is no sampling error to scale by: those
    # layouts are left out of the z-scores and their largest difference is printed instead.
    constant = {name: [] for name in zs}
    lines = []
    for i, (grid, pos) in enumerate(layouts):
        oracle = OracleAgent(cfg)  # one layout's plans in memory at a time
        expected = oracle.outcome(_start(grid, pos, cfg), steps_left=cfg.max_steps)[0]
        # The layout fixed, so that only the slips differ between its episodes.
        fixed = cfg.replace(layout=format_grid(grid, pos))
        seeds = [seed * 1_000_003 + i * 10_007 + j for j in range(rollouts)]
        ro = rollout(lambda: DisasterZoneEnv(**fixed.kwargs()), seeds,  # noqa: B023
                     oracle.predict)
        rescued, returns, lengths = ro.rescued, ro.returns, ro.lengths
        start = int((grid == SURVIVOR).sum())
        bounds = {"rescued": (0, start), "steps": (0, cfg.max_steps), "return": None}
        for name, values, exact in (("rescued", rescued, expected[0]),
                                    ("return", returns, expected[1]),
                                    ("steps", lengths, expected[2])):
            se = values.std(ddof=1) / np.sqrt(rollouts)
            if bounds[name] is not None:
                lo, hi = bounds[name]
                se = np.sqrt(max((hi - exact) * (exact - lo), 0.0) / rollouts)
            if se == 0:
                constant[name].append(abs(values.mean() - exact))
                lines.append(f"  layout {i}: {name} exact {exact:.4f}, every rollout "
                             f"{values.mean():.4f}")
                continue
            z = (values.mean() - exact) / se
            zs[name].append(z)
            lines.append(f"  layout {i}: {name} exact {exact:.4f}, Monte Carlo "
                         f"{values.mean():.4f} +- {se:.4f} (z {z:+.2f})")
    out = []
    for name in zs:
        if constant[name]:
            out.append(f"{name}: every rollout alike on {len(constant[name])} layouts, "
                       f"largest |exact - rollouts| {max(constant[name]):.4f}")
        if not zs[name]:
            continue
        z = np.array(zs[name])
        out.append(f"{name}: mean z {z.mean():+.3f} (a standard normal's mean of {len(z)} has "
                   f"sd {1 / np.sqrt(len(z)):.3f}), |z| > 2.58 on {(np.abs(z) > 2.58).sum()} of "
                   f"{len(z)} layouts, largest |z| {np.abs(z).max():.2f}")
    return "\n".join(lines + out)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--world", default="battery8", help=f"one of {', '.join(WORLDS)}")
    ap.add_argument("--slip", action="store_true", help="the world's slip variant (Monte Carlo)")
    ap.add_argument("--layouts", type=int, default=200, help="held-out layouts")
    ap.add_argument("--rollouts", type=int, default=1000, help="episodes per layout under slip")
    ap.add_argument("--seed", type=int, default=0, help="evaluation seed of the layouts")
    args = ap.parse_args(argv)
    try:
        cfg = world(args.world, slip=args.slip)
        if args.layouts < 1 or args.rollouts < 2:
            raise ValueError(f"--layouts must be >= 1 and --rollouts >= 2, got {args.layouts} "
                             f"and {args.rollouts}")
        OracleAgent(cfg)  # refuses, in one line, a world whose plan would not fit
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    layouts = heldout_layouts(cfg, args.layouts, args.seed)
    print(f"{args.world}{' slip ' + str(cfg.slip) if args.slip else ''}, held-out layouts of "
          f"seed {args.seed}")
    print(monte_carlo(cfg, layouts, args.rollouts, args.seed) if args.slip
          else deterministic(cfg, layouts))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
