"""One table of a study's fronts by vocabulary: per agent, vocabulary and rule budget, the
rules' weighted fidelity [95% CI over seeds], their rescue as a share of the agent's, and their
validity where a survivor is reachable beside the agent's own on the same states.

Reads every ``STUDY/fronts-*/fronts.csv`` that ``python -m benchmarks.fronts`` wrote (one
folder per vocabulary, ``--set extractors.tree.vocabulary=...``), e.g.

    python -m benchmarks.scripts.vocabulary_table results/thesis-v2 --sizes 16 64 \\
        --out results/thesis-v2/vocabularies.md
"""

from __future__ import annotations

import argparse
from pathlib import Path


def table(study: Path, sizes: list[int]) -> str:
    import pandas as pd

    from dzenv.vocabularies import VOCABULARIES

    frames = []
    for path in sorted(study.glob("fronts-*/fronts.csv")):
        frame = pd.read_csv(path)
        frames.append(frame.assign(folder=path.parent.name))
    if not frames:
        raise ValueError(f"{study} holds no fronts-*/fronts.csv: run python -m "
                         "benchmarks.fronts --out STUDY/fronts-VOCABULARY first")
    rows = pd.concat(frames)
    rows = rows[rows.max_rules.isin(sizes)]
    planned = {name: ("none" if not v.planned else ", ".join(v.planned))
               for name, v in VOCABULARIES.items()}
    out = ["| agent | extractor | vocabulary (planned features) | max rules | weighted fidelity "
           "[95% CI] | rescue share | valid % where reachable: rules / agent | seeds | "
           "folder |", "|---|---|---|---|---|---|---|---|---|"]
    for r in rows.sort_values(["agent", "max_rules", "vocabulary", "extractor"]).itertuples():
        out.append(
            f"| {r.agent} | {r.extractor} | {r.vocabulary} ({planned.get(r.vocabulary, '?')}) "
            f"| {r.max_rules} | {r.fidelity_weighted:.4f} [{r.fidelity_weighted_lo:.4f}, "
            f"{r.fidelity_weighted_hi:.4f}] | {r.rescue_share:.4f} | "
            f"{r.valid_pct_reachable:.2f} / {r.agent_valid_pct_reachable:.2f} | {r.n_seeds} | "
            f"{r.folder} |")
    return "\n".join(out) + "\n"


def main(argv=None) -> int:
    import sys

    from dzenv.plumbing.files import atomic_write

    ap = argparse.ArgumentParser(prog="python -m benchmarks.scripts.vocabulary_table",
                                 description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("study", type=Path)
    ap.add_argument("--sizes", nargs="+", type=int, default=[16, 64])
    ap.add_argument("--out", type=Path, default=None, help="also write the table here")
    args = ap.parse_args(argv)
    try:
        text = table(args.study, args.sizes)
    except (ValueError, OSError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(text, end="")
    if args.out is not None:
        command = "python -m benchmarks.scripts.vocabulary_table " + " ".join(
            argv if argv is not None else sys.argv[1:])
        atomic_write(args.out, [f"# Rules by vocabulary: {args.study}\n\n`{command}`\n\n"
                                "*rescue share*: the rules alone (their default rule deciding "
                                "where no other fires) over the agent's own rescue, on the same "
                                "held-out episodes.\n\n", text])
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
