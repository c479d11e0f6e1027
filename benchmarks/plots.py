"""The study's figures (PNG, matplotlib's Agg backend: no display needed)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import matplotlib
import matplotlib.ticker

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402
from matplotlib.backends.backend_agg import FigureCanvasAgg  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402

from benchmarks.folder import Cell, agent_relpath, matches_manifest  # noqa: E402
from benchmarks.stats import MIN_SEEDS_FOR_CI, bootstrap_band  # noqa: E402
from dzenv.plumbing.files import atomic_path, save_figure  # noqa: E402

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
    """Mean over seeds and a band on the common length: the 95% bootstrap band (seeds
    resampled) with at least ``MIN_SEEDS_FOR_CI`` seeds, else the [min, max] range (a
    bootstrap over 2-4 seeds is that range anyway, and would claim more than it shows)."""
    length = min(len(c) for c in curves)
    stacked = np.stack([c[:length] for c in curves])
    mean = stacked.mean(axis=0)
    if len(curves) < 2:
        return mean, mean, mean
    if len(curves) < MIN_SEEDS_FOR_CI:
        return mean, stacked.min(axis=0), stacked.max(axis=0)
    low, high = bootstrap_band(stacked, n_boot, seed=seed)
    return mean, low, high


def band_label(n: int) -> str:
    if n >= MIN_SEEDS_FOR_CI:
        return f"95% bootstrap band, {n} seeds"
    return f"min-max over {n} seeds" if n > 1 else "1 seed"


def reference_levels(summary: pd.DataFrame | None) -> dict[str, float]:
    """Held-out mean return of the floor (``random``) and the ceiling (``oracle``), where the
    study has them: the lines every learning curve is read against."""
    if summary is None or summary.empty or "agent_mean_return" not in summary:
        return {}
    ok = summary[summary["status"] == "ok"] if "status" in summary else summary
    levels = {}
    for agent, label in (("oracle", "oracle (ceiling)"), ("random", "random (floor)")):
        values = ok.loc[ok["agent"] == agent, "agent_mean_return"].dropna()
        if len(values):
            levels[label] = float(values.mean())
    return levels


# The smoothed curve of every agent and seed, kept beside the plots: the raw curves (a row per
# training episode) stay local, so a rerun into a published folder on another machine still
# draws every agent's curve.
SMOOTHED_DIR = "curves"


def smoothed_curve(out: Path, preset: str, agent: str, seed: int):
    """``(episodes, moving mean of the return)`` of one trained agent: from its raw
    ``curve.csv`` where the folder holds the one its manifest lists (and then saved under
    ``plots/curves/``), else from the saved smoothed copy; None without either (or when
    damaged). A raw curve that differs from the manifest is another run's, left behind."""
    saved = out / "plots" / SMOOTHED_DIR / f"{preset}_{agent}_seed{seed}.csv"
    folder = out / agent_relpath(preset, agent, seed)
    raw = folder / "curve.csv"
    try:
        if raw.is_file() and matches_manifest(folder, "curve.csv"):
            curve = pd.read_csv(raw)
            if curve.empty or "return" not in curve:
                return None
            x, y = smooth_curve(curve["return"].to_numpy())
            saved.parent.mkdir(parents=True, exist_ok=True)
            with atomic_path(saved) as tmp:
                pd.DataFrame({"episode": x, "return": y}).to_csv(tmp, index=False)
            return x, y
        if saved.is_file():
            curve = pd.read_csv(saved)
            return curve["episode"].to_numpy(), curve["return"].to_numpy()
    except (OSError, ValueError, KeyError):  # a damaged curve is left out of the figure
        return None
    return None


