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
feature), ``window`` (the 7x7 cells around the agent, battery and time left). If the ceiling is
below a goal, no rule set over that vocabulary reaches the goal.

    python -m benchmarks.scripts.fidelity_ceiling results/thesis-v2 --agents qtable ppo dqn
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

DEFAULT_VOCABULARIES = ("symbolic", "perception", "concepts", "window")


def held_out_tree(x_train, y_train, w_train, x_test, y_test, w_test) -> float:
    from sklearn.tree import DecisionTreeClassifier

    tree = DecisionTreeClassifier(random_state=0).fit(x_train, y_train, sample_weight=w_train)
    agree = tree.predict(x_test) == y_test
    return float((w_test * agree).sum() / w_test.sum())


def measure(study: Path, agent_name: str, seed: int, vocabularies, episodes: int | None,
            weighting: str) -> list[dict]:
    from benchmarks.play import load_context
    from dzenv.vocabularies import vocabulary
    from extractors.experience import collect_experience
    from extractors.tree import state_weights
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
    rows = []
    for name in vocabularies:
        vocab = vocabulary(name)
        x_test = vocab.compute(states, cfg.max_battery, cfg.step_limit)
        x_train = vocab.compute(experience.states, cfg.max_battery, cfg.step_limit)
        rows.append({
            "agent": agent_name, "seed": seed, "vocabulary": name,
            "features": len(vocab.features), "planned": len(vocab.planned),
            "heldout_states": len(states), "training_states": len(experience.states),
            "training_episodes": exp_settings.get("n_episodes"), "weighting": weighting,
            "in_sample_bound": in_sample_bound(vocab.unique_rows(x_test)[2], actions, weights),
            "held_out_tree": held_out_tree(vocab.one_hot(x_train), experience.actions,
                                           w_train, vocab.one_hot(x_test), actions, weights),
        })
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
                    help="how the held-out tree weighs its training states")
    args = ap.parse_args(argv)
    if args.episodes is not None and args.episodes < 1:
        ap.error(f"--episodes must be at least 1, got {args.episodes}")
    rows = []
    for name in args.agents:
        for seed in args.seeds:
            for row in measure(args.study, name, seed, args.vocabularies, args.episodes,
                               args.weighting):
                rows.append(row)
                print(json.dumps(row), flush=True)
    import pandas as pd

    frame = pd.DataFrame(rows)
    table = frame.groupby(["agent", "vocabulary"])[["in_sample_bound", "held_out_tree"]].agg(
        ["mean", "min", "max"])
    print(table.round(4).to_string())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
