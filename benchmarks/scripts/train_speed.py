"""Training speed of the compiled ``qtable`` learner, side by side with plain Python.

    python -m benchmarks.scripts.train_speed                       # the thesis run, both rule sets
    python -m benchmarks.scripts.train_speed --rules thesis --episodes 200000 \\
        --transcription-steps 500000
    python -m benchmarks.scripts.train_speed --episodes 100000 --rules v1 --reference-episodes 5000

The thesis's run: 1,000,500 episodes on a 4x4 grid, 5 obstacles, 4 survivors, 2 chargers,
battery 20, 100 steps. Each rule set is timed in a fresh process, so that its peak memory
(``ru_maxrss``) is its own; compilation is done (and cached) before the clock starts. The
state view is timed (the thesis's table: faithful under its rules, the full key under v1); under
v1 the feature view, v1's default, is timed as well.

Plain-Python baselines, each on one core in the same process as the compiled run:

- two transcriptions (thesis rules only) of the thesis's step function and Q-learner, a dict
  keyed by ``(tuple(grid), agent_pos)`` with its rates and post-step update: "listing" in its
  listings' own idioms (NumPy grid and rows, ``np.argmax``; ``listing_steps_per_s``), and
  "lists" with plain lists instead (``lists_steps_per_s``), several times faster;
- the reference: ``agents.qtable_reference``, the generic loop on the Gymnasium environment
  that the compiled learner is checked against (``reference_steps_per_s``).
"""

from __future__ import annotations

import argparse
import json
import random
import resource
import subprocess
import sys
import time
from operator import add

import numpy as np

THESIS_EPISODES = 1_000_500
_MOVES = ((-1, 0), (1, 0), (0, -1), (0, 1))


class ThesisZone:
    """The thesis's environment: a flat list grid (0 empty, 1 obstacle, 2 survivor, 3 charger).

    ``step`` follows its step function: moves clamp at the border, the agent walks onto
    obstacles (-3), a survivor pays max(5 - distance, 1) = 4 and leaves the grid, a charger adds
    3 battery instead of taking 1, and the reward loses ``max_battery - battery``. Episodes end
    when every survivor is out, the battery is flat, or after ``max_steps`` steps.
    """

    def __init__(self, rng, size=4, n_obstacles=5, n_survivors=4, n_chargers=2,
                 max_battery=20, max_steps=100):
        self.rng, self.size, self.max_battery, self.max_steps = rng, size, max_battery, max_steps
        self.counts = (n_obstacles, n_survivors, n_chargers)

    def reset(self):
        n = self.size * self.size
        cells = self.rng.sample(range(n), sum(self.counts) + 1)
        self.grid = [0] * n
        k = 0
        for code, count in zip((1, 2, 3), self.counts, strict=True):
            for _ in range(count):
                self.grid[cells[k]] = code
                k += 1
        self.agent_pos = divmod(cells[k], self.size)
        self.survivors = self.counts[1]
        self.battery, self.steps = self.max_battery, 0
        return self.grid

    def step(self, action):
        dr, dc = _MOVES[action]
        last = self.size - 1
        r = max(min(self.agent_pos[0] + dr, last), 0)
        c = max(min(self.agent_pos[1] + dc, last), 0)
        cell = r * self.size + c
        consumption, reward, done = 1, -2, False
        if self.grid[cell] == 1:
            reward = -3
        elif self.grid[cell] == 2:
            distance = ((r - self.agent_pos[0]) ** 2 + (c - self.agent_pos[1]) ** 2) ** 0.5
            reward = max(5 - int(distance), 1)
            self.grid[cell] = 0
            self.survivors -= 1
            done = self.survivors == 0
        elif self.grid[cell] == 3:
            consumption = -3
        self.battery -= consumption
        if self.battery <= 0:
            done = True
        reward -= self.max_battery - self.battery
        self.agent_pos = (r, c)
        self.steps += 1
        return self.grid, reward, done, self.steps >= self.max_steps


class ListingZone(ThesisZone):
    """``ThesisZone`` in the listing's own idioms: a NumPy grid, ``tuple(map(add, ...))`` moves,
    ``np.linalg.norm`` for the rescue distance, a dict of survivor positions; its reset (not
    printed in the thesis) draws the cells with ``rng.choice``."""

    def reset(self):
        n = self.size * self.size
        cells = self.rng.choice(n, sum(self.counts) + 1, replace=False)
        self.grid = np.zeros((self.size, self.size), dtype=int)
        k = 0
        self.survivors = {}
        for code, count in zip((1, 2, 3), self.counts, strict=True):
            for _ in range(count):
                pos = divmod(int(cells[k]), self.size)
                self.grid[pos] = code
                if code == 2:
                    self.survivors[pos] = True
                k += 1
        self.agent_pos = divmod(int(cells[k]), self.size)
        self.battery, self.steps = self.max_battery, 0
        return self.grid

    def step(self, action):
        old_pos = self.agent_pos
        new_pos = tuple(map(add, self.agent_pos, _MOVES[action]))
        new_pos = (max(min(new_pos[0], self.size - 1), 0), max(min(new_pos[1], self.size - 1), 0))
        consumption, reward, done = 1, -2, False
        if self.grid[new_pos] == 1:
            reward = -3
        elif self.grid[new_pos] == 2:
            distance = np.linalg.norm(np.array(new_pos) - np.array(old_pos))
            reward = max(5 - int(distance), 1)
            self.grid[new_pos] = 0
            if new_pos in self.survivors:
                del self.survivors[new_pos]
            done = len(self.survivors) == 0
        elif self.grid[new_pos] == 3:
            consumption = -3
        self.battery -= consumption
        if self.battery <= 0:
            done = True
        reward -= self.max_battery - self.battery
        self.agent_pos = new_pos
        self.steps += 1
        return self.grid, reward, done, self.steps >= self.max_steps


