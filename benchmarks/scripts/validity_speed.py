"""How fast the validator classifies (rule, state) pairs: valid, obstacle or static.

    python -m benchmarks.scripts.validity_speed [--pairs 1e5 1e6 1e7]

Random 4x4 state keys (the thesis world's key space), one action for all, after one call that
compiles. Prints seconds and pairs per second for each size (the best of ``--repeats``).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from extractors.validator import classify_pairs


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--pairs", nargs="+", type=float, default=[1e5, 1e6],
                        help="numbers of pairs (default: 1e5 1e6)")
    parser.add_argument("--repeats", type=int, default=3, help="runs per size (default: 3)")
    args = parser.parse_args(argv)
    rng = np.random.default_rng(0)
    classify_pairs(np.zeros(10, np.int64), np.zeros(10), 4, 4, 20, False)  # compile
    print("pairs        seconds  pairs/s")
    for n in (int(p) for p in args.pairs):
        keys = rng.integers(0, 4**16 * 16, n)
        actions = np.zeros(n)
        best = float("inf")
        for _ in range(args.repeats):
            start = time.perf_counter()
            cats = classify_pairs(keys, actions, 4, 4, 20, False)
            best = min(best, time.perf_counter() - start)
        assert len(cats) == n
        print(f"{n:>10,}  {best:8.3f}  {n / best:>10,.0f}")


if __name__ == "__main__":
    main()
