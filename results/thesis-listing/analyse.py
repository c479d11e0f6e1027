"""Per-seed figures of a thesis-listing study: the validity triple in both check orders and the
numbers behind the collapse (Q-value scale, cluster sizes, the dominant rule, the agent's column).

    python results/thesis-listing/analyse.py results/thesis-listing [--preset thesis-listing]

Reads each seed's metrics.json, and where they are still on disk (they are not published) its
rules.json, the agent's q_table.npz and the training curve. Prints markdown tables.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import pandas as pd

from dzenv.keys import unpack_keys
from dzenv.world import ACTION_NAMES
from extractors.formats import read_rules_json


def seed_figures(out: Path, preset: str, agent: str, seed: int) -> dict | None:
    cell = out / f"cells/{preset}/{agent}/kmeans/seed{seed}"
    if not (cell / "metrics.json").is_file():
        return None
    m = json.loads((cell / "metrics.json").read_text())
    row = {"seed": seed,
           "thesis order": _triple(m, "_thesis_order"),
           "obstacle-first": _triple(m, "_obstacle_first"),
           "states": m["n_conditions"], "lines": m["text_lines"],
           "largest rule": f"{100 * m['largest_rule_share']:.2f}% "
                           f"{ACTION_NAMES[int(m['largest_rule_action'])]}"}
    folder = out / f"agents/{preset}/{agent}/seed{seed}"
    table = folder / "agent" / "q_table.npz"
    if table.is_file():
        with np.load(table, allow_pickle=False) as npz:
            keys, q = npz["keys"], npz["values"]
        n = len(keys)
        grids, rows, cols, _ = unpack_keys(keys, 4, 4, 1)
        mag = np.abs(q).max(axis=1)
        row.update({"max abs Q": f"{mag.max():.3g}",
                    "99.9% of abs Q below": f"{np.quantile(mag, 0.999):.3g}",
                    "median abs Q": f"{np.median(mag):.3g}",
                    "all-zero rows": int((q == 0).all(axis=1).sum()),
                    "agent in left column": f"{100 * (cols == 0).mean():.2f}%",
                    "in right column": f"{100 * (cols == 3).mean():.2f}%",
                    "in top row": f"{100 * (rows == 0).mean():.2f}%",
                    "table states": n})
        # Who holds the outlying Q-values: the top 0.1% by abs Q, on a charger at the border
        # (where bumping the wall charges +3 a step under thesis rules)?
        top = np.argsort(-mag)[:max(1, n // 1000)]
        on_charger = grids[top, rows[top], cols[top]] == 3
        border = (rows[top] % 3 == 0) | (cols[top] % 3 == 0)
        row["top 0.1% abs Q: on a border charger"] = f"{100 * (on_charger & border).mean():.1f}%"
        everywhere = (grids[np.arange(n), rows, cols] == 3) & ((rows % 3 == 0) | (cols % 3 == 0))
        row["all states: on a border charger"] = f"{100 * everywhere.mean():.1f}%"
        # What one action for every table state would score: bumps are static, steps onto
        # an obstacle are obstacle hits (thesis rules: the agent walks onto it).
        for a, (dr, dc) in ((2, (0, -1)), (3, (0, 1))):
            r, c = rows + dr, cols + dc
            wall = (r < 0) | (r > 3) | (c < 0) | (c > 3)
            inside = np.flatnonzero(~wall)
            obstacle = np.zeros(n, dtype=bool)
            obstacle[inside] = grids[inside, r[inside], c[inside]] == 1
            row[f"always {ACTION_NAMES[a]}: wall / obstacle"] = \
                f"{100 * wall.mean():.2f}% / {100 * obstacle.mean():.2f}%"
    rules_path = cell / "rules.json"
    if rules_path.is_file():
        rs = read_rules_json(rules_path)
        sizes = np.array([len(r.states) for r in rs.rules])
        top = rs.rules[int(np.argmax(sizes))]
        mean_q = np.array(top.stats["mean_q"])
        order = np.argsort(-mean_q)
        row.update({"clusters": len(sizes),
                    "cluster sizes": " ".join(str(s) for s in sorted(sizes, reverse=True)),
                    "other clusters' states": int(sizes.sum() - sizes.max()),
                    "dominant rule mean Q (U D L R)": " ".join(f"{v:.2f}" for v in mean_q),
                    "best - second": f"{ACTION_NAMES[order[0]]} by "
                                     f"{mean_q[order[0]] - mean_q[order[1]]:.2f} over "
                                     f"{ACTION_NAMES[order[1]]}"})
        if table.is_file():
            # Where the outliers live: |Q| of the states outside the dominant cluster.
            outside = np.setdiff1d(keys, top.states, assume_unique=True)
            idx = np.searchsorted(np.sort(keys), outside)
            mag_sorted = mag[np.argsort(keys)]
            if len(outside):
                row["median abs Q outside it"] = f"{np.median(mag_sorted[idx]):.3g}"
    curve = folder / "curve.csv"
    if curve.is_file():
        c = pd.read_csv(curve, usecols=["steps"])
        row.update({"training steps/episode": f"{c.steps.mean():.1f}",
                    "longest episode": int(c.steps.max())})
    row["rules' own mean return"] = f"{m['rules_mean_return']:.0f}"
    row["training s"] = f"{m['training_seconds']:.0f}"
    row["extraction s"] = f"{m['extraction_seconds']:.0f}"
    return row


def _triple(m: dict, suffix: str) -> str:
    return " / ".join(f"{m[k + suffix]:.2f}" for k in ("valid_pct", "obstacle_pct",
                                                        "static_pct"))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("out", type=Path)
    p.add_argument("--preset", default="thesis-listing")
    p.add_argument("--agent", default="qtable")
    p.add_argument("--seeds", type=int, nargs="+", default=list(range(5)))
    a = p.parse_args(argv)
    rows = [r for s in a.seeds if (r := seed_figures(a.out, a.preset, a.agent, s))]
    if not rows:
        print(f"no finished kmeans cells under {a.out}/cells/{a.preset}/{a.agent}",
              file=sys.stderr)
        return 2
    # Seeds as columns: easier to read than twenty columns side by side.
    names = list(dict.fromkeys(k for r in rows for k in r if k != "seed"))
    print("| figure | " + " | ".join(f"seed {r['seed']}" for r in rows) + " |")
    print("|---|" + "---|" * len(rows))
    for name in names:
        print(f"| {name} | " + " | ".join(str(r.get(name, "—")) for r in rows) + " |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
