"""How stable a study's rules are: do rule sets extracted from different seeds' agents, or from
two experience samples of one agent, choose the same actions on one fixed set of states?

    python -m benchmarks.scripts.stability --study results/thesis-v2 --agent ppo \\
        --extractor tree [--seeds 0 1 2 3 4] [--resample] [--out FILE.md] [--plot FILE.png]

The fixed states are the first seed's held-out states (its validator's, as the study scored
that cell). Each seed's published rule set (``rules.json``) chooses an action in every one of
them (a state no rule decides answers "no rule", which agrees with nothing but itself);
agreement between two rule sets is the share of states where they choose alike, plain and
weighted by the first seed's agent's stake in each state (its gap weights, as
``fidelity_weighted``). Beside it, the same for the agents themselves where the study keeps
them: rules can be no more stable than the agents they explain.

``--fronts FOLDER --max-rules N`` compares the rule sets of a size-fidelity front (those
``benchmarks.fronts`` keeps beside its rows) in place of the cells' own; the states and agents
stay the study's.

``--resample`` fits the extractor again on a second experience sample of the first seed's
agent (the study's experience settings, other training layouts) and reports its agreement with
the published rule set on the same states.
"""

from __future__ import annotations

import argparse
import itertools
import json
import sys
from pathlib import Path

import numpy as np

from extractors.base import agreement

# The second experience sample: the layouts and exploration of seed (cell seed + this), a
# seed no study here uses, below the held-out layouts (extractors.experience.training_seeds).
RESAMPLE_OFFSET = 5_000


class StabilityError(Exception):
    """Bad input: one line for the user."""


def pairwise(actions: dict[int, np.ndarray], weights: np.ndarray) -> dict:
    """Mean, min and max of the agreements over every pair of seeds, plain and weighted, and the
    plain matrix (seed -> seed -> agreement)."""
    seeds = sorted(actions)
    pairs = list(itertools.combinations(seeds, 2))
    plain = [agreement(actions[i], actions[j]) for i, j in pairs]
    weighted = [agreement(actions[i], actions[j], weights) for i, j in pairs]
    matrix = {i: {j: agreement(actions[i], actions[j]) for j in seeds} for i in seeds}
    if not pairs:
        return {"pairs": 0, "matrix": matrix}
    return {"pairs": len(pairs), "plain": float(np.mean(plain)), "plain_min": min(plain),
            "plain_max": max(plain), "weighted": float(np.mean(weighted)),
            "weighted_min": min(weighted), "weighted_max": max(weighted), "matrix": matrix}


def _cells(study: Path, agent: str, extractor: str, preset: str | None) -> tuple[str, dict]:
    presets = sorted(p.parent.parent.name for p in study.glob(f"cells/*/{agent}/{extractor}"))
    if not presets:
        raise StabilityError(f"{study}: no cells of agent {agent!r} with extractor "
                             f"{extractor!r}")
    if preset is None:
        if len(presets) > 1:
            raise StabilityError(f"{study}: cells of presets {', '.join(presets)}; name one "
                                 "with --preset")
        preset = presets[0]
    elif preset not in presets:
        raise StabilityError(f"preset {preset!r} has no such cells; present: "
                             f"{', '.join(presets)}")
    folder = study / "cells" / preset / agent / extractor
    cells = {int(p.name[4:]): p for p in folder.glob("seed*") if (p / "rules.json").is_file()}
    return preset, cells


def _front_rules(fronts: Path, agent: str, extractor: str, max_rules: int,
                 seeds: list[int]) -> dict[int, Path]:
    from benchmarks.fronts import ruleset_path

    found = {s: ruleset_path(fronts, agent, extractor, s, max_rules) for s in seeds}
    missing = [s for s, p in found.items() if not p.is_file()]
    if missing:
        kept = sorted({int(p.name.split(".")[0][5:]) for p in
                       (fronts / "rows" / agent / extractor).glob("seed*/rules*.ruleset.json")})
        raise StabilityError(f"{fronts}: no {max_rules}-rule set of {agent} + {extractor} for "
                             f"seed(s) {missing} (sizes kept there: {kept or 'none'}; rows "
                             "written before fronts kept their rule sets have none)")
    return found


