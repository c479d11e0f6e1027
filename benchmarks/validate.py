"""Validate a rule file, as the thesis's RuleValidator did.

    python -m benchmarks.validate RULES_FILE [--rules v1|thesis] [--plot OUT.png]

``RULES_FILE`` is any rule file the project writes: the thesis's text (``rules.txt``), JSON
(``rules.json``) or the readable text (``rules_readable.txt``), perhaps edited by hand.
Every (rule, state) pair is put into the world (battery full) and the rule's action applied
once: valid (a rescue, or a move without hitting an obstacle), obstacle violation (an obstacle
hit) or static violation (grid and position unchanged). Exact-state rules list their states;
a predicate rule's states are those where it decides when the rule set plays ``--layouts``
held-out layouts of the world (the study cell's, from the ``config.json`` beside the file,
else ``--preset``'s). Prints the three percentages; ``--plot`` draws the thesis's stacked bar
chart. Bad input: exit status 2 and one short line (an error never echoes more than 200
characters of the file).

The text format draws the agent's cell as ``A`` and drops what lies under it, so a state read
back may differ from the one a study validated; the last line says whether the exact states
of the ``rules.json`` beside the file give the same figures, or that they cannot.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from extractors.formats import RuleFormatError, read_rule_file
from extractors.validator import ORDERS, validity_of


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="python -m benchmarks.validate",
        description="Validate IF/THEN rules in the thesis's text format (IF, grids of "
                    "'. X S C A' rows each followed by a blank line, THEN Up|Down|Left|Right, "
                    "----): apply each rule's action once in each of its states and report "
                    "the valid / obstacle-violation / static-violation percentages. Also "
                    "reads the project's rules.json and rules_readable.txt.")
    ap.add_argument("rules_file", metavar="RULES_FILE",
                    help="rule file: thesis text, rules.json or rules_readable.txt")
    ap.add_argument("--rules", choices=("v1", "thesis"), default="v1",
                    help="environment rules to apply: v1 (bumping an obstacle leaves the agent "
                         "in place) or thesis (the agent walks onto it); default v1")
    ap.add_argument("--max-battery", type=int, default=20,
                    help="battery the states start with (the file holds none); default 20")
    ap.add_argument("--order", choices=ORDERS, default="obstacle-first",
                    help="classification order: obstacle-first (a bump is an obstacle "
                         "violation) or thesis (the listing: unchanged state first)")
    ap.add_argument("--plot", metavar="OUT.png", help="also draw the stacked bar chart here")
    ap.add_argument("--preset", default="thesis", metavar="PRESET",
                    help="world whose layouts predicate rules play, when no config.json lies "
                         "beside the file (default thesis)")
    ap.add_argument("--layouts", type=int, default=200, metavar="N",
                    help="held-out layouts predicate rules play (default 200)")
    return ap


def world_of(rules_file: str, args) -> tuple[dict, str]:
    """The environment settings a rule file is read and played in: the study cell's (the
    ``config.json`` beside the file), else ``--preset``'s; and where they came from."""
    import json

    from benchmarks.config import preset_env

    beside = Path(rules_file).with_name("config.json")
    if beside.is_file():
        try:
            return json.loads(beside.read_text())["settings"]["env"], str(beside)
        except (ValueError, KeyError, TypeError):
            pass  # not a cell's config: fall back on the preset
    return preset_env(args.preset), f"preset {args.preset}"


def read_rules(rules_file: str, args):
    """Any rule file the project writes; readable text without its header takes the world's
    shape and battery, and its exact rules the states of the ``rules.json`` beside it."""
    from dzenv.config import EnvConfig
    from extractors.formats import read_rules_json, sniff_format

    with open(rules_file, "rb") as fh:
        fmt = sniff_format(fh.read(4096).decode("utf-8", errors="replace"))
    if fmt != "readable":
        return read_rule_file(rules_file, max_battery=args.max_battery)
    cfg = EnvConfig(**world_of(rules_file, args)[0])
    beside = Path(rules_file).with_name("rules.json")
    source = read_rules_json(beside) if beside.is_file() and \
        beside.stat().st_size <= MAX_COMPARE_BYTES else None
    return read_rule_file(rules_file, cfg.size, cfg.size, cfg.max_battery, exact_source=source)


