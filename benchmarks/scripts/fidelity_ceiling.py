"""How faithful can any rule set over a vocabulary be? Two ceilings per (agent, vocabulary), on
the study validator's own held-out states and gap weights (importance: best minus worst action
value, PPO's logit gap):

- in-sample bound: each distinct feature vector takes the action with the most weight there,
  the best any function of those features can do on these very states;
- held-out: an unbounded decision tree over the features, fitted on the agent's training
  experience and scored on the held-out states. ``--episodes`` sets how much experience (the
  study's own setting by default); ``--weighting`` how its states weigh (``extractors.tree``'s
  weightings; ``gap-visits`` by default, VIPER's loss on the agent's own state distribution).

Vocabularies (``dzenv.vocabularies``): ``symbolic`` (``survivor_path`` and ``charger_path``
planned), ``perception`` (nothing planned), ``concepts`` (perception and every planned
feature), ``window`` (the 7x7 cells around the agent, battery and time left),
``perception-plus`` (perception and perceived counts and lines, ``--vocabularies`` names it). If
the ceiling is below a goal, no rule set over that vocabulary reaches the goal.

An unbounded tree is a weak learner of a neural teacher: it memorises feature rows and guesses
on the rows it never saw. Two more held-out figures separate what the vocabulary lacks from
what one tree lacks:

- ``held_out_boosted``: gradient-boosted trees (scikit-learn's ``HistGradientBoostingClassifier``,
  100 rounds, each feature categorical) on the same experience and weights. Where it is well
  above the tree figures, the features suffice and a single tree's shape is what binds; where
  it is close to them, the vocabulary must grow.
- ``tree_<leaves>`` (64 by default, ``--leaves``): a tree with that many leaves, as the
  ``tree`` extractor fits it, with its figure split into the states where a survivor is
  reachable (``survivor_path`` names a move) and the rest (``unreachable_weight``: their
  share of the held-out weight). Where nothing is reachable no action changes the rescue
  count, and a teacher's confident choice there is a habit of its network, not a decision.

    python -m benchmarks.scripts.fidelity_ceiling results/thesis-v2 --agents qtable ppo dqn
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

DEFAULT_VOCABULARIES = ("symbolic", "perception", "concepts", "window")
BOOSTING_ROUNDS = 100


def _share(predicted: np.ndarray, actions: np.ndarray, w: np.ndarray,
           mask: np.ndarray | None = None) -> float:
    """Weighted agreement with the agent, on the states of ``mask`` (all by default)."""
    from extractors.base import agreement

    mask = np.ones(len(actions), dtype=bool) if mask is None else mask
    return agreement(predicted[mask], actions[mask], w[mask])


def held_out_tree(x_train, y_train, w_train, x_test) -> np.ndarray:
    """An unbounded tree's actions on the held-out rows, fitted on the training rows."""
    from sklearn.tree import DecisionTreeClassifier

    tree = DecisionTreeClassifier(random_state=0).fit(x_train, y_train, sample_weight=w_train)
    return tree.predict(x_test)


def held_out_boosted(codes_train, y_train, w_train, codes_test) -> np.ndarray:
    """The same for gradient-boosted trees over the features' value codes (categorical)."""
    from sklearn.ensemble import HistGradientBoostingClassifier

    model = HistGradientBoostingClassifier(
        max_iter=BOOSTING_ROUNDS, categorical_features=np.ones(codes_train.shape[1], dtype=bool),
        early_stopping=False, random_state=0)
    return model.fit(codes_train, y_train, sample_weight=w_train).predict(codes_test)


