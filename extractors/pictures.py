"""A picture of a rule set: one small panel per rule, in decision-list order.

A predicate rule is drawn on the agent's neighbourhood: the agent's cell and its four
neighbours, each cell coloured by the value its condition allows (a cell with several allowed
values shows their initials; an unconstrained cell is left blank, "any"). The conditions on the
other features (directions, battery) are written under it, the action is an arrow from the
agent, and support and confidence close the panel. An exact-state rule shows one of its states
as a whole grid. Used by the study report for the best rule set of each (agent, extractor) pair.
"""

from __future__ import annotations

from pathlib import Path

from dzenv.keys import unpack_key
from dzenv.plumbing.files import save_figure
from dzenv.vocabularies import ALL_FEATURES
from dzenv.world import ACTION_NAMES, CELL_SYMBOLS
from extractors.formats import example_keys
from extractors.ruleset import RuleSet

# Cell values (dzenv.features.CELL_LABELS) and their colours.
_COLOURS = {"empty": "#ffffff", "obstacle": "#4d4d4d", "survivor": "#e4572e",
            "charger": "#f3c623", "wall": "#111111"}
_GRID_COLOURS = ("#ffffff", "#4d4d4d", "#e4572e", "#f3c623")  # by grid code
_INK = ("#222222", "#ffffff", "#ffffff", "#222222")  # a symbol's colour on each: legible
MAX_DRAWN = 64  # rules pictured; a larger set pictures the 64 with the most support
# Neighbourhood features and their (row, col) offset from the agent.
_CELLS = {"up": (-1, 0), "down": (1, 0), "left": (0, -1), "right": (0, 1), "here": (0, 0)}
_ARROWS = {0: (0, -0.38), 1: (0, 0.38), 2: (-0.38, 0), 3: (0.38, 0)}  # (dx, dy), y downwards


_LABELS = {name: f.values for name, f in ALL_FEATURES.items()}


def _condition(p) -> str:
    """``survivor = up``, ``battery in {low, medium}``, or the complement where it is shorter:
    ``survivor_path not up`` reads better than five of six values."""
    rest = [v for v in _LABELS[p.feature] if v not in p.values]
    if len(p.values) == 1:
        return f"{p.feature} = {p.values[0]}"
    if len(rest) < len(p.values):
        return f"{p.feature} not {rest[0]}" if len(rest) == 1 else \
            f"{p.feature} not in {{{', '.join(rest)}}}"
    return f"{p.feature} in {{{', '.join(p.values)}}}"


def _cell(ax, x, y, values):
    from matplotlib.patches import Rectangle

    if values is None:  # unconstrained
        ax.add_patch(Rectangle((x - 0.5, y - 0.5), 1, 1, facecolor="#f4f4f4",
                               edgecolor="#bbbbbb", linestyle=":"))
        return
    colour = _COLOURS[values[0]] if len(values) == 1 else "#dfe7f2"
    ax.add_patch(Rectangle((x - 0.5, y - 0.5), 1, 1, facecolor=colour, edgecolor="#555555"))
    if len(values) > 1:
        ax.text(x, y, "|".join(v[:2] for v in values), ha="center", va="center", fontsize=8)


def _arrow(ax, x, y, action):
    dx, dy = _ARROWS[action]
    ax.annotate("", xy=(x + dx, y + dy), xytext=(x, y),
                arrowprops={"arrowstyle": "-|>", "color": "#1f6fb4", "lw": 2.2})


def _predicate_panel(ax, rule):
    by_feature = {p.feature: p.values for p in rule.predicates}
    for name, (dr, dc) in _CELLS.items():
        _cell(ax, 1 + dc, 1 + dr, by_feature.get(name))
    ax.text(1, 1, "A", ha="center", va="center", fontsize=10, fontweight="bold", alpha=0.45)
    _arrow(ax, 1, 1, rule.action)
    others = [_condition(p) for p in rule.predicates if p.feature not in _CELLS]
    return others


