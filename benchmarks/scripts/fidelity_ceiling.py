"""How faithful can any rule set over a vocabulary be? Two ceilings per (agent, vocabulary), on
the study validator's own held-out states and gap weights (importance: best minus worst action
value, PPO's logit gap):

- in-sample bound: each distinct feature vector takes the action with the most weight there,
  the best any function of those features can do on these very states;
- held-out: an unbounded decision tree over the features, fitted on the agent's training
  experience (the study's experience settings) and scored on the held-out states.

Vocabularies: ``concepts``, the ten symbolic features (``survivor_path`` and ``charger_path``
are planned: the first moves of a search around obstacles); ``perception``, the eight features
read off the agent's surroundings (neighbour cells, Manhattan directions to the nearest
survivor and charger, battery level). If the ceiling is below a goal, no rule set over that
vocabulary reaches the goal.

    python -m benchmarks.scripts.fidelity_ceiling results/thesis-v2 --agents qtable ppo dqn
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

VOCABULARIES = ("concepts", "perception")


def columns(vocabulary: str) -> list[int]:
    from dzenv.features import FEATURES

    return [i for i, f in enumerate(FEATURES) if vocabulary == "concepts" or not f.planned]


def in_sample_bound(x: np.ndarray, actions: np.ndarray, weights: np.ndarray) -> float:
    """Weighted majority action per distinct row of ``x``, as a weighted fidelity."""
    _, group = np.unique(x, axis=0, return_inverse=True)
    group = group.ravel()
    table = np.zeros((group.max() + 1, 4))
    np.add.at(table, (group, actions), weights)
    return float(table.max(axis=1).sum() / weights.sum())


def held_out_tree(x_train, y_train, w_train, x_test, y_test, w_test) -> float:
    from sklearn.tree import DecisionTreeClassifier

    tree = DecisionTreeClassifier(random_state=0).fit(x_train, y_train, sample_weight=w_train)
    agree = tree.predict(x_test) == y_test
    return float((w_test * agree).sum() / w_test.sum())


def one_hot(x: np.ndarray, cols: list[int]) -> np.ndarray:
    from dzenv.features import FEATURES

    parts = [(x[:, c][:, None] == np.arange(len(FEATURES[c].values))[None, :]) for c in cols]
    return np.concatenate(parts, axis=1).astype(np.float32)


def measure(study: Path, agent_name: str, seed: int) -> list[dict]:
    from benchmarks.play import load_context
    from extractors.base import importance
    from extractors.experience import collect_experience

    cell = next(study.glob(f"cells/*/{agent_name}/*/seed{seed}/config.json"))
    settings = json.loads(cell.read_text())["settings"]
    agent, cfg, validator = load_context(cell.parent, study)
    states, actions, weights = validator.heldout(agent)
    experience = collect_experience(agent, cfg, seed=seed, **settings["experience"])
    x_test = states.symbolic(cfg.max_battery)
    x_train = experience.states.symbolic(cfg.max_battery)
    w_train = importance(experience.q_values)
    rows = []
    for vocabulary in VOCABULARIES:
        cols = columns(vocabulary)
        rows.append({
            "agent": agent_name, "seed": seed, "vocabulary": vocabulary,
            "features": len(cols), "heldout_states": len(states),
            "in_sample_bound": in_sample_bound(x_test[:, cols], actions, weights),
            "held_out_tree": held_out_tree(one_hot(x_train, cols), experience.actions,
                                           w_train, one_hot(x_test, cols), actions, weights),
        })
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.scripts.fidelity_ceiling",
                                 description=__doc__.splitlines()[0])
    ap.add_argument("study", type=Path)
    ap.add_argument("--agents", nargs="+", default=["qtable", "ppo", "dqn"])
    ap.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2, 3, 4])
    args = ap.parse_args(argv)
    rows = []
    for name in args.agents:
        for seed in args.seeds:
            for row in measure(args.study, name, seed):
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
