"""How long the k-means extractor takes on Q-tables of thesis size.

    python -m benchmarks.scripts.kmeans_speed [--sizes 1e5 1e6 5e6] [--generalise]

Synthetic Q-tables: distinct random 4x4 states (grid + position keys, as the thesis-preset table)
with mostly negative Q-vectors drawn around 40 prototype vectors, so that there is cluster
structure to find. Prints seconds per size for the whole ``fit`` (normalise, cluster, rules).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from dzenv.batch import StateBatch
from dzenv.config import EnvConfig
from extractors.base import Experience
from extractors.kmeans import KMeansExtractor


def synthetic_experience(n: int, seed: int = 0) -> Experience:
    rng = np.random.default_rng(seed)
    cfg = EnvConfig()
    space = 4**16 * 16
    keys = np.unique(rng.integers(0, space, size=int(n * 1.01) + 10))[:n]
    rng.shuffle(keys)
    states = StateBatch.from_keys(keys, 4, 4, 1)
    protos = -rng.gamma(2.0, 20.0, size=(40, 4))
    q = protos[rng.integers(0, 40, size=len(keys))] + rng.normal(0, 3.0, size=(len(keys), 4))
    return Experience(env_config=cfg, states=states, q_values=q,
                      actions=np.argmax(q, axis=1), teacher=lambda s: np.zeros((len(s), 4)),
                      make_env=lambda: None)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sizes", nargs="+", type=float, default=[1e5, 1e6, 5e6])
    ap.add_argument("--generalise", action="store_true")
    args = ap.parse_args(argv)
    # Compile the numba paths once, outside the timings.
    KMeansExtractor(generalise=args.generalise).fit(synthetic_experience(1000))
    for n in args.sizes:
        exp = synthetic_experience(int(n))
        start = time.perf_counter()
        est = KMeansExtractor(generalise=args.generalise).fit(exp)
        secs = time.perf_counter() - start
        print(f"N={int(n):>9,d}  {secs:7.2f} s  {est.rules_.meta['algorithm']:<15s} "
              f"rules={len(est.rules_)}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
