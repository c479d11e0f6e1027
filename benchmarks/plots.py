"""The study's figures (PNG, matplotlib's Agg backend: no display needed)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

from benchmarks.study import Cell, agent_relpath  # noqa: E402

MAX_POINTS = 400


def smooth_curve(values: np.ndarray, max_points: int = MAX_POINTS) -> tuple[np.ndarray, np.ndarray]:
    """(episode index, value): a moving mean over ~2% of the run, then at most ``max_points``
    points, so a million-episode curve stays readable."""
    values = np.asarray(values, dtype=float)
    window = max(1, len(values) // 50)
    smoothed = pd.Series(values).rolling(window, min_periods=1).mean().to_numpy()
    idx = np.unique(np.linspace(0, len(values) - 1, min(len(values), max_points)).astype(int))
    return idx, smoothed[idx]


def curve_band(curves: list[np.ndarray], n_boot: int = 500, seed: int = 0):
    """Mean over seeds and a 95% bootstrap band (seeds resampled), on the common length."""
    length = min(len(c) for c in curves)
    stacked = np.stack([c[:length] for c in curves])
    mean = stacked.mean(axis=0)
    if len(curves) < 2:
        return mean, mean, mean
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, len(curves), size=(n_boot, len(curves)))
    boots = stacked[idx].mean(axis=1)
    low, high = np.quantile(boots, [0.025, 0.975], axis=0)
    return mean, low, high


def learning_curves(out: Path, cells: list[Cell], path: Path) -> Path | None:
    groups: dict[tuple[str, str], list[np.ndarray]] = {}
    x_for: dict[tuple[str, str], np.ndarray] = {}
    for preset, agent, seed in sorted({(c.preset, c.agent, c.seed) for c in cells}):
        curve_path = out / agent_relpath(preset, agent, seed) / "curve.csv"
        if not curve_path.is_file():
            continue
        curve = pd.read_csv(curve_path)
        if curve.empty:
            continue
        x, y = smooth_curve(curve["return"].to_numpy())
        key = (preset, agent)
        groups.setdefault(key, []).append(y)
        if key not in x_for or len(x) < len(x_for[key]):
            x_for[key] = x
    if not groups:
        return None
    fig, axes = plt.subplots(1, len(groups), figsize=(4.2 * len(groups), 3.4), squeeze=False)
    for ax, (key, curves) in zip(axes[0], groups.items(), strict=True):
        mean, low, high = curve_band(curves)
        x = x_for[key][:len(mean)] + 1
        ax.plot(x, mean, lw=1.5)
        ax.fill_between(x, low, high, alpha=0.25, lw=0)
        ax.set_title(f"{key[1]} ({len(curves)} seed{'s' * (len(curves) > 1)})")
        ax.set_xlabel("episode")
        ax.set_ylabel("return (moving mean)")
        ax.grid(alpha=0.3)
    fig.suptitle("Learning curves: mean over seeds, 95% bootstrap band")
    return _save(fig, path)


def validity_bars(summary: pd.DataFrame, path: Path) -> Path | None:
    """The thesis's figure: each rule's fate, valid / into an obstacle / static, stacked."""
    cols = ["valid_pct", "obstacle_pct", "static_pct"]
    ok = summary[summary.status == "ok"]
    if ok.empty or not set(cols) <= set(ok.columns):
        return None
    means = ok.groupby(["agent", "extractor"])[cols].mean()
    labels = [f"{a}\n{e}" for a, e in means.index]
    fig, ax = plt.subplots(figsize=(max(4, 1.1 * len(labels) + 2), 3.8))
    bottom = np.zeros(len(means))
    for col, color in zip(cols, ["#4c9f70", "#d1495b", "#a0a0a0"], strict=True):
        ax.bar(labels, means[col], bottom=bottom, label=col.replace("_pct", ""), color=color)
        bottom += means[col].to_numpy()
    ax.set_ylabel("% of (rule, state) pairs")
    ax.set_title("Rule validity (mean over seeds)")
    ax.legend(loc="upper right", fontsize=8)
    return _save(fig, path)


def heatmap(summary: pd.DataFrame, metric: str, path: Path, title: str) -> Path | None:
    ok = summary[summary.status == "ok"]
    if ok.empty or metric not in ok.columns:
        return None
    table = ok.pivot_table(index="agent", columns="extractor", values=metric, aggfunc="mean")
    fig, ax = plt.subplots(figsize=(1.3 * table.shape[1] + 2.5, 0.8 * table.shape[0] + 1.8))
    image = ax.imshow(table.to_numpy(dtype=float), cmap="viridis", aspect="auto")
    ax.set_xticks(range(table.shape[1]), table.columns)
    ax.set_yticks(range(table.shape[0]), table.index)
    for (i, j), value in np.ndenumerate(table.to_numpy(dtype=float)):
        if not np.isnan(value):
            ax.text(j, i, f"{value:.3g}", ha="center", va="center", color="white", fontsize=9)
    fig.colorbar(image, ax=ax)
    ax.set_title(title)
    return _save(fig, path)


def rules_vs_fidelity(summary: pd.DataFrame, path: Path) -> Path | None:
    ok = summary[summary.status == "ok"]
    if ok.empty or not {"n_rules", "fidelity"} <= set(ok.columns):
        return None
    fig, ax = plt.subplots(figsize=(5, 3.8))
    for (agent, extractor), group in ok.groupby(["agent", "extractor"]):
        ax.scatter(group["n_rules"], group["fidelity"], label=f"{agent} / {extractor}", s=22)
    if (ok["n_rules"] > 0).all():
        ax.set_xscale("log")
    ax.set_xlabel("number of rules")
    ax.set_ylabel("fidelity to the agent")
    ax.set_title("Size against fidelity (one point per seed)")
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3)
    return _save(fig, path)


def _save(fig, path: Path) -> Path:
    fig.tight_layout()
    tmp = path.with_name(path.stem + ".tmp.png")
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    tmp.replace(path)
    return path


def make_all(out: Path, summary: pd.DataFrame, cells: list[Cell]) -> dict[str, Path]:
    folder = out / "plots"
    folder.mkdir(exist_ok=True)
    made = {
        "learning_curves": learning_curves(out, cells, folder / "learning_curves.png"),
        "validity": validity_bars(summary, folder / "validity.png"),
        "valid_heatmap": heatmap(summary, "valid_pct", folder / "heatmap_valid.png",
                                 "Valid-rule rate (%)"),
        "fidelity_heatmap": heatmap(summary, "fidelity", folder / "heatmap_fidelity.png",
                                    "Fidelity"),
        "rules_vs_fidelity": rules_vs_fidelity(summary, folder / "rules_vs_fidelity.png"),
    }
    return {name: path for name, path in made.items() if path is not None}