def measure(study: Path, agent_name: str, extractor: str, seeds: list[int] | None = None,
            preset: str | None = None, resample: bool = False, fronts: Path | None = None,
            max_rules: int | None = None) -> dict:
    from agents import load_agent
    from benchmarks.play import PlayError, load_context
    from extractors.formats import read_rules_json

    preset, cells = _cells(study, agent_name, extractor, preset)
    seeds = sorted(cells) if seeds is None else seeds
    missing = [s for s in seeds if s not in cells]
    if missing:
        raise StabilityError(f"no finished cell for seed(s) {missing}; finished: "
                             f"{sorted(cells)}")
    if len(seeds) < 2 and not resample:
        raise StabilityError("stability needs two seeds or more, or --resample")
    if (fronts is None) != (max_rules is None):
        raise StabilityError("--fronts and --max-rules go together")
    if fronts is not None and resample:
        raise StabilityError("--resample refits the cells' extractor settings; it does not "
                             "go with --fronts")
    paths = ({s: cells[s] / "rules.json" for s in seeds} if fronts is None
             else _front_rules(fronts, agent_name, extractor, max_rules, seeds))
    ref = cells[seeds[0]]
    try:
        agent0, env_config, validator = load_context(ref, study)
    except PlayError as exc:
        raise StabilityError(str(exc)) from None
    states, _, weights = validator.heldout(agent0)
    rules = {s: read_rules_json(paths[s]).predict(states) for s in seeds}
    agents = {}
    for s in seeds:
        folder = study / json.loads((cells[s] / "config.json").read_text())["agent_dir"]
        if (folder / "agent").is_dir():
            agents[s] = np.asarray(load_agent(folder / "agent").predict(states))
    out = {"study": str(study), "preset": preset, "agent": agent_name, "extractor": extractor,
           "fronts": None if fronts is None else str(fronts), "max_rules": max_rules,
           "seeds": seeds, "states": len(states), "rules": pairwise(rules, weights),
           "agents": pairwise(agents, weights) if len(agents) == len(seeds) else None,
           "rules_vs_own_agent": {s: agreement(rules[s], agents[s], weights)
                                  for s in agents}}
    if resample:
        out["resample"] = _resample(cells[seeds[0]], agent0, env_config, states, weights,
                                    rules[seeds[0]])
    return out


def _resample(cell: Path, agent, env_config, states, weights, published) -> dict:
    from extractors import make_extractor
    from extractors.experience import collect_experience

    settings = json.loads((cell / "config.json").read_text())["settings"]
    seed = int(settings["seed"]) + RESAMPLE_OFFSET
    experience = collect_experience(agent, env_config, seed=seed, **settings["experience"])
    ex = settings["extractor"]
    refit = make_extractor(ex["name"], **ex["params"]).fit(experience).rules_
    pred = refit.predict(states)
    return {"experience_seed": seed, "n_rules": len(refit), "plain": agreement(pred, published),
            "weighted": agreement(pred, published, weights)}


