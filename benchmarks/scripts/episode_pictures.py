"""A picture of one held-out episode per world of the ladder: the start layout, the path the
best planner there walks (the exact oracle where its plan fits in memory, else ``planner``),
where it rescued, charged and lost survivors, and its battery step by step.

    python -m benchmarks.scripts.episode_pictures --out docs/episodes

One PNG per world variant (``thesis``, ``battery8``, ``battery8-slip``, ``battery8-deadlines``,
``city16``), each of a held-out episode of evaluation seed 0: ``--episode``, or by default the
first where nearest-first rescues fewer than the planner (where planning shows), else 0.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

VARIANTS = {"thesis": ("thesis", {}), "battery8": ("battery8", {}),
            "battery8-slip": ("battery8", {"slip": True}),
            "battery8-deadlines": ("battery8", {"deadlines": True}),
            "city16": ("city16", {})}
_GRID_COLOURS = ("#f4f4f4", "#4d4d4d", "#e4572e", "#f3c623")  # by grid code


def play(cfg, agent, episode: int) -> dict:
    """One held-out episode: the start state, then per step the cell, battery and events."""
    from dzenv.batch import StateBatch
    from dzenv.env import DisasterZoneEnv
    from dzenv.evaluate import eval_seed

    env = DisasterZoneEnv(**cfg.kwargs())
    obs, info = env.reset(seed=eval_seed(0, episode))
    start = env.get_state()
    cells, batteries, rescued, lost = [start.agent_pos], [start.battery], [], []
    before = obs["grid"].copy()
    done = False
    while not done:
        batch = StateBatch.from_observations([obs], [info["steps"]])
        obs, _, terminated, truncated, info = env.step(int(agent.predict(batch)[0]))
        done = terminated or truncated
        cells.append(info["agent_pos"])
        batteries.append(info["battery"])
        gone = (before == 2) & (obs["grid"] != 2)
        for r, c in np.argwhere(gone):
            (rescued if (r, c) == info["agent_pos"] and info["rescued"] else lost).append(
                (int(r), int(c), info["steps"]))
        before = obs["grid"].copy()
    return {"start": start, "cells": cells, "batteries": batteries, "rescued": rescued,
            "lost": lost, "survivors": int((start.grid == 2).sum())}


def draw(name: str, cfg, agent_name: str, ep: dict, index: int, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colors import ListedColormap

    from dzenv.plumbing.files import save_figure

    start = ep["start"]
    n_rows, n_cols = start.grid.shape
    side = max(5.6, 0.42 * n_cols)
    fig, (ax, bx) = plt.subplots(2, 1, figsize=(side, side * 1.32),
                                 gridspec_kw={"height_ratios": [n_rows, max(2.2, n_rows / 3.2)]})
    ax.imshow(start.grid, cmap=ListedColormap(_GRID_COLOURS), vmin=0, vmax=3)
    ax.set_xticks(np.arange(-0.5, n_cols), minor=True)
    ax.set_yticks(np.arange(-0.5, n_rows), minor=True)
    ax.grid(which="minor", color="white", linewidth=1.5)
    ax.tick_params(which="both", length=0, labelbottom=False, labelleft=False)
    small = 7 if n_cols > 10 else 9
    if start.countdown is not None:
        for r, c in np.argwhere(start.countdown > 0):
            ax.text(c, r + 0.32, f"{start.countdown[r, c]}", ha="center", va="center",
                    fontsize=small - 2, color="black")
    ys = [p[0] for p in ep["cells"]]
    xs = [p[1] for p in ep["cells"]]
    # A small sideways offset per step keeps a path that doubles back readable.
    jitter = np.linspace(-0.18, 0.18, len(xs))
    ax.plot(np.array(xs) + jitter, np.array(ys) + jitter, color="#1f5fd1", linewidth=1.6,
            alpha=0.85)
    ax.plot(xs[0], ys[0], "o", color="#1f5fd1", markersize=9)  # start
    ax.plot(xs[-1], ys[-1], "s", color="#1f5fd1", markersize=8)  # end
    for r, c, t in ep["rescued"]:
        ax.text(c, r - 0.12, f"✓{t}", ha="center", va="center", fontsize=small,
                color="white", fontweight="bold")
    for r, c, t in ep["lost"]:
        ax.plot(c, r, "x", color="black", markersize=12, markeredgewidth=2.5)
        ax.text(c, r - 0.3, f"lost {t}", ha="center", va="center", fontsize=small - 2)
    for r, c in np.argwhere(start.grid == 2):
        if (r, c) not in {(a, b) for a, b, _ in ep["rescued"] + ep["lost"]}:
            ax.text(c, r - 0.12, "left", ha="center", va="center", fontsize=small - 2,
                    color="white")
    extras = []
    if cfg.slip:
        extras.append(f"slip {cfg.slip:g}")
    if cfg.deadlines:
        extras.append(f"deadlines {cfg.deadline_min}-{cfg.deadline_max} (numbers: steps "
                      "left at the start)")
    title = (f"{name}, held-out episode {index}: {agent_name}, rescued {len(ep['rescued'])} "
             f"of {ep['survivors']} in {len(ep['cells']) - 1} steps\n(circle: start, square: "
             "end, a tick: rescued at that step)")
    ax.set_title("\n".join([title, *(["; ".join(extras)] if extras else [])]), fontsize=9)
    bx.plot(ep["batteries"], color="#3c9d4b", linewidth=1.5)
    bx.axhline(cfg.max_battery, color="grey", linewidth=0.8, linestyle=":")
    for _, _, t in ep["rescued"]:
        bx.axvline(t, color="#e4572e", linewidth=0.8, alpha=0.6)
    bx.set_xlabel("step (red lines: rescues)", fontsize=9)
    bx.set_ylabel("battery", fontsize=9)
    bx.set_ylim(0, cfg.max_battery * 1.08)
    bx.tick_params(labelsize=8)
    fig.tight_layout()
    save_figure(fig, path, dpi=110)
    plt.close(fig)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, default=Path("docs/episodes"),
                        help="folder for the pictures (default docs/episodes)")
    parser.add_argument("--episode", type=int, default=None,
                        help="held-out episode index (0+); default: the first of 100 where "
                             "nearest-first rescues fewer than the planner")
    parser.add_argument("--worlds", nargs="+", default=list(VARIANTS), metavar="WORLD",
                        help=f"among {', '.join(VARIANTS)} (default: all)")
    args = parser.parse_args(argv)
    bad = [w for w in args.worlds if w not in VARIANTS]
    if bad or (args.episode is not None and args.episode < 0):
        print(f"episode_pictures: worlds must be among {', '.join(VARIANTS)} (got {bad}); "
              "--episode >= 0", file=sys.stderr)
        return 2
    from agents.base import make_agent
    from agents.oracle import machine_bytes, plan_bytes
    from dzenv.worlds import world

    args.out.mkdir(parents=True, exist_ok=True)
    for name in args.worlds:
        base, options = VARIANTS[name]
        cfg = world(base, **options)
        agent_name = "oracle" if plan_bytes(cfg) <= machine_bytes() / 2 else "planner"
        agent, nearest = make_agent(agent_name, cfg), make_agent("nearest", cfg)
        index = args.episode
        if index is None:
            index = next((i for i in range(100) if len(play(cfg, nearest, i)["rescued"])
                          < len(play(cfg, agent, i)["rescued"])), 0)
        ep = play(cfg, agent, index)
        path = args.out / f"{name}.png"
        draw(name, cfg, agent_name, ep, index, path)
        print(f"{path}: held-out episode {index}, {agent_name} rescued "
              f"{len(ep['rescued'])} of {ep['survivors']}, lost {len(ep['lost'])}, "
              f"{len(ep['cells']) - 1} steps", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