def listing_steps_per_s(n_steps: int, seed: int = 0) -> tuple[float, int]:
    """The thesis's learner as its listings write it (``_state_key``, ``_get_q`` inserting
    ``np.zeros`` rows, ``np.argmax``, ``np.random`` draws) on ``ListingZone``; returns
    ``(steps per second, per CPU second, distinct states)``."""
    rng = np.random.default_rng(seed)
    env = ListingZone(rng)
    alpha, gamma, epsilon = 0.1, 0.99, 0.1
    q: dict = {}

    def get_q(state, agent_pos):
        key = (tuple(state.flatten()), agent_pos)
        if key not in q:
            q[key] = np.zeros(4)
        return q[key]

    steps = 0
    t0, c0 = time.perf_counter(), time.process_time()
    while steps < n_steps:
        state = env.reset()
        while True:
            if rng.random() < epsilon:
                action = int(rng.integers(4))
            else:
                action = int(np.argmax(get_q(state, env.agent_pos)))
            state, reward, done, truncated = env.step(action)
            steps += 1
            row = get_q(state, env.agent_pos)
            target = reward if done else reward + gamma * np.max(row)
            row[action] += alpha * (target - row[action])
            if done or truncated:
                break
    return steps / (time.perf_counter() - t0), steps / (time.process_time() - c0), len(q)


def transcription_steps_per_s(n_steps: int, seed: int = 0) -> tuple[float, int]:
    """Run the thesis's Q-learner on ``ThesisZone`` for at least ``n_steps`` steps (whole
    episodes); returns ``(steps per second, per CPU second, distinct states)``."""
    rng = random.Random(seed)
    env = ThesisZone(rng)
    alpha, gamma, epsilon = 0.1, 0.99, 0.1
    q: dict = {}
    steps = 0
    t0, c0 = time.perf_counter(), time.process_time()
    while steps < n_steps:
        state = env.reset()
        while True:
            if rng.random() < epsilon:
                action = rng.randrange(4)
            else:
                row = q.get((tuple(state), env.agent_pos))
                if row is None:
                    row = q[(tuple(state), env.agent_pos)] = [0.0, 0.0, 0.0, 0.0]
                action = row.index(max(row))
            state, reward, done, truncated = env.step(action)
            steps += 1
            # The listing's update: the post-step grid and position for both rows.
            key = (tuple(state), env.agent_pos)
            row = q.get(key)
            if row is None:
                row = q[key] = [0.0, 0.0, 0.0, 0.0]
            target = reward if done else reward + gamma * max(row)
            row[action] += alpha * (target - row[action])
            if done or truncated:
                break
    return steps / (time.perf_counter() - t0), steps / (time.process_time() - c0), len(q)


