"""``python -m benchmarks.run``: the study harness's command line (see docs/harness.md)."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

EPILOG = """\
examples:
  python -m benchmarks.run --preset tiny --agent qtable --extractor kmeans
  python -m benchmarks.run --preset small --agent all --extractor all --n-seeds 5 --jobs 2
  python -m benchmarks.run --preset thesis --set env.rules=thesis --agent qtable \\
      --extractor kmeans --out results/thesis-reproduction
  python -m benchmarks.run --preset tiny --agent qtable --extractor tree \\
      --set agents.qtable.alpha=0.2 agents.qtable.budget=5e3 \\
      --set validator.n_policy_episodes=100
  python -m benchmarks.run --agent all --extractor all --executor ray --ray-address auto
  python -m benchmarks.run --list

--set keys: env.KEY ({env_keys}), agents.AGENT.budget and agents.AGENT.PARAM,
extractors.EXTRACTOR.PARAM, experience.KEY, validator.KEY, budget.episodes / budget.steps;
one --set takes several.
Values are literals (5000, 1_000_500, 1e6, 0.2, true, null, thesis, "[64, 64]"); a value
must have its default's type (1e6 and 2.5e3 are integers, 1.5 is not).

A rerun with the same --out skips finished cells and retries failed ones. Bad input exits
with status 2 and one line."""


def _epilog() -> str:
    import dataclasses
    import textwrap

    from dzenv.config import EnvConfig
    from dzenv.worlds import WORLDS

    keys = (f"world ({' | '.join(WORLDS)}: a named world's settings, under the other env "
            "keys; under --set it replaces the preset's world), ") \
        + ", ".join(f.name for f in dataclasses.fields(EnvConfig) if f.init)
    # The environment's fields, as EnvConfig declares them (slip and the rewards included).
    head, _, tail = EPILOG.partition("--set keys:")
    return head + "\n".join(textwrap.wrap("--set keys:" + tail.format(env_keys=keys), 88))


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m benchmarks.run", epilog=_epilog(),
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Train RL agents on DisasterZone, extract rules from each, validate the "
                    "rules and compare: one cell per (agent, extractor, seed), each agent "
                    "trained once per seed and shared by every extractor.")
    p.add_argument("--agent", nargs="+", default=["qtable"], metavar="NAME",
                   help="agents to train, or 'all' (default: qtable)")
    p.add_argument("--extractor", nargs="+", default=["kmeans"], metavar="NAME",
                   help="rule extractors, or 'all' including plugins (default: kmeans)")
    seeds = p.add_mutually_exclusive_group()
    seeds.add_argument("--seeds", nargs="+", type=int, metavar="K",
                       help="seeds to run, e.g. --seeds 0 1 2 (default: 0)")
    seeds.add_argument("--n-seeds", type=int, metavar="N", help="seeds 0..N-1")
    p.add_argument("--preset", default="tiny",
                   help="named preset from benchmarks/presets.toml (default: tiny)")
    p.add_argument("--set", dest="overrides", action="extend", nargs="+", default=[],
                   metavar="KEY=VALUE",
                   help="override preset values: --set a=1 b=2, or --set a=1 --set b=2")
    p.add_argument("--out", metavar="DIR",
                   help="study folder (default: runs/<preset>; the published study lives "
                        "under results/, written with an explicit --out)")
    p.add_argument("--jobs", type=int, default=1, metavar="N",
                   help="parallel worker processes for the local executor (default: 1)")
    p.add_argument("--executor", choices=["local", "ray"], default="local",
                   help="local processes, or one Ray task of one CPU per (agent, seed)")
    p.add_argument("--ray-address", metavar="ADDR",
                   help="Ray cluster to join, e.g. auto or ray://head:10001 "
                        "(default: start a local one)")
    p.add_argument("--ray-timeout", type=float, default=30.0, metavar="SECONDS",
                   help="give up reaching the Ray cluster after this long (default: 30)")
    p.add_argument("--list", action="store_true",
                   help="list agents, extractors (plugins included) and presets, then exit")
    p.add_argument("--quiet", action="store_true",
                   help="no progress bars or log lines (warnings and errors still print)")
    return p


def expand(names: list[str], available: list[str]) -> list[str]:
    """``all`` -> every registered name; otherwise the names, once each, in the given order."""
    if "all" in names:
        return list(available)
    return list(dict.fromkeys(names))


def list_everything() -> str:
    from agents import agent_class, available_agents
    from benchmarks.config import load_presets
    from dzenv.plumbing.plugins import plugin_targets
    from extractors import ENTRY_POINT_GROUP, extractor_class

    lines = ["agents (entry points 'dzrules.agents', plugins included):"]
    for name in available_agents():
        cls = agent_class(name)
        if cls.missing():
            lines.append(f"  {name:<10} NOT INSTALLED (missing {', '.join(cls.missing())}); "
                         f"install with: {cls.install}")
            continue
        lines.append(f"  {name:<10} budget in {cls.budget_unit}; parameters: "
                     f"{_params(cls.param_defaults())}")
    lines.append("extractors (entry points 'dzrules.extractors', plugins included):")
    for name, target in plugin_targets(ENTRY_POINT_GROUP).items():
        try:
            detail = f"parameters: {_params(extractor_class(name).param_defaults())}"
        except Exception as exc:  # a broken plugin is listed, not fatal
            detail = f"FAILS TO LOAD: {exc}"
        lines.append(f"  {name:<10} {target}; {detail}")
    lines.append("presets (benchmarks/presets.toml):")
    for name, preset in load_presets().items():
        lines.append(f"  {name:<10} {preset.get('description', '')}")
    return "\n".join(lines)


def _installed_agents(names: list[str], skipped: list[str]) -> list[str]:
    """For ``--agent all``: an agent of an optional extra that is not installed is skipped
    with a warning (and listed in ``skipped`` for the report); naming it is still fatal."""
    from agents import agent_class

    ok = []
    for name in names:
        missing = agent_class(name).missing()
        if missing:
            note = (f"agent {name!r} (not installed, missing {', '.join(missing)}; "
                    f"install with: {agent_class(name).install})")
            print(f"warning: skipping {note}", file=sys.stderr)
            skipped.append(note)
        else:
            ok.append(name)
    return ok


def _loadable_extractors(names: list[str], skipped: list[str]) -> list[str]:
    """For ``--extractor all``: a plugin that fails to load is skipped with a warning on
    stderr (``--quiet`` or not) and listed in ``skipped`` for the report; naming it
    explicitly is still fatal."""
    from extractors import PluginLoadError, extractor_class

    ok = []
    for name in names:
        try:
            extractor_class(name)
            ok.append(name)
        except PluginLoadError as exc:
            print(f"warning: skipping {exc}", file=sys.stderr)
            skipped.append(str(exc))
    return ok


def _params(defaults: dict) -> str:
    return ", ".join(f"{k}={v!r}" for k, v in defaults.items()) or "none"


def run(args, command: list[str]) -> int:
    from agents import available_agents
    from benchmarks.config import HarnessError, resolve
    from benchmarks.executors import make_executor
    from benchmarks.folder import cells_on_disk
    from benchmarks.report import write_report
    from benchmarks.study import on_terminal, run_study
    from extractors import available_extractors

    started = time.monotonic()
    if args.n_seeds is not None and args.n_seeds < 1:
        raise HarnessError(f"--n-seeds must be at least 1, got {args.n_seeds}")
    seeds = list(range(args.n_seeds)) if args.n_seeds else list(dict.fromkeys(args.seeds or [0]))
    if any(s < 0 for s in seeds):
        raise HarnessError(f"seeds must be non-negative, got {seeds}")
    if args.out is not None and not args.out.strip():
        raise HarnessError("--out is empty; give a folder, e.g. --out runs/mystudy "
                           "(default: runs/<preset>)")
    skipped: list[str] = []
    try:  # everything here is checking input: any ValueError names a bad value
        agents = expand(args.agent, _installed_agents(available_agents(), skipped)
                        if "all" in args.agent else [])
        extractors = (_loadable_extractors(available_extractors(), skipped)
                      if "all" in args.extractor else expand(args.extractor, []))
        config = resolve(args.preset, args.overrides, agents, extractors)
        executor = make_executor(args.executor, args.jobs, args.ray_address, quiet=args.quiet,
                                 ray_timeout=args.ray_timeout)
    except ValueError as exc:
        raise HarnessError(str(exc)) from exc
    out = Path(args.out) if args.out is not None else Path("runs") / args.preset
    # Training bars redraw one line with \r: in a log file or a pipe that is a heap of
    # fragments, so there the driver's plain lines are all the progress shown.
    progress = not args.quiet and args.executor == "local" and on_terminal(sys.stderr)
    study = run_study(config, seeds, out, executor, command, quiet=args.quiet,
                      train_progress=progress,
                      log=lambda msg: print(msg, file=sys.stderr))
    cells = study.cells
    # The report covers the whole study folder, whichever runs made its cells.
    everything = list(dict.fromkeys([*cells_on_disk(out), *cells]))
    paths = write_report(out, everything, config.as_dict(), command, skipped=skipped)
    if not args.quiet:
        from benchmarks.verdict import read_verdict_lines

        for line in read_verdict_lines(paths["verdict"]):
            print(line, file=sys.stderr)
        print(study.summary(time.monotonic() - started, paths["report"]), file=sys.stderr)
    failed = sum(1 for c in cells if not (c.folder(out) / "metrics.json").is_file())
    return 1 if failed else 0


def main(argv: list[str] | None = None) -> int:
    from benchmarks.config import HarnessError
    from extractors import PluginLoadError

    args = build_parser().parse_args(argv)
    command = [Path(sys.executable).name, "-m", "benchmarks.run",
               *(sys.argv[1:] if argv is None else argv)]
    try:
        if args.list:
            print(list_everything())
            return 0
        return run(args, command)
    except (HarnessError, PluginLoadError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted: finished cells are kept; rerun the same command to resume",
              file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
