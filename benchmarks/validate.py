"""Validate a rule file in the thesis's text format, as the thesis's RuleValidator did.

    python -m benchmarks.validate RULES_FILE [--rules v1|thesis] [--plot OUT.png]

Every (rule, state) pair in the file is put into the world (battery full) and the rule's action
applied once: valid (a rescue, or a move without hitting an obstacle), obstacle violation (an
obstacle hit) or static violation (grid and position unchanged). Prints the three percentages;
``--plot`` draws the thesis's stacked bar chart. Bad input: exit status 2 and one line.
"""

from __future__ import annotations

import argparse
import sys

from extractors.formats import RuleFormatError, read_thesis_file
from extractors.validator import ORDERS, plot_validity, validity_of


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="python -m benchmarks.validate",
        description="Validate IF/THEN rules in the thesis's text format (IF, grids of "
                    "'. X S C A' rows each followed by a blank line, THEN Up|Down|Left|Right, "
                    "----): apply each rule's action once in each of its states and report "
                    "the valid / obstacle-violation / static-violation percentages.")
    ap.add_argument("rules_file", metavar="RULES_FILE", help="rule file in the thesis's format")
    ap.add_argument("--rules", choices=("v1", "thesis"), default="v1",
                    help="environment rules to apply: v1 (bumping an obstacle leaves the agent "
                         "in place) or thesis (the agent walks onto it); default v1")
    ap.add_argument("--max-battery", type=int, default=20,
                    help="battery the states start with (the file holds none); default 20")
    ap.add_argument("--order", choices=ORDERS, default="obstacle-first",
                    help="classification order: obstacle-first (a bump is an obstacle "
                         "violation) or thesis (the listing: unchanged state first)")
    ap.add_argument("--plot", metavar="OUT.png", help="also draw the stacked bar chart here")
    return ap


def main(argv=None) -> int:
    args = _parser().parse_args(argv)
    try:
        if args.max_battery < 1:
            raise ValueError(f"--max-battery must be at least 1, got {args.max_battery}")
        ruleset = read_thesis_file(args.rules_file, max_battery=args.max_battery)
        res = validity_of(ruleset, rules=args.rules, max_battery=args.max_battery,
                          order=args.order)
    except FileNotFoundError:
        print(f"error: {args.rules_file}: no such file", file=sys.stderr)
        return 2
    except IsADirectoryError:
        print(f"error: {args.rules_file}: is a folder, not a rule file", file=sys.stderr)
        return 2
    except RuleFormatError as exc:
        print(f"error: {args.rules_file}: {exc}", file=sys.stderr)
        return 2
    except (OSError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(f"rules: {len(ruleset)}  pairs: {res['n_pairs']}  ({args.rules} rules, "
          f"{ruleset.n_rows}x{ruleset.n_cols})")
    print(f"valid: {res['valid_pct']:.2f}%")
    print(f"obstacle violations: {res['obstacle_pct']:.2f}%")
    print(f"static violations: {res['static_pct']:.2f}%")
    if args.plot:
        try:
            plot_validity(res, args.plot, title=f"Validation Results ({args.rules} rules)")
        except (OSError, ValueError) as exc:
            print(f"error: cannot write plot {args.plot}: {exc}", file=sys.stderr)
            return 2
        print(f"plot: {args.plot}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