def markdown(res: dict) -> str:
    source = ("" if res.get("fronts") is None else
              f" The rule sets: the {res['max_rules']}-rule sets of {res['fronts']}.")
    lines = [f"# Stability: {res['agent']} + {res['extractor']} ({res['study']}, preset "
             f"{res['preset']})", "",
             f"{res['states']:,} held-out states of seed {res['seeds'][0]}; seeds "
             f"{', '.join(map(str, res['seeds']))}.{source}", "",
             "| what | pairs | agreement (mean, min to max) | gap-weighted (mean, min to max) |",
             "|---|---|---|---|"]
    for key, label in (("rules", "rule sets of different seeds"),
                       ("agents", "the agents themselves")):
        r = res.get(key)
        if r and r.get("pairs"):
            lines.append(f"| {label} | {r['pairs']} | {r['plain']:.4f} ({r['plain_min']:.4f} "
                         f"to {r['plain_max']:.4f}) | {r['weighted']:.4f} "
                         f"({r['weighted_min']:.4f} to {r['weighted_max']:.4f}) |")
    if res.get("resample"):
        r = res["resample"]
        lines.append(f"| a second experience sample of seed {res['seeds'][0]}'s agent "
                     f"({r['n_rules']} rules) | 1 | {r['plain']:.4f} | {r['weighted']:.4f} |")
    if res["rules_vs_own_agent"]:
        lines += ["", "Each seed's rules against its own agent on these states (gap-weighted "
                  "by seed " + str(res["seeds"][0]) + "'s agent): " + ", ".join(
                      f"seed {s} {v:.4f}" for s, v in res["rules_vs_own_agent"].items()) + "."]
    return "\n".join(lines) + "\n"


def plot(res: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = [(k, res[k]["matrix"]) for k in ("rules", "agents") if res.get(k)]
    fig, axes = plt.subplots(1, len(panels), figsize=(4.2 * len(panels), 3.6), squeeze=False)
    for ax, (key, matrix) in zip(axes[0], panels, strict=True):
        seeds = sorted(matrix)
        grid = np.array([[matrix[i][j] for j in seeds] for i in seeds])
        im = ax.imshow(grid, vmin=0.5, vmax=1.0, cmap="viridis")
        ax.set_xticks(range(len(seeds)), seeds)
        ax.set_yticks(range(len(seeds)), seeds)
        ax.set_xlabel("seed")
        ax.set_ylabel("seed")
        ax.set_title(f"{key}: agreement")
        for i in range(len(seeds)):
            for j in range(len(seeds)):
                ax.text(j, i, f"{grid[i, j]:.2f}", ha="center", va="center", fontsize=7,
                        color="white" if grid[i, j] < 0.8 else "black")
        fig.colorbar(im, ax=ax, shrink=0.8)
    fig.suptitle(f"{res['agent']} + {res['extractor']}: on seed {res['seeds'][0]}'s held-out "
                 "states")
    fig.tight_layout()
    from dzenv.plumbing.files import save_figure

    save_figure(fig, path, dpi=120)
    plt.close(fig)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--study", type=Path, required=True, help="a finished study folder")
    parser.add_argument("--agent", required=True, help="agent name, e.g. ppo")
    parser.add_argument("--extractor", required=True, help="extractor name, e.g. tree")
    parser.add_argument("--seeds", nargs="+", type=int, default=None,
                        help="seeds to compare, the first giving the states (default: all)")
    parser.add_argument("--preset", default=None, help="the preset, where the study has several")
    parser.add_argument("--resample", action="store_true",
                        help="also refit on a second experience sample of the first seed")
    parser.add_argument("--fronts", type=Path, default=None,
                        help="compare a front's rule sets (a benchmarks.fronts --out folder) "
                             "in place of the cells' own; needs --max-rules")
    parser.add_argument("--max-rules", type=int, default=None,
                        help="which of the front's sizes (its max_rules), e.g. 64")
    parser.add_argument("--out", type=Path, default=None, help="also write the Markdown here")
    parser.add_argument("--plot", type=Path, default=None, help="write the agreement heatmaps")
    args = parser.parse_args(argv)
    try:
        res = measure(args.study, args.agent, args.extractor, args.seeds, args.preset,
                      args.resample, args.fronts, args.max_rules)
    except StabilityError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    text = markdown(res)
    print(text, end="")
    if args.out is not None:
        from dzenv.plumbing.files import atomic_path

        with atomic_path(args.out) as tmp:
            tmp.write_text(text)
    if args.plot is not None:
        plot(res, args.plot)
    return 0


if __name__ == "__main__":
    sys.exit(main())
