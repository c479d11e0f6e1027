"""How much of a world one planned concept solves on its own: a fixed policy that follows the
concept, with no learning, beside what the learners keyed on it reach.

The policy: move as the concept says where it names a survivor; otherwise walk the shortest
path to a charger (``charger_path``) and, standing on one with the battery short of full, bump
its first closed side to charge (``bump``). ``--wait-for-reserve`` also stays on a charger until
``reserve`` says the plan has a fifth to spare or the battery is full (for slip). ``--concept
none`` only charges: it rescues nobody it does not stumble on, the yardstick a reward is checked
against (``--reward-rescue R`` plays the world with another rescue reward, e.g. the city under
the +50 of ``dzenv.worlds.aligned``, where charging out-earns every rescue plan).

    python -m benchmarks.scripts.concept_policies --world battery8 --concept affordable_path
    python -m benchmarks.scripts.concept_policies --world battery8 --variant deadlines \\
        --concept timely_path --episodes 300
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

VARIANTS = ("", "slip", "deadlines")
# Direction codes (dzenv.features.DIRECTION_LABELS: none, here, up, down, left, right) to
# actions; none and here read as Up, never used where the concept names a survivor.
_ACTION_OF_CODE = np.array([0, 0, 0, 1, 2, 3], dtype=np.int64)


def concept_policy(cfg, concept: str, wait_for_reserve: bool = False):
    from dzenv.concepts import KEY_NAMES, key_vector_batch

    col = {n: i for i, n in enumerate(KEY_NAMES)}

    def policy(states):  # concept None: charge only
        v = key_vector_batch(states.grids, states.rows, states.cols,
                             states.known_batteries(cfg.max_battery), cfg.max_battery,
                             states.known_steps(), cfg.step_limit, states.deadline_cells())
        bump = v[:, col["bump"]]
        charging = (v[:, col["here"]] == 3) & (v[:, col["full"]] == 0) & (bump > 0)
        out = _ACTION_OF_CODE[v[:, col["charger_path"]]].copy()
        out[charging] = bump[charging] - 1  # bump codes 1..4 are the actions 0..3
        if concept is None:
            return out
        target = v[:, col[concept]]
        go = target >= 2
        if wait_for_reserve:
            go &= (v[:, col["reserve"]] == 1) | (v[:, col["full"]] == 1) | ~charging
        out[go] = _ACTION_OF_CODE[target[go]]
        return out

    return policy


def main(argv=None) -> int:
    from dzenv.concepts import KEY_VOCABULARY
    from dzenv.worlds import WORLDS

    directions = [f.name for f in KEY_VOCABULARY if f.name.endswith("_path")]
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--world", default="battery8", help=f"among {', '.join(WORLDS)}")
    parser.add_argument("--variant", default="", help="'', slip or deadlines")
    parser.add_argument("--concept", default="affordable_path",
                        help=f"a direction concept: {', '.join(directions)}; or none (charge "
                             "only)")
    parser.add_argument("--wait-for-reserve", action="store_true",
                        help="on a charger, wait until the plan has its reserve or the "
                             "battery is full")
    parser.add_argument("--episodes", type=int, default=300, help="held-out layouts")
    parser.add_argument("--seed", type=int, default=0, help="evaluation seed (its layouts)")
    parser.add_argument("--reward-rescue", type=float, default=None,
                        help="play the world with this rescue reward instead of its own")
    parser.add_argument("--planner", action="store_true",
                        help="also play agents.planner (the rescue planner) on the same layouts")
    args = parser.parse_args(argv)
    if args.world not in WORLDS or args.variant not in VARIANTS \
            or args.concept not in (*directions, "none") or args.episodes < 1 or args.seed < 0:
        print(f"concept_policies: --world among {', '.join(WORLDS)}, --variant among "
              f"'', slip, deadlines, --concept among {', '.join(directions)}, none, "
              f"--episodes >= 1, --seed >= 0; got {args.world!r}, {args.variant!r}, "
              f"{args.concept!r}, {args.episodes}, {args.seed}", file=sys.stderr)
        return 2
    if args.planner and args.variant == "deadlines":
        print("concept_policies: --planner: the planner does not model deadlines; use it with "
              "--variant '' or slip", file=sys.stderr)
        return 2
    from dzenv.evaluate import evaluate_policy
    from dzenv.worlds import world

    cfg = world(args.world, slip=args.variant == "slip", deadlines=args.variant == "deadlines")
    if args.reward_rescue is not None:
        try:
            cfg = cfg.replace(reward_rescue=args.reward_rescue)
        except ValueError as exc:
            print(f"concept_policies: --reward-rescue: {exc}", file=sys.stderr)
            return 2
    concept = None if args.concept == "none" else args.concept
    result = evaluate_policy(concept_policy(cfg, concept, args.wait_for_reserve), cfg,
                             args.episodes, args.seed)
    name = args.world + (f"-{args.variant}" if args.variant else "")
    waiting = " (waiting for the reserve)" if args.wait_for_reserve else ""
    what = "charge only" if concept is None else f"follow {concept}{waiting}, else charge"
    print(f"{name} (rescue reward {cfg.reward_rescue:g}): {what}: rescue "
          f"{result['rescue_rate']:.4f}, return {result['mean_return']:.1f}, battery run flat "
          f"{result['battery_death_rate']:.3f} ({args.episodes} held-out layouts of seed "
          f"{args.seed})")
    if args.planner:
        from agents.base import make_agent
        from dzenv.evaluate import evaluate_agent

        result = evaluate_agent(make_agent("planner", cfg, seed=0), cfg, args.episodes, args.seed)
        print(f"{name} (rescue reward {cfg.reward_rescue:g}): planner: rescue "
              f"{result['rescue_rate']:.4f}, return {result['mean_return']:.1f}, battery run "
              f"flat {result['battery_death_rate']:.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
