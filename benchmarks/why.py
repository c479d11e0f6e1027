"""Why did the rules choose this action, and why not another?

    python -m benchmarks.why RULES --map "A . X .|. S . .|X . C .|. . . S" --battery 12
    python -m benchmarks.why results/thesis-v2/cells/.../rules.json --map @state.txt \\
        --battery 5 --steps 60 --action Down

``RULES`` is any rule file of predicates the project writes (``rules.json``,
``rules_readable.txt``). The state is a map (rows split by ``|`` or new lines, cells by spaces:
``A`` the agent, ``X`` obstacle, ``S`` survivor, ``C`` charger, ``.`` empty; ``@FILE`` reads it
from a file), the battery and the steps already taken (the time left, for vocabularies that read
it). Prints the rule that decides and the feature values it read, then for each other action
(or ``--action``) the smallest change to those features under which the rules would choose it
(``extractors.why``). Bad input: exit status 2 and one line.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

ACTIONS = ("Up", "Down", "Left", "Right")


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.why",
                                 description=__doc__.splitlines()[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter,
                                 epilog="\n".join(__doc__.splitlines()[1:]))
    ap.add_argument("rules", metavar="RULES", help="the rule file to ask")
    ap.add_argument("--map", required=True, metavar="MAP",
                    help="the state's grid: rows split by '|' or new lines, or @FILE")
    ap.add_argument("--battery", type=int, required=True, help="the battery left")
    ap.add_argument("--steps", type=int, default=0,
                    help="steps taken so far in the episode (default 0)")
    ap.add_argument("--action", choices=ACTIONS, default=None,
                    help="ask about this action only (default: every one not chosen)")
    ap.add_argument("--max-changes", type=int, default=2, metavar="K",
                    help="the most features one answer may change (default 2)")
    return ap


def _read_map(text: str) -> str:
    if text.startswith("@"):
        path = Path(text[1:])
        if not path.is_file():
            raise ValueError(f"--map {text}: no such file")
        text = path.read_text(encoding="utf-8")
    return "\n".join(line.strip() for line in text.replace("|", "\n").splitlines())


def answer(args) -> str:
    from dzenv.batch import StateBatch
    from extractors.formats import read_rule_file, rule_text
    from extractors.ruleset import NO_RULE
    from extractors.why import decide, why_not

    rules = read_rule_file(args.rules)
    states = StateBatch.from_maps([_read_map(args.map)], args.battery)
    if states.grids.shape[1:] != (rules.n_rows, rules.n_cols):
        raise ValueError(f"--map is {states.grids.shape[1]}x{states.grids.shape[2]}, the rules "
                         f"are for {rules.n_rows}x{rules.n_cols} grids")
    if not 0 <= args.battery <= rules.max_battery:
        raise ValueError(f"--battery must be 0..{rules.max_battery} (the rules' battery), got "
                         f"{args.battery}")
    if args.steps < 0:
        raise ValueError(f"--steps must be at least 0, got {args.steps}")
    states.steps[:] = args.steps
    d = decide(rules, states)
    lines = [f"vocabulary {rules.vocabulary}: "
             + ", ".join(f"{k} = {v}" for k, v in d.features.items())]
    if d.rule == NO_RULE:
        lines.append("no rule fires")
    else:
        lines.append(f"rule {d.rule + 1} of {len(rules)} decides: {rule_text(rules.rules[d.rule])}")
    action = None if args.action is None else ACTIONS.index(args.action)
    for w in why_not(rules, states, action=action, max_changes=args.max_changes):
        if w.changes is None:
            lines.append(f"why not {ACTIONS[w.action]}? no change of up to {args.max_changes} "
                         "features makes the rules choose it")
            continue
        what = " and ".join(f"{f} were {new} (not {old})" for f, old, new in w.changes)
        lines.append(f"why not {ACTIONS[w.action]}? if {what}, rule {w.rule + 1} would "
                     f"choose it: {rule_text(rules.rules[w.rule])}")
    return "\n".join(lines)


def main(argv=None) -> int:
    from extractors.formats import RuleFormatError

    args = _parser().parse_args(argv)
    try:
        print(answer(args))
    except (RuleFormatError, ValueError, OSError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