def predicate_states(ruleset, rules_file: str, args):
    """Where a predicate rule set decides: the states it visits playing ``args.layouts``
    held-out layouts (a random action where no rule fires), in ``world_of``'s world."""
    import numpy as np

    import dzenv
    from dzenv.config import EnvConfig
    from dzenv.rollout import rollout
    from extractors.validator import heldout_seeds

    env, where = world_of(rules_file, args)
    cfg = EnvConfig(**{**env, "rules": args.rules})
    if (cfg.size, cfg.size) != (ruleset.n_rows, ruleset.n_cols):
        raise ValueError(f"rules for a {ruleset.n_rows}x{ruleset.n_cols} grid, the world "
                         f"({where}) is {cfg.size}x{cfg.size}: name a --preset of that size")
    rng = np.random.default_rng(0)

    def policy(states):
        actions = ruleset.predict(states)
        none = actions < 0
        actions[none] = rng.integers(0, 4, int(none.sum()))
        return actions

    return rollout(lambda: dzenv.make(cfg), heldout_seeds(0, args.layouts), policy).states


MAX_MESSAGE = 200  # characters of an error message: a 5 MB line must not come back whole
MAX_COMPARE_BYTES = 500 * 2**20  # compare with rules.json beside the file up to this size


def _short(text: str) -> str:
    text = " ".join(str(text).split())
    return text if len(text) <= MAX_MESSAGE else text[:MAX_MESSAGE] + f"... ({len(text)} chars)"


def _triple(res: dict) -> str:
    return f"{res['valid_pct']:.2f} / {res['obstacle_pct']:.2f} / {res['static_pct']:.2f}"


def exact_note(rules_file: str, res: dict, args) -> str:
    """Say whether these figures can match the cell's. The text format draws the agent's
    cell as 'A' and drops what lies under it (a charger, or an obstacle the thesis's rules
    let it stand on), so a state read back from text may not be the state that was
    validated; a study cell's rules.json keeps the exact states."""
    from extractors.formats import from_json

    exact = Path(rules_file).with_name("rules.json")
    lossy = ("the text format drops what lies under the agent ('A'), so figures from it can "
             "differ from the cell's metrics.json, which validates the exact states")
    if not exact.is_file() or exact.stat().st_size > MAX_COMPARE_BYTES:
        return f"note: {lossy}; its rules.json (exact states) gives the cell's figures"
    try:
        ruleset = from_json(exact.read_text())
        got = validity_of(ruleset, rules=args.rules, max_battery=args.max_battery,
                          order=args.order)
    except (OSError, ValueError) as exc:
        return f"note: {lossy}; {exact} could not be compared ({_short(exc)})"
    if _triple(got) == _triple(res):
        return f"the exact states in {exact} give the same figures"
    return (f"note: {exact} (exact states) gives {_triple(got)} valid / obstacle / static: "
            f"these figures cannot match it, as {lossy}")


def main(argv=None) -> int:
    args = _parser().parse_args(argv)
    try:
        if args.max_battery < 1:
            raise ValueError(f"--max-battery must be at least 1, got {args.max_battery}")
        if args.layouts < 1:
            raise ValueError(f"--layouts must be at least 1, got {args.layouts}")
        ruleset = read_rules(args.rules_file, args)
        states = (predicate_states(ruleset, args.rules_file, args)
                  if any(not r.is_exact for r in ruleset.rules) else None)
        res = validity_of(ruleset, rules=args.rules, max_battery=ruleset.max_battery,
                          order=args.order, states=states)
    except FileNotFoundError:
        print(f"error: {_short(args.rules_file)}: no such file", file=sys.stderr)
        return 2
    except IsADirectoryError:
        print(f"error: {_short(args.rules_file)}: is a folder, not a rule file", file=sys.stderr)
        return 2
    except RuleFormatError as exc:
        print(f"error: {_short(args.rules_file)}: {_short(exc)}", file=sys.stderr)
        return 2
    except (OSError, ValueError, MemoryError) as exc:
        print(f"error: {_short(exc)}", file=sys.stderr)
        return 2
    print(f"rules: {len(ruleset)}  pairs: {res['n_pairs']}  ({args.rules} rules, "
          f"{ruleset.n_rows}x{ruleset.n_cols})")
    print(f"valid: {res['valid_pct']:.2f}%")
    print(f"obstacle violations: {res['obstacle_pct']:.2f}%")
    print(f"static violations: {res['static_pct']:.2f}%")
    if ruleset.meta.get("source") == "thesis-text":
        print(exact_note(args.rules_file, res, args))
    if states is not None:
        print(f"predicate rules: validated where they decide over {len(states)} states of "
              f"their own play on {args.layouts} held-out layouts; a study cell's figures use "
              "its agent's held-out states (python -m benchmarks.play scores a file that way)")
    if args.plot:
        from benchmarks.plots import plot_validity  # matplotlib only when plotting

        try:
            plot_validity(res, args.plot, title=f"Validation Results ({args.rules} rules)")
        except (OSError, ValueError) as exc:
            print(f"error: cannot write plot {_short(args.plot)}: {_short(exc)}",
                  file=sys.stderr)
            return 2
        print(f"plot: {args.plot}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