def _measure(rules: str, episodes: int, reference_episodes: int, transcription_steps: int,
             feature_episodes: int, seed: int) -> dict:
    from agents.qtable import QTableAgent
    from agents.qtable_reference import train_reference
    from dzenv.config import EnvConfig

    cfg = EnvConfig(rules=rules)
    # The state view: the thesis's table (faithful under its rules), the one timed here.
    for view in ("state", "features"):  # compile / load the numba cache off the clock
        QTableAgent(cfg, seed=seed, view=view).learn(10)
    base_rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    agent = QTableAgent(cfg, seed=seed, view="state")
    t0, c0 = time.perf_counter(), time.process_time()
    curve = agent.learn(episodes)
    seconds, cpu_seconds = time.perf_counter() - t0, time.process_time() - c0
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    steps = int(curve["steps"].sum())
    out = {"rules": rules, "faithful": agent.faithful, "episodes": episodes, "steps": steps,
           "seconds": seconds, "steps_per_s": steps / seconds,
           "cpu_steps_per_s": steps / cpu_seconds, "episodes_per_s":
           episodes / seconds, "distinct_states": agent.n_states,
           "peak_rss_mib": peak / 1024, "process_rss_before_mib": base_rss / 1024,
           "mean_rescued_last_10k": float(curve["rescued"].tail(10_000).mean())}
    if feature_episodes and rules == "v1":
        feat = QTableAgent(cfg, seed=seed, view="features")
        t0 = time.perf_counter()
        fcurve = feat.learn(feature_episodes)
        fsec = time.perf_counter() - t0
        out["feature_episodes"] = feature_episodes
        out["feature_steps_per_s"] = int(fcurve["steps"].sum()) / fsec
        out["feature_seconds"] = fsec
        out["feature_rows"] = feat.n_states
    if transcription_steps and rules == "thesis":
        out["transcription_steps"] = transcription_steps
        for name, fn in (("listing", listing_steps_per_s), ("lists", transcription_steps_per_s)):
            rate, cpu_rate, n_states = fn(transcription_steps, seed)
            out[f"{name}_steps_per_s"] = rate
            out[f"{name}_cpu_steps_per_s"] = cpu_rate
            out[f"{name}_states"] = n_states
            out[f"speedup_{name}"] = out["steps_per_s"] / rate
            out[f"cpu_speedup_{name}"] = out["cpu_steps_per_s"] / cpu_rate
    if reference_episodes:
        t0 = time.perf_counter()
        _, ref = train_reference(cfg, reference_episodes, seed=seed, faithful=agent.faithful)
        ref_seconds = time.perf_counter() - t0
        out["reference_episodes"] = reference_episodes
        out["reference_steps_per_s"] = int(ref["steps"].sum()) / ref_seconds
        out["speedup"] = out["steps_per_s"] / out["reference_steps_per_s"]
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--episodes", type=int, default=THESIS_EPISODES)
    ap.add_argument("--rules", choices=["v1", "thesis", "both"], default="both")
    ap.add_argument("--reference-episodes", type=int, default=20_000,
                    help="episodes for the plain-Python reference (0 skips it)")
    ap.add_argument("--transcription-steps", type=int, default=2_000_000,
                    help="steps for the plain-Python transcription, thesis rules (0 skips it)")
    ap.add_argument("--feature-episodes", type=int, default=THESIS_EPISODES,
                    help="episodes for the feature-keyed table, v1 (0 skips it)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", action="store_true", help="print one JSON record per rule set")
    ap.add_argument("--_child", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.episodes < 1 or min(args.reference_episodes, args.transcription_steps,
                                args.feature_episodes) < 0:
        print("train_speed: --episodes must be >= 1, --reference-episodes, "
              "--transcription-steps and --feature-episodes >= 0", file=sys.stderr)
        return 2
    if args._child:
        print(json.dumps(_measure(args.rules, args.episodes, args.reference_episodes,
                                  args.transcription_steps, args.feature_episodes, args.seed)))
        return 0
    for rules in (["v1", "thesis"] if args.rules == "both" else [args.rules]):
        cmd = [sys.executable, "-m", "benchmarks.scripts.train_speed", "--_child", "--rules", rules,
               "--episodes", str(args.episodes), "--reference-episodes",
               str(args.reference_episodes), "--transcription-steps",
               str(args.transcription_steps), "--feature-episodes",
               str(args.feature_episodes), "--seed", str(args.seed)]
        rec = json.loads(subprocess.run(cmd, check=True, capture_output=True,
                                        text=True).stdout.strip().splitlines()[-1])
        if args.json:
            print(json.dumps(rec))
            continue
        print(f"rules={rec['rules']} faithful={rec['faithful']}: {rec['episodes']:,} episodes, "
              f"{rec['steps']:,} steps in {rec['seconds']:.2f} s = "
              f"{rec['steps_per_s'] / 1e6:.2f} M steps/s ({rec['cpu_steps_per_s'] / 1e6:.2f} M "
              f"per CPU second), {rec['episodes_per_s']:,.0f} "
              f"episodes/s; {rec['distinct_states']:,} states; peak RSS "
              f"{rec['peak_rss_mib']:,.0f} MiB (process before training "
              f"{rec['process_rss_before_mib']:,.0f} MiB)")
        if "feature_steps_per_s" in rec:
            print(f"  feature view (the v1 default), {rec['feature_episodes']:,} episodes: "
                  f"{rec['feature_seconds']:.2f} s = {rec['feature_steps_per_s'] / 1e6:.2f} M "
                  f"steps/s; {rec['feature_rows']:,} rows")
        if "listing_steps_per_s" in rec:
            for name, what in (("listing", "the thesis's listings transcribed (NumPy idioms)"),
                               ("lists", "the same in plain lists and a dict")):
                print(f"  {what}, {rec['transcription_steps']:,} steps: "
                      f"{rec[f'{name}_steps_per_s']:,.0f} steps/s "
                      f"({rec[f'{name}_cpu_steps_per_s']:,.0f} per CPU second); "
                      f"compiled/{name} = {rec[f'speedup_{name}']:,.0f}x "
                      f"({rec[f'cpu_speedup_{name}']:,.0f}x in CPU time)")
        if "reference_steps_per_s" in rec:
            print(f"  reference (generic loop on the Gymnasium env, "
                  f"{rec['reference_episodes']:,} episodes): "
                  f"{rec['reference_steps_per_s']:,.0f} steps/s; compiled/reference = "
                  f"{rec['speedup']:,.0f}x")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