def learning_curves(out: Path, cells: list[Cell], path: Path,
                    summary: pd.DataFrame | None = None) -> Path | None:
    groups: dict[tuple[str, str], list[np.ndarray]] = {}
    x_for: dict[tuple[str, str], np.ndarray] = {}
    for preset, agent, seed in sorted({(c.preset, c.agent, c.seed) for c in cells}):
        smoothed = smoothed_curve(out, preset, agent, seed)
        if smoothed is None:
            continue
        x, y = smoothed
        key = (preset, agent)
        groups.setdefault(key, []).append(y)
        if key not in x_for or len(x) < len(x_for[key]):
            x_for[key] = x
    if not groups:
        return None
    n = len(groups)
    n_cols = min(n, 4)
    n_rows = -(-n // n_cols)
    fig, axes = plt.subplots(n_rows, n_cols, figsize=(max(6.0, 3.8 * n_cols), 3.2 * n_rows + 0.6),
                             squeeze=False)
    levels = reference_levels(summary)
    styles = {"oracle (ceiling)": ("#2ca02c", "--"), "random (floor)": ("#d62728", ":")}
    for ax, (key, curves) in zip(axes.flat, groups.items(), strict=False):
        mean, low, high = curve_band(curves)
        x = x_for[key][:len(mean)] + 1
        ax.plot(x, mean, lw=1.5, color="#1f77b4", label="training episodes")
        ax.fill_between(x, low, high, alpha=0.25, lw=0, color="#1f77b4")
        for label, level in levels.items():
            colour, style = styles[label]
            ax.axhline(level, color=colour, linestyle=style, lw=1.2,
                       label=f"{label}, held-out: {level:.0f}")
        ax.set_title(f"{key[1]} ({band_label(len(curves))})", fontsize=9)
        ax.set_xlabel("episode")
        ax.set_ylabel("return (moving mean)")
        ax.grid(alpha=0.3)
    for ax in list(axes.flat)[n:]:
        ax.set_visible(False)
    # One legend beneath the panels: inside an axes it sat on the curves it explains.
    handles, labels = axes.flat[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=len(labels), fontsize=8,
               frameon=False)
    fig.suptitle("Learning curves (mean over seeds)", fontsize=11)
    fig.tight_layout(rect=(0, 0.06 if n_rows == 1 else 0.03, 1, 1))
    return _save(fig, path, layout=False)


def validity_bars(summary: pd.DataFrame, path: Path) -> Path | None:
    """The thesis's figure: each rule's fate, valid / into an obstacle / static, stacked."""
    cols = ["valid_pct", "obstacle_pct", "static_pct"]
    ok = summary[summary.status == "ok"]
    if ok.empty or not set(cols) <= set(ok.columns):
        return None
    means = ok.groupby(["agent", "extractor"])[cols].mean()
    labels = [f"{a}\n{e}" for a, e in means.index]
    fig, ax = plt.subplots(figsize=(min(max(4, 0.9 * len(labels) + 2), 24), 4.2))
    bottom = np.zeros(len(means))
    for col, color in zip(cols, ["#4c9f70", "#d1495b", "#a0a0a0"], strict=True):
        ax.bar(labels, means[col], bottom=bottom, label=col.replace("_pct", ""), color=color)
        bottom += means[col].to_numpy()
    ax.set_ylabel("% of (rule, state) pairs")
    ax.set_title("Rule validity (mean over seeds)")
    if len(labels) > 8:
        ax.tick_params(axis="x", labelsize=7, labelrotation=90)
    ax.legend(loc="upper left", bbox_to_anchor=(1.0, 1.0), fontsize=8, frameon=False)
    return _save(fig, path)


def heatmap(summary: pd.DataFrame, metric: str, path: Path, title: str) -> Path | None:
    ok = summary[summary.status == "ok"]
    if ok.empty or metric not in ok.columns:
        return None
    table = ok.pivot_table(index="agent", columns="extractor", values=metric, aggfunc="mean")
    values = table.to_numpy(dtype=float)
    finite = values[~np.isnan(values)]
    if finite.size == 0:  # no cell has the metric: nothing to draw
        return None
    # One value (one cell, or all alike) has no scale to show: plain cells, no colour bar.
    scaled = finite.size > 1 and finite.min() < finite.max()
    fig, ax = plt.subplots(figsize=(1.3 * table.shape[1] + (2.5 if scaled else 1.5),
                                    0.8 * table.shape[0] + 1.8))
    if scaled:
        image = ax.imshow(values, cmap="viridis", aspect="auto")
    else:
        ax.imshow(np.where(np.isnan(values), np.nan, 0.0), cmap="Greys", vmin=-1, vmax=1,
                  aspect="auto")
    ax.set_xticks(range(table.shape[1]), table.columns)
    ax.set_yticks(range(table.shape[0]), table.index)
    for (i, j), value in np.ndenumerate(values):
        if not np.isnan(value):
            ax.text(j, i, f"{value:.3g}", ha="center", va="center",
                    color="white" if scaled else "black", fontsize=9)
    if scaled:
        fig.colorbar(image, ax=ax)
    ax.set_title(title)
    return _save(fig, path)


def rules_vs_fidelity(summary: pd.DataFrame, path: Path) -> Path | None:
    """Small multiples: one panel per agent, one distinct colour and marker per extractor
    (shared by every panel) and one legend outside the axes, readable with 25+ pairs."""
    ok = summary[summary.status == "ok"]
    if ok.empty or not {"n_rules", "fidelity"} <= set(ok.columns):
        return None
    ok = ok[ok["fidelity"].notna() & ok["n_rules"].notna()]
    if ok.empty:
        return None
    agents = sorted(ok.agent.unique())
    extractors = sorted(ok.extractor.unique())
    style = {e: (_COLOURS[i % len(_COLOURS)], _MARKERS[(i // len(_COLOURS)) % len(_MARKERS)])
             for i, e in enumerate(extractors)}
    n_cols = min(len(agents), 3)
    n_rows = -(-len(agents) // n_cols)
    fig, axes = plt.subplots(n_rows, n_cols, figsize=(3.6 * n_cols + 1.8, 3.0 * n_rows + 0.7),
                             squeeze=False, sharey=True)
    # A log axis only where sizes span orders of magnitude; its minor labels would collide.
    log_x = bool((ok["n_rules"] > 0).all()) and ok["n_rules"].max() > 20 * ok["n_rules"].min()
    for ax, agent in zip(axes.flat, agents, strict=False):
        mine = ok[ok.agent == agent]
        for extractor, group in mine.groupby("extractor"):
            colour, marker = style[extractor]
            ax.scatter(group["n_rules"], group["fidelity"], s=24, color=colour, marker=marker,
                       edgecolor="black", linewidth=0.3)
        if log_x:
            ax.set_xscale("log")
            ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
        else:  # a rule count is a whole number: no tick at "20.5 rules"
            ax.xaxis.set_major_locator(matplotlib.ticker.MaxNLocator(integer=True))
        ax.set_title(agent, fontsize=10)
        ax.set_xlabel("number of rules")
        ax.grid(alpha=0.3)
    for ax in axes[:, 0]:
        ax.set_ylabel("fidelity to the agent")
    for ax in list(axes.flat)[len(agents):]:
        ax.set_visible(False)
    handles = [plt.Line2D([], [], ls="", marker=style[e][1], color=style[e][0],
                          markeredgecolor="black", markeredgewidth=0.3, label=e)
               for e in extractors]
    fig.legend(handles=handles, title="extractor", loc="center right", fontsize=8,
               title_fontsize=8, frameon=False)
    fig.suptitle("Rule-set size against fidelity (one point per seed)", fontsize=11)
    fig.tight_layout(rect=(0, 0, 1 - 1.3 / fig.get_figwidth(), 1))
    return _save(fig, path, layout=False)


_COLOURS = ["#0072B2", "#E69F00", "#009E73", "#D55E00", "#CC79A7", "#56B4E9", "#F0E442",
            "#000000"]  # Okabe-Ito: distinct, colour-blind safe
_MARKERS = ["o", "s", "^", "D", "v", "P"]


def _save(fig, path: Path, layout: bool = True) -> Path:
    if layout:
        fig.tight_layout()
    try:
        save_figure(fig, path, dpi=110)
    finally:
        plt.close(fig)
    return path


def make_all(out: Path, summary: pd.DataFrame, cells: list[Cell]) -> dict[str, Path]:
    folder = out / "plots"
    folder.mkdir(exist_ok=True)
    made = {
        "learning_curves": learning_curves(out, cells, folder / "learning_curves.png",
                                           summary),
        "validity": validity_bars(summary, folder / "validity.png"),
        "valid_heatmap": heatmap(summary, "valid_pct", folder / "heatmap_valid.png",
                                 "Valid-rule rate (%)"),
        "fidelity_heatmap": heatmap(summary, "fidelity", folder / "heatmap_fidelity.png",
                                    "Fidelity"),
        "rules_vs_fidelity": rules_vs_fidelity(summary, folder / "rules_vs_fidelity.png"),
    }
    return {name: path for name, path in made.items() if path is not None}


# --- the thesis's chart ---------------------------------------------------------------------
def _as_triples(records_or_triple) -> list[tuple[float, float, float]]:
    def one(r):
        if isinstance(r, dict):
            return (float(r["valid_pct"]), float(r["obstacle_pct"]), float(r["static_pct"]))
        v = tuple(float(x) for x in r)
        if len(v) != 3:
            raise ValueError("a validity triple is (valid_pct, obstacle_pct, static_pct)")
        return v

    r = records_or_triple
    if isinstance(r, dict) or (isinstance(r, Sequence) and len(r) == 3
                               and all(isinstance(x, (int, float)) for x in r)):
        return [one(r)]
    return [one(x) for x in r]


def plot_validity(records_or_triple, path: str | Path, labels: Sequence[str] | None = None,
                  title: str = "Validation Results") -> Path:
    """The thesis's Figure 6.3: a green "Valid" bar and an "Invalid" bar stacking obstacle hits
    (red) under no movement (grey); one such pair per record. Written atomically."""
    triples = _as_triples(records_or_triple)
    labels = list(labels) if labels is not None else (
        [""] if len(triples) == 1 else [str(i) for i in range(len(triples))])
    if len(labels) != len(triples):
        raise ValueError(f"{len(labels)} labels for {len(triples)} records")
    fig = Figure(figsize=(max(4.0, 1.6 * len(triples) + 2), 4))
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    x = np.arange(len(triples)) * 2.5
    valid = [t[0] for t in triples]
    obst = [t[1] for t in triples]
    static = [t[2] for t in triples]
    ax.bar(x, valid, color="green", label="Valid")
    ax.bar(x + 1, obst, color="red", label="Obstacle Hit")
    ax.bar(x + 1, static, bottom=obst, color="gray", label="No Movement")
    ticks = np.concatenate([x, x + 1])
    names = [f"Valid\n{lab}".strip() for lab in labels] + \
            [f"Invalid\n{lab}".strip() for lab in labels]
    ax.set_xticks(ticks, names)
    ax.set_ylabel("Percentage")
    ax.set_ylim(0, 100)
    ax.set_title(title)
    ax.legend()
    fig.tight_layout()
    return save_figure(fig, path)
