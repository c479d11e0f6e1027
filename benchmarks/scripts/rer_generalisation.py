"""How far RER's rules generalise as its thresholds move (issue 10).

Trains (or loads) a feature-keyed ``qtable`` on the thesis preset (v1), collects its experience,
fits offline ``rer`` for each (t_gen, t_shrink) pair and reports, on held-out states: the number
of learnt rules, the coverage and fidelity of those rules without the default rule, the share of
states the default rule decides and its agreement with the agent there, the fidelity of the
whole list, and the rescue rate of the rules alone (default rule included, never a fallback)
against the agent's. ``--online`` adds the two-level agent's own rules (``top_level="weighted"``)
trained for ``--online-episodes``, with fidelity measured against that agent (its own rescue
rate in the row's label; "x agent" stays against the qtable's).

    python -m benchmarks.scripts.rer_generalisation --help
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np

from agents import load_agent, make_agent
from dzenv.config import EnvConfig
from dzenv.evaluate import evaluate_agent, evaluate_policy
from extractors import make_extractor
from extractors.experience import collect_experience
from extractors.ruleset import NO_RULE
from extractors.validator import heldout_states


def floats(text: str) -> list[float]:
    try:
        return [float(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"a comma-separated list of numbers, got {text!r}") from None


def measure(rs, held, agent_actions, cfg, eval_episodes, seed) -> dict:
    """Figures of one rule set on the held-out states and layouts."""
    body = type(rs)(rs.body, rs.n_rows, rs.n_cols, rs.max_battery)
    fires = body.predict(held) != NO_RULE if len(body) else np.zeros(len(held), bool)
    pred = rs.predict(held)
    agree = pred == agent_actions
    by_default = rs.decided_by_default(held)
    play = evaluate_policy(rs.predict, cfg, eval_episodes, seed)
    return {
        "rules": len(body),
        "coverage": float(fires.mean()),
        "fidelity_body": float(agree[fires].mean()) if fires.any() else float("nan"),
        "default_share": float(by_default.mean()),
        "default_agree": float(agree[by_default].mean()) if by_default.any() else float("nan"),
        "fidelity": float(agree.mean()),
        "rescue": play["rescue_rate"],
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--episodes", type=int, default=1_000_500,
                    help="training episodes of the qtable (fewer for a quick look)")
    ap.add_argument("--agent", default=None, help="folder of a saved agent to use instead")
    ap.add_argument("--experience-episodes", type=int, default=200)
    ap.add_argument("--heldout-episodes", type=int, default=50)
    ap.add_argument("--eval-episodes", type=int, default=1000)
    ap.add_argument("--t-gen", type=floats, default=floats("4,1,0.5,0.25,0.1"))
    ap.add_argument("--t-shrink", type=floats, default=floats("1,0,-1"))
    ap.add_argument("--max-rules", default="none",
                    help="comma-separated max_rules values to sweep ('none' = no bound)")
    ap.add_argument("--order", default="ratio,confidence",
                    help="comma-separated decision-list orders to sweep")
    ap.add_argument("--extract-if", default="new,unmatched",
                    help="comma-separated extract_if values to sweep")
    ap.add_argument("--max-transitions", type=int, default=100_000)
    ap.add_argument("--online", action="store_true", help="also the two-level agent's rules")
    ap.add_argument("--online-episodes", type=int, default=20_000)
    ap.add_argument("--out", default=None, help="write the markdown table here too")
    args = ap.parse_args(argv)
    for name in ("episodes", "experience_episodes", "heldout_episodes", "eval_episodes",
                 "online_episodes", "max_transitions"):
        if getattr(args, name) < 1:
            print(f"--{name.replace('_', '-')} must be a positive integer, "
                  f"got {getattr(args, name)}", file=sys.stderr)
            return 2
    try:
        sizes = [None if m.strip() == "none" else int(m) for m in args.max_rules.split(",")]
    except ValueError:
        print(f"--max-rules must list integers or 'none', got {args.max_rules!r}",
              file=sys.stderr)
        return 2
    grid = [(o, ex, tg, ts, m) for o in args.order.split(",")
            for ex in args.extract_if.split(",")
            for tg in args.t_gen for ts in args.t_shrink if ts <= tg for m in sizes]
    if not grid:
        print("rer_generalisation: no (t_gen, t_shrink) pair with t_shrink <= t_gen",
              file=sys.stderr)
        return 2
    try:  # every value checked before anything trains
        for o in args.order.split(","):
            for ex in args.extract_if.split(","):
                make_extractor("rer", order=o, extract_if=ex)
        for o, ex, tg, ts, m in grid:
            make_extractor("rer", mode="offline", t_gen=tg, t_shrink=ts, extract_if=ex,
                           order=o, max_rules=m, max_transitions=args.max_transitions)
    except ValueError as exc:
        print(f"rer_generalisation: {exc}", file=sys.stderr)
        return 2
    cfg = EnvConfig()
    t0 = time.time()
    if args.agent:
        agent = load_agent(args.agent)
    else:
        agent = make_agent("qtable", cfg, seed=args.seed)
        agent.learn(args.episodes)
    exp = collect_experience(agent, cfg, n_episodes=args.experience_episodes, seed=args.seed)
    held = heldout_states(agent, cfg, args.heldout_episodes, args.seed)
    acts = agent.predict(held)
    agent_rescue = evaluate_agent(agent, cfg, args.eval_episodes, args.seed)["rescue_rate"]
    lines = [f"agent qtable (view {agent.view}), seed {args.seed}: rescue {agent_rescue:.3f} on "
             f"{args.eval_episodes} held-out layouts; {len(exp.transitions.action)} "
             f"transitions, {len(held)} held-out states",
             "",
             "| source | extract_if | t_gen | t_shrink | rules | coverage | fidelity (rules) "
             "| default share | default agrees | fidelity (all) | rescue | x agent |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    print("\n".join(lines), flush=True)

    def row(source, ex, tg, ts, m):
        line = (f"| {source} | {ex} | {tg} | {ts} | {m['rules']} | {m['coverage']:.3f} | "
                f"{m['fidelity_body']:.3f} | {m['default_share']:.3f} | "
                f"{m['default_agree']:.3f} | {m['fidelity']:.3f} | {m['rescue']:.3f} | "
                f"{m['rescue'] / agent_rescue:.2f} |")
        lines.append(line)
        print(line, flush=True)

    for o, ex, tg, ts, m in grid:
        rs = make_extractor("rer", mode="offline", t_gen=tg, t_shrink=ts, extract_if=ex,
                            order=o, max_rules=m,
                            max_transitions=args.max_transitions).fit(exp).rules_
        row(f"offline, {o}" + (f", max_rules {m}" if m else ""), ex, tg, ts,
            measure(rs, held, acts, cfg, args.eval_episodes, args.seed))
    if args.online:
        for tg, ts in ((4.0, 1.0), (args.t_gen[-1], args.t_shrink[-1])):
            two = make_agent("qtable", cfg, seed=args.seed, top_level="weighted",
                             two_level={"t_gen": tg, "t_shrink": ts})
            two.learn(args.online_episodes)
            e2 = collect_experience(two, cfg, n_episodes=args.experience_episodes,
                                    seed=args.seed)
            rs = make_extractor("rer", mode="online", order="confidence").fit(e2).rules_
            # Fidelity against the two-level agent itself, on the states it visits.
            held2 = heldout_states(two, cfg, args.heldout_episodes, args.seed)
            row(f"online ({args.online_episodes} ep.; agent rescue "
                f"{evaluate_agent(two, cfg, args.eval_episodes, args.seed)['rescue_rate']:.3f})"
                ", confidence", "new", tg, ts,
                measure(rs, held2, two.predict(held2), cfg, args.eval_episodes, args.seed))
    lines.append("")
    lines.append(f"({time.time() - t0:.0f} s)")
    if args.out:
        with open(args.out, "w") as fh:
            command = " ".join(sys.argv[1:] if argv is None else argv)
            fh.write("# RER generalisation sweep\n\nCommand: `python -m "
                     f"benchmarks.scripts.rer_generalisation {command}`\n\n"
                     + "\n".join(lines) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