def measure(study: Path, agent_name: str, seed: int, vocabularies, episodes: int | None,
            weighting: str, leaves: int = 64, boosted: bool = True) -> list[dict]:
    from benchmarks.play import load_context
    from dzenv.vocabularies import vocabulary
    from extractors.experience import collect_experience
    from extractors.tree import TreeExtractor, state_weights
    from extractors.validator import in_sample_bound

    cell = next(study.glob(f"cells/*/{agent_name}/*/seed{seed}/config.json"))
    settings = json.loads(cell.read_text())["settings"]
    agent, cfg, validator = load_context(cell.parent, study)
    states, actions, weights = validator.heldout(agent)
    exp_settings = dict(settings["experience"])
    if episodes is not None:
        exp_settings["n_episodes"] = episodes
    experience = collect_experience(agent, cfg, seed=seed, **exp_settings)
    w_train = state_weights(experience, weighting)
    symbolic = vocabulary("symbolic")
    reachable = symbolic.compute(states, cfg.max_battery, cfg.step_limit)[
        :, symbolic.index("survivor_path")] != 0  # "none": no survivor reachable
    weights = np.asarray(weights, dtype=np.float64)
    rows = []
    for name in vocabularies:
        vocab = vocabulary(name)
        x_test = vocab.compute(states, cfg.max_battery, cfg.step_limit)
        x_train = vocab.compute(experience.states, cfg.max_battery, cfg.step_limit)
        fit = (experience.actions, w_train)
        # The rule set the tree extractor itself writes at that budget, as the fronts score it.
        small = TreeExtractor(max_rules=leaves, weighting=weighting,
                              vocabulary=name).fit(experience).rules_.predict(states)
        row = {
            "agent": agent_name, "seed": seed, "vocabulary": name,
            "features": len(vocab.features), "planned": len(vocab.planned),
            "heldout_states": len(states), "training_states": len(experience.states),
            "training_episodes": exp_settings.get("n_episodes"), "weighting": weighting,
            "in_sample_bound": in_sample_bound(vocab.unique_rows(x_test)[2], actions, weights),
            "held_out_tree": _share(held_out_tree(vocab.one_hot(x_train), *fit,
                                                  vocab.one_hot(x_test)), actions, weights),
            "held_out_boosted": (_share(held_out_boosted(x_train, *fit, x_test), actions, weights)
                                 if boosted else float("nan")),
            f"tree_{leaves}": _share(small, actions, weights),
            f"tree_{leaves}_reachable": _share(small, actions, weights, reachable),
            f"tree_{leaves}_unreachable": _share(small, actions, weights, ~reachable),
            "unreachable_weight": float(weights[~reachable].sum() / weights.sum()),
        }
        rows.append(row)
    return rows


def main(argv=None) -> int:
    from dzenv.vocabularies import VOCABULARIES
    from extractors.tree import WEIGHTINGS

    ap = argparse.ArgumentParser(prog="python -m benchmarks.scripts.fidelity_ceiling",
                                 description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("study", type=Path)
    ap.add_argument("--agents", nargs="+", default=["qtable", "ppo", "dqn"])
    ap.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2, 3, 4])
    ap.add_argument("--vocabularies", nargs="+", choices=sorted(VOCABULARIES),
                    default=list(DEFAULT_VOCABULARIES))
    ap.add_argument("--episodes", type=int, default=None,
                    help="training episodes of experience (default: the study's setting)")
    ap.add_argument("--weighting", choices=WEIGHTINGS, default="gap-visits",
                    help="how the held-out models weigh their training states")
    ap.add_argument("--leaves", type=int, default=64,
                    help="leaves of the bounded tree (tree_<leaves>), as a rule budget")
    ap.add_argument("--no-boosted", action="store_true",
                    help="skip the gradient-boosted figure (the slowest, on the window)")
    args = ap.parse_args(argv)
    if args.episodes is not None and args.episodes < 1:
        ap.error(f"--episodes must be at least 1, got {args.episodes}")
    if args.leaves < 2:
        ap.error(f"--leaves must be at least 2, got {args.leaves}")
    if not args.study.is_dir():
        ap.error(f"study folder {args.study} does not exist")
    missing = [f"{name} seed {seed}" for name in args.agents for seed in args.seeds
               if not any(args.study.glob(f"cells/*/{name}/*/seed{seed}/config.json"))]
    if missing:
        ap.error(f"{args.study} has no cell of {', '.join(missing)}")
    rows = []
    for name in args.agents:
        for seed in args.seeds:
            for row in measure(args.study, name, seed, args.vocabularies, args.episodes,
                               args.weighting, args.leaves, not args.no_boosted):
                rows.append(row)
                print(json.dumps(row), flush=True)
    import pandas as pd

    frame = pd.DataFrame(rows)
    small = f"tree_{args.leaves}"
    columns = ["in_sample_bound", "held_out_tree", "held_out_boosted", small,
               f"{small}_reachable", f"{small}_unreachable", "unreachable_weight"]
    print(frame.groupby(["agent", "vocabulary"])[columns].mean().round(4).to_string())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