def _exact_panel(ax, rule, n_rows, n_cols):
    from matplotlib.patches import Rectangle

    key = example_keys(rule, 1)
    if not len(key):
        return ["no states"]
    grid, row, col, _ = unpack_key(int(key[0]), n_rows, n_cols, 1)
    scale = 3.0 / max(n_rows, n_cols)
    for r in range(n_rows):
        for c in range(n_cols):
            ax.add_patch(Rectangle((c * scale - 0.5, r * scale - 0.5), scale, scale,
                                   facecolor=_GRID_COLOURS[grid[r, c]], edgecolor="#555555"))
            if grid[r, c]:
                ax.text(c * scale, r * scale, CELL_SYMBOLS[grid[r, c]], ha="center",
                        va="center", fontsize=8, fontweight="bold", color=_INK[grid[r, c]])
    x, y = col * scale, row * scale
    ax.text(x, y, "A", ha="center", va="center", fontsize=10, fontweight="bold",
            color="#1f6fb4", alpha=0.6)
    _arrow(ax, x, y, rule.action)
    return [f"1 of {len(rule.states)} states"]


def drawn_rules(ruleset: RuleSet, max_rules: int = MAX_DRAWN) -> list[int]:
    """Indices of the rules a picture shows: all of them up to ``max_rules``, else the
    ``max_rules`` with the most support, kept in decision-list order."""
    n = len(ruleset.rules)
    if n <= max_rules:
        return list(range(n))
    by_support = sorted(range(n), key=lambda i: (-ruleset.rules[i].support, i))[:max_rules]
    return sorted(by_support)


def plot_rules(ruleset: RuleSet, path: str | Path, max_rules: int = MAX_DRAWN,
               title: str | None = None) -> Path:
    """Draw every rule up to ``max_rules`` (a larger set: the ``max_rules`` with the most
    support, numbered by their place in the list, and say so); written atomically."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    shown = drawn_rules(ruleset, max_rules)
    n = max(len(shown), 1)
    n_cols = min(4 if n <= 16 else 8, n)
    n_rows = -(-n // n_cols)
    fig = Figure(figsize=(2.6 * n_cols, 3.3 * n_rows + 0.7))
    FigureCanvasAgg(fig)
    for k, i in enumerate(shown):
        rule = ruleset.rules[i]
        ax = fig.add_subplot(n_rows, n_cols, k + 1)
        if rule.is_exact:
            others = _exact_panel(ax, rule, ruleset.n_rows, ruleset.n_cols)
        else:
            others = _predicate_panel(ax, rule)
        ax.set_xlim(-0.6, 2.6)
        ax.set_ylim(4.2, -0.6)  # room beneath the picture for the conditions
        ax.set_aspect("equal")
        ax.axis("off")
        head = f"{i + 1}. {ACTION_NAMES[rule.action]}"
        if not rule.is_exact and not rule.predicates:
            head += " (default)" if i == len(ruleset.rules) - 1 else " (always)"
        ax.set_title(head, fontsize=10)
        foot = others[:4] + ([f"+{len(others) - 4} more"] if len(others) > 4 else [])
        foot.append(f"support {int(rule.support)}, conf. {rule.confidence:.2f}")
        ax.text(1, 2.65, "\n".join(foot), ha="center", va="top", fontsize=8)
    more = len(ruleset.rules) - len(shown)
    heading = title or f"{len(ruleset.rules)} rules (first rule that fires decides)"
    if more:
        heading += (f"; the {len(shown)} with the most support drawn, {more} more in "
                    "rules_readable.txt")
    fig.suptitle(heading, fontsize=12)
    fig.text(0.5, 0.005, "cells: white empty, grey obstacle, red survivor, yellow charger, black "
             "wall; pale blue: any of the values named (initials); dotted: any value",
             ha="center", va="bottom", fontsize=9, color="#444444")
    fig.tight_layout(rect=(0, 0.02, 1, 0.97))
    return save_figure(fig, path, dpi=90 if n > 16 else 110)
