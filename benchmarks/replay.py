"""One held-out episode of an agent, step by step, with the rule that fires beside each
decision: the site's step-through replay on every (agent, extractor) page."""

from __future__ import annotations

import dzenv
from dzenv.batch import StateBatch
from dzenv.evaluate import eval_seed
from dzenv.layout import format_grid
from dzenv.world import ACTION_NAMES
from extractors.formats import rule_text
from extractors.ruleset import NO_RULE, RuleSet


def episode_replay(agent, ruleset: RuleSet, env_config, seed: int = 0,
                   max_steps: int = 400) -> dict:
    """The agent plays held-out layout 0 of ``seed`` greedily; per step the grid before it,
    the battery, the agent's action, and the rule set's first firing rule and its action.
    Returns ``{"seed", "layout_seed", "steps": [...], "rescued", "survivors", "agreement"}``."""
    env = dzenv.make(env_config)
    layout_seed = eval_seed(int(seed), 0)
    obs, info = env.reset(seed=layout_seed)
    survivors = int(info["survivors_left"])
    steps, rescued, t = [], 0, 0
    texts = [rule_text(r) for r in ruleset.rules]
    try:
        while t < max_steps:
            state = StateBatch.from_observations([obs], [t])
            action = int(agent.predict(state)[0])
            which = int(ruleset.which_rule(state)[0])
            steps.append({
                "t": t, "grid": format_grid(state.grids[0], (int(state.rows[0]),
                                                             int(state.cols[0]))),
                "battery": int(state.batteries[0]), "action": ACTION_NAMES[action],
                "rule": None if which == NO_RULE else which + 1,
                "rule_text": "no rule fires" if which == NO_RULE else texts[which],
                "rule_action": None if which == NO_RULE
                else ACTION_NAMES[ruleset.rules[which].action]})
            obs, _, terminated, truncated, info = env.step(action)
            rescued += int(info.get("rescued", False))
            t += 1
            if terminated or truncated:
                break
        final = StateBatch.from_observations([obs], [t])
        steps.append({"t": t, "grid": format_grid(final.grids[0], (int(final.rows[0]),
                                                                   int(final.cols[0]))),
                      "battery": int(final.batteries[0]), "action": None, "rule": None,
                      "rule_text": "episode over", "rule_action": None})
    finally:
        env.close()
    decided = [s for s in steps if s["action"] is not None]
    agree = sum(s["action"] == s["rule_action"] for s in decided)
    return {"seed": int(seed), "layout_seed": layout_seed, "steps": steps,
            "rescued": rescued, "survivors": survivors,
            "agreement": agree / len(decided) if decided else None}
