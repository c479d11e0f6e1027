"""The rule workbench: re-score a rule file, perhaps edited by hand, as a policy against the
agent it explains, beside the rule set the study extracted.

    python -m benchmarks.play RULES --study STUDY --agent NAME --seed N [--extractor NAME]

``RULES`` is any rule file the project writes (``rules.json``, ``rules_readable.txt``, the
thesis's ``rules.txt``). The agent comes from the study folder, and the rules are scored by
the study's own validator settings (the same held-out layouts and episodes), so a file left
unedited gives the cell's figures again. Which cell is "the original": the one ``RULES`` lies
in, else ``--extractor``'s. Bad input: exit status 2 and one line.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

from benchmarks.config import did_you_mean
from benchmarks.folder import cell_relpath

# (record key, label, format) in the order printed; rates as fractions, the rest as written.
SHOWN = (
    ("rules_rescue_rate", "rescue (rules alone)", "{:.4f}"),
    ("rules_mean_return", "return (rules alone)", "{:.2f}"),
    ("rules_fallback_pct", "no rule fired, % of steps", "{:.2f}"),
    ("fidelity", "fidelity", "{:.4f}"),
    ("fidelity_weighted", "fidelity, gap-weighted", "{:.4f}"),
    ("coverage", "coverage", "{:.4f}"),
    ("valid_pct", "valid %", "{:.2f}"),
    ("valid_pct_reachable", "valid % where a survivor is reachable", "{:.2f}"),
    ("agent_valid_pct", "the agent's own valid % on the same states", "{:.2f}"),
    ("obstacle_pct", "obstacle violations %", "{:.2f}"),
    ("static_pct", "static violations %", "{:.2f}"),
    ("n_rules", "rules", "{:.0f}"),
    ("n_conditions", "conditions", "{:.0f}"),
    ("rules_read_mean", "rules read per decision", "{:.2f}"),
    ("conditions_read_mean", "conditions read per decision", "{:.2f}"),
    ("agent_rescue_rate", "agent's rescue", "{:.4f}"),
)


class PlayError(Exception):
    """Bad input to the workbench: one line for the user."""


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="python -m benchmarks.play",
        description="Re-score a rule file (rules.json, rules_readable.txt or the thesis's "
                    "rules.txt, perhaps edited by hand) as a policy against a study's agent, on "
                    "the study's own held-out layouts: rescue and return of the rules alone, "
                    "fidelity and gap-weighted fidelity against the agent, coverage and "
                    "validity, beside the extracted rule set's figures.",
        epilog="example:\n  python -m benchmarks.play results/thesis-v2/cells/thesis/qtable/"
               "tree/seed0/rules_readable.txt \\\n      --study results/thesis-v2 --agent qtable "
               "--seed 0",
        formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("rules", metavar="RULES", help="the rule file to score")
    ap.add_argument("--study", required=True, metavar="STUDY",
                    help="study folder holding the agent (e.g. results/thesis-v2)")
    ap.add_argument("--agent", required=True, metavar="NAME", help="agent the rules explain")
    ap.add_argument("--seed", type=int, default=0, help="the agent's seed (default 0)")
    ap.add_argument("--extractor", metavar="NAME",
                    help="cell to compare with when RULES lies outside the study's cells "
                         "(default: the cell RULES lies in, else none)")
    ap.add_argument("--preset", metavar="PRESET",
                    help="the study's preset, where it holds several (default: its only one)")
    ap.add_argument("--json", metavar="OUT.json", help="also write the record here")
    return ap


def _only(study: Path, pattern: str, what: str, given: str | None) -> str:
    found = sorted(p.name for p in study.glob(pattern) if p.is_dir())
    if given is not None:
        if given not in found:
            raise PlayError(f"{what} {given!r} is not in {study}; there: "
                            f"{', '.join(found) or 'none'}{did_you_mean(given, found)}")
        return given
    if len(found) != 1:
        raise PlayError(f"{study} holds {len(found)} {what}s ({', '.join(found) or 'none'}): "
                        f"name one with --{what}")
    return found[0]


def find_cells(args) -> tuple[Path, Path | None]:
    """``(a cell folder of this agent and seed, the original cell or None)``."""
    study = Path(args.study)
    if not (study / "cells").is_dir():
        raise PlayError(f"{study} is not a study folder (no cells/ in it)")
    preset = _only(study, "cells/*", "preset", args.preset)
    agents = sorted(p.name for p in (study / "cells" / preset).iterdir() if p.is_dir())
    if args.agent not in agents:
        raise PlayError(f"agent {args.agent!r} is not in {study}; there: {', '.join(agents)}"
                        f"{did_you_mean(args.agent, agents)}")
    mine = sorted(study.glob(f"cells/{preset}/{args.agent}/*/seed{args.seed}/metrics.json"))
    if not mine:
        seeds = sorted({p.parent.name for p in study.glob(f"cells/{preset}/{args.agent}/*/seed*")})
        raise PlayError(f"no finished cell of {args.agent} seed {args.seed} in {study}; seeds "
                        f"there: {', '.join(seeds) or 'none'}")
    rules = Path(args.rules).resolve()
    original = None
    for m in mine:
        if m.parent.resolve() == rules.parent:
            original = m.parent
    if args.extractor is not None:
        original = study / cell_relpath(preset, args.agent, args.extractor, args.seed)
        if not (original / "metrics.json").is_file():
            extractors = sorted(m.parent.parent.name for m in mine)
            raise PlayError(f"extractor {args.extractor!r} has no finished cell for "
                            f"{args.agent} seed {args.seed}; there: {', '.join(extractors)}"
                            f"{did_you_mean(args.extractor, extractors)}")
    return (original or mine[0].parent), original


def load_context(cell: Path, study: Path):
    """The agent, environment and validator the cell was scored with."""
    from agents import AgentFileError, load_agent
    from dzenv.config import EnvConfig
    from extractors.validator import RuleValidator

    config = json.loads((cell / "config.json").read_text())
    settings = config["settings"]
    env_config = EnvConfig(**settings["env"])
    folder = study / config["agent_dir"] / "agent"
    if not folder.is_dir():
        raise PlayError(f"{folder}: the trained agent is not in this study folder (published "
                        "studies keep only the agents their README lists); train it again with: "
                        + " ".join(config.get("command", ["python -m benchmarks.run ..."])))
    try:
        agent = load_agent(folder)
    except AgentFileError as exc:
        raise PlayError(str(exc)) from None
    validator = RuleValidator(env_config, int(settings["seed"]), **settings["validator"])
    return agent, env_config, validator


def read_rules(path: str, env_config, original: Path | None):
    from extractors.formats import RuleFormatError, read_rule_file, read_rules_json

    source = None
    if original is not None and (original / "rules.json").is_file():
        source = read_rules_json(original / "rules.json")
    try:
        ruleset = read_rule_file(path, env_config.size, env_config.size, env_config.max_battery,
                                 exact_source=source)
    except FileNotFoundError:
        raise PlayError(f"{path}: no such file") from None
    except IsADirectoryError:
        raise PlayError(f"{path}: is a folder, not a rule file") from None
    except RuleFormatError as exc:
        raise PlayError(f"{path}: {exc}") from None
    if (ruleset.n_rows, ruleset.n_cols) != (env_config.size, env_config.size):
        raise PlayError(f"{path}: rules for a {ruleset.n_rows}x{ruleset.n_cols} grid, the study's "
                        f"world is {env_config.size}x{env_config.size}")
    return ruleset


def _fmt(fmt: str, value) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "-"
    return fmt.format(value)


def table(record: dict, original: dict | None) -> str:
    rows = [("", "these rules", "extracted" if original else "")]
    for key, label, fmt in SHOWN:
        mine = record.get(key)
        theirs = original.get(key) if original else None
        rows.append((label, _fmt(fmt, mine), _fmt(fmt, theirs)))
    width = [max(len(r[i]) for r in rows) for i in range(3)]
    return "\n".join(f"{r[0]:<{width[0]}}  {r[1]:>{width[1]}}  {r[2]:>{width[2]}}".rstrip()
                     for r in rows)


def main(argv=None) -> int:
    args = _parser().parse_args(argv)
    t0 = time.perf_counter()
    try:
        cell, original = find_cells(args)
        agent, env_config, validator = load_context(cell, Path(args.study))
        ruleset = read_rules(args.rules, env_config, original)
        # The agent's own evaluation is the cell's (the same episodes): only the rules play.
        theirs = json.loads((cell / "metrics.json").read_text())
        # Nor the rules without their default (rules_fallback_rescue_rate): not shown here.
        record = validator.score(ruleset, agent, agent_policy=False, body_policy=False)
    except PlayError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except (OSError, ValueError, KeyError) as exc:  # a damaged cell: config or metrics
        print(f"error: {args.study}: damaged study folder ({type(exc).__name__}: {exc})",
              file=sys.stderr)
        return 2
    for key in ("agent_mean_return", "agent_rescue_rate", "agent_success_rate",
                "agent_explore_rescue_rate"):
        record[key] = theirs.get(key, math.nan)
    if original is None:
        theirs = None
    print(f"{args.rules}: {len(ruleset)} rules; {args.agent} seed {args.seed} of {args.study}, "
          f"{int(record['heldout_states'])} held-out states, {validator.n_policy_episodes} "
          f"episodes")
    print(table(record, theirs))
    if original:
        print(f"extracted: {original}")
    if args.json:
        from dzenv.plumbing.files import write_json

        try:
            write_json(args.json, {"rules": str(args.rules), "agent": args.agent,
                                   "seed": args.seed, "study": str(args.study),
                                   "record": record})
        except OSError as exc:
            print(f"error: cannot write {args.json}: {exc}", file=sys.stderr)
            return 2
    print(f"scored in {time.perf_counter() - t0:.1f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
