"""The same trained agents, rules by the sampled MiniBatchKMeans default instead of full KMeans.

    python results/thesis-listing/contrast.py results/thesis-listing 0 1

Needs the agents the study saved (kept locally, not published). One JSON line per seed.
"""
import json
import sys
import time

from agents import load_agent
from extractors import make_extractor
from extractors.experience import collect_experience
from extractors.validator import largest_rule, validity

out = sys.argv[1]
for seed in map(int, sys.argv[2:]):
    agent = load_agent(f"{out}/agents/thesis-listing/qtable/seed{seed}/agent")
    cfg = agent.env_config
    exp = collect_experience(agent, cfg, n_episodes=200, seed=seed)
    t = time.perf_counter()
    rs = make_extractor("kmeans", normalise="max").fit(exp).rules_
    secs = time.perf_counter() - t
    v = {o: validity(rs, cfg, order=o) for o in ("thesis", "obstacle-first")}
    sizes = sorted((len(r.states) for r in rs.rules), reverse=True)
    triple = {o: [round(v[o][k], 2) for k in ("valid_pct", "obstacle_pct", "static_pct")]
              for o in v}
    print(json.dumps({"seed": seed, "algorithm": rs.meta["algorithm"], "seconds": round(secs, 1),
                      "thesis_order": triple["thesis"], "obstacle_first": triple["obstacle-first"],
                      **largest_rule(rs), "sizes": sizes[:5]}), flush=True)
