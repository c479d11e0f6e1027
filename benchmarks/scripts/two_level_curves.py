"""Does Sun's rule level help Q-learning on DisasterZone? Learning curves of ``qtable`` with
and without rules on top, same preset, budget and seeds.

    python -m benchmarks.scripts.two_level_curves --preset small --episodes 20000 --n-seeds 5 \
        --out results/two-level

Writes ``curves.csv`` (every episode of every run), ``summary.csv`` (per mode: mean rescued and
return over the last fifth of training, and seconds) and ``two_level_curves.png``.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import pandas as pd

from agents import make_agent
from benchmarks.config import HarnessError, get_preset
from benchmarks.plots import curve_band, plt, smooth_curve
from dzenv.config import EnvConfig
from dzenv.plumbing.files import atomic_path, save_figure

MODES = ("off", "stochastic", "weighted")


def run(preset: str, episodes: int, seeds: list[int], modes: list[str]) -> pd.DataFrame:
    cfg = EnvConfig(**get_preset(preset).get("env", {}))
    frames = []
    for mode in modes:
        for seed in seeds:
            # "off" is plain qtable; the others the two-level agent on the same table.
            agent = make_agent("qtable", cfg, seed=seed) if mode == "off" else \
                make_agent("two-level", cfg, seed=seed, mode=mode)
            t0 = time.perf_counter()
            curve = agent.learn(episodes)
            seconds = time.perf_counter() - t0
            print(f"top_level={mode:<10} seed {seed}: {seconds:6.1f} s, rescued over the last "
                  f"fifth {curve['rescued'].iloc[-episodes // 5:].mean():.3f}", flush=True)
            frames.append(curve.assign(top_level=mode, seed=seed, seconds=seconds))
    return pd.concat(frames, ignore_index=True)


def summarise(curves: pd.DataFrame) -> pd.DataFrame:
    n = curves["episode"].max() + 1
    tail = curves[curves["episode"] >= n - n // 5]
    per_run = tail.groupby(["top_level", "seed"]).agg(
        rescued=("rescued", "mean"), ret=("return", "mean"), seconds=("seconds", "first"))
    return per_run.groupby("top_level").agg(
        rescued_last_fifth=("rescued", "mean"), rescued_sd=("rescued", "std"),
        return_last_fifth=("ret", "mean"), seconds=("seconds", "mean")).reset_index()


def plot(curves: pd.DataFrame, path: Path) -> None:
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.4))
    for ax, column in zip(axes, ("rescued", "return"), strict=True):
        for mode, group in curves.groupby("top_level", sort=False):
            runs = [g[column].to_numpy() for _, g in group.groupby("seed")]
            smoothed = [smooth_curve(r) for r in runs]
            x = smoothed[0][0]
            mean, low, high = curve_band([y for _, y in smoothed])
            ax.plot(x, mean, label=f"top_level={mode}")
            ax.fill_between(x, low, high, alpha=0.25)
        ax.set_xlabel("episode")
        ax.set_ylabel(f"{column} per episode")
    axes[0].legend(fontsize=8)
    fig.suptitle("qtable with and without Sun's rule level (mean, 95% band over seeds)")
    fig.tight_layout()
    save_figure(fig, path, dpi=120)
    plt.close(fig)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--preset", default="small", help="preset whose env is used (default small)")
    ap.add_argument("--episodes", type=int, default=20_000, help="training episodes per run")
    ap.add_argument("--n-seeds", type=int, default=5, help="seeds 0..N-1 (default 5)")
    ap.add_argument("--modes", nargs="+", default=list(MODES), choices=MODES)
    ap.add_argument("--out", type=Path, default=Path("runs/two-level"))
    args = ap.parse_args(argv)
    if args.episodes < 5 or args.n_seeds < 1:
        print("error: --episodes must be at least 5 and --n-seeds at least 1", file=sys.stderr)
        return 2
    try:
        curves = run(args.preset, args.episodes, list(range(args.n_seeds)), args.modes)
    except (HarnessError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    args.out.mkdir(parents=True, exist_ok=True)
    summary = summarise(curves)
    for name, frame in (("curves.csv", curves), ("summary.csv", summary)):
        with atomic_path(args.out / name) as tmp:
            frame.to_csv(tmp, index=False)
    plot(curves, args.out / "two_level_curves.png")
    print(summary.to_string(index=False))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
