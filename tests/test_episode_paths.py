"""One episode, every player: the Gymnasium env, the vector env in both autoreset modes and the
compiled learners' loops play identical trajectories from the same seeds, for scripted action
sequences and for a learnt policy's, under both rule sets and with slip (``dzenv.episode`` is
the one implementation they share; this checks that none of them bends it, and that each draws
its randomness in the same order). The deadlines world checks that the survivors every
player loses, and when, are the same too, and that a table keyed on deadline-aware concepts
codes the same states inside its loop and from the env's observations."""

import numpy as np
import pytest

from agents.base import make_agent
from dzenv.batch import StateBatch
from dzenv.config import EnvConfig
from dzenv.env import DisasterZoneEnv
from dzenv.episode import EP_BATTERY, EP_COL, EP_LEFT, EP_LOST, EP_ROW, EP_STEPS, make_trace
from dzenv.vector import DisasterZoneVectorEnv
from dzenv.wrappers import egocentric_states

N_SEEDS = 1000
CONFIG = EnvConfig(max_steps=60)  # thesis sizes; a limit that binds, so truncation is played


def reference(cfg, seed, choose, stream=None):
    """Play ``seed`` through ``DisasterZoneEnv``: per step (action, reward, terminated,
    truncated, hit, rescued, row, col, battery, steps, survivors left, state after). With
    ``stream`` the env draws layout and slip from that generator (a learner's, shared with its
    exploration) instead of its own."""
    env = DisasterZoneEnv(**cfg.kwargs())
    if stream is None:
        obs, info = env.reset(seed=seed)
    else:
        env.np_random = stream
        obs, info = env.reset()
    steps, done = [], False
    while not done:
        action = choose(env, len(steps))
        obs, reward, term, trunc, info = env.step(action)
        s = env.get_state()
        steps.append((action, reward, term, trunc, info["hit_obstacle"], info["rescued"],
                      *info["agent_pos"], info["battery"], info["steps"],
                      info["survivors_left"], info["survivors_lost"], s))
        done = term or trunc
    return steps


def scripted(seed):
    actions = np.random.default_rng(10**6 + seed).integers(0, 4, 10_000)
    return lambda env, t: int(actions[t])


def greedy(agent):
    def choose(env, t):
        s = env.get_state()
        batch = StateBatch(s.grid[None], [s.agent_pos[0]], [s.agent_pos[1]], [s.battery],
                           [s.steps], None if s.countdown is None else s.countdown[None])
        return int(agent.predict(batch)[0])
    return choose


WORLDS = {"v1": CONFIG, "thesis": CONFIG.replace(rules="thesis"),
          "v1-slip": CONFIG.replace(slip=0.2),
          "v1-deadlines": CONFIG.replace(deadline_min=2, deadline_max=25)}
# The deadlines world's table keys on concepts that read the deadlines.
KEYS = {"v1-deadlines": {"key_features": ["urgent_path", "affordable_path", "charger_path",
                                          "bump"]}}


@pytest.fixture(scope="module", params=list(WORLDS))
def rules_and_agent(request):
    cfg = WORLDS[request.param]
    agent = make_agent("qtable", cfg, seed=0, **KEYS.get(request.param, {}))
    agent.learn(3000)
    return cfg, agent


@pytest.fixture(scope="module", params=["scripted", "learnt"])
def trajectories(request, rules_and_agent):
    cfg, agent = rules_and_agent
    choose = scripted if request.param == "scripted" else lambda seed: greedy(agent)
    return cfg, [reference(cfg, s, choose(s)) for s in range(N_SEEDS)]


@pytest.mark.parametrize("mode", ["next-step", "same-step"])
def test_vector_env_plays_the_reference_trajectories(trajectories, mode):
    cfg, ref = trajectories
    venv = DisasterZoneVectorEnv(cfg, N_SEEDS, time_scalar=True, time_levels=2,
                                 autoreset_mode=mode)
    venv.reset(seed=list(range(N_SEEDS)))
    for t in range(max(len(r) for r in ref)):
        live = np.array([t < len(r) for r in ref])
        rows = [r[t] if t < len(r) else r[-1] for r in ref]
        obs, rew, term, trunc, infos = venv.step(np.array([row[0] for row in rows]))
        want = np.array([row[1:6] for row in rows], dtype=float)
        got = np.column_stack([rew, term, trunc, venv._hit, venv._rescued])
        np.testing.assert_array_equal(got[live], want[live], err_msg=f"step {t}")
        counters = venv.after_buf[:, [EP_ROW, EP_COL, EP_BATTERY, EP_STEPS, EP_LEFT, EP_LOST]]
        np.testing.assert_array_equal(counters[live], np.array([row[6:12] for row in rows])[live])
        states = [row[12] for row in rows]
        batch = StateBatch(np.array([s.grid for s in states]), [s.agent_pos[0] for s in states],
                           [s.agent_pos[1] for s in states], [s.battery for s in states],
                           [s.steps for s in states],
                           np.array([s.countdown for s in states]) if cfg.deadlines else None)
        expect = egocentric_states(batch, 3, cfg.max_battery, cfg.max_steps, True, 2,
                                   cfg.deadline_max)
        seen = obs.copy()
        if mode == "same-step" and "final_obs" in infos:
            for i in np.flatnonzero(infos["_final_obs"]):
                seen[i] = infos["final_obs"][i]
        np.testing.assert_array_equal(seen[live], expect[live], err_msg=f"step {t}")


def assert_loop_plays_the_env(agent, cfg, epsilon):
    """For every seed, the first episode the compiled loop plays from ``default_rng(seed)``
    (exploring with ``epsilon``), recorded in the loop, replayed through the env on the same
    stream: the same actions, rewards, flags and states."""
    for seed in range(N_SEEDS):
        agent._rng, agent._epsilon = np.random.default_rng(seed), epsilon
        trace = make_trace(int(cfg.max_steps) + 1)
        agent.learn(1, trace=trace)
        n = int(trace.count[0])
        # One generator for layout, exploration and slip, drawn in the learner's order
        # (``agents.tabular.q_learning``'s): per step the exploration draw, then the env's.
        stream = np.random.default_rng(seed)

        def choose(env, t, a=trace.actions, stream=stream):
            if stream.random() < epsilon:
                assert int(stream.integers(0, 4)) == a[t]
            return int(a[t])

        ref = reference(cfg, seed, choose, stream)
        assert len(ref) == n, seed
        for t in range(n):
            _, reward, te, tr, hit, resc, row, col, battery, steps, left, lost, _ = ref[t]
            c = trace.counters[t]
            assert trace.rewards[t] == reward
            assert tuple(trace.flags[t]) == (te, tr, hit, resc)
            assert (c[EP_ROW], c[EP_COL], c[EP_BATTERY], c[EP_STEPS], c[EP_LEFT],
                    c[EP_LOST]) == (row, col, battery, steps, left, lost), (seed, t)


def test_tabular_learner_loop_plays_the_env_trajectory(rules_and_agent):
    """epsilon 1: the loop's actions are scripted by its own stream."""
    cfg, agent = rules_and_agent
    assert_loop_plays_the_env(make_agent("qtable", cfg, seed=0, key_features=agent.key_features),
                              cfg, epsilon=1.0)


def test_tabular_learner_loop_with_a_learnt_policy(rules_and_agent):
    """epsilon 0: a trained table chooses inside the loop (it goes on learning, which changes
    nothing here)."""
    cfg, agent = rules_and_agent
    assert_loop_plays_the_env(agent, cfg, epsilon=0.0)


def test_concept_keys_inside_the_loop_match_the_observed_states():
    """Under deadlines the compiled loop codes each state from its own counters; the agent's
    ``state_keys`` codes it from what the env shows (countdowns, steps). The rows the loop
    writes must be the keys of the states the env played."""
    cfg = WORLDS["v1-deadlines"]
    for seed in range(200):
        agent = make_agent("qtable", cfg, seed=0, **KEYS["v1-deadlines"])
        agent._rng, agent._epsilon = np.random.default_rng(seed), 1.0
        trace = make_trace(int(cfg.max_steps) + 1)
        agent.learn(1, trace=trace)
        stream = np.random.default_rng(seed)

        def choose(env, t, a=trace.actions, stream=stream):
            stream.random(), stream.integers(0, 4)
            return int(a[t])

        env = DisasterZoneEnv(**cfg.kwargs())
        env.np_random = stream
        env.reset()
        before = [env.get_state()]
        for t in range(int(trace.count[0])):
            env.step(choose(env, t))
            before.append(env.get_state())
        batch = StateBatch(np.array([s.grid for s in before]), [s.agent_pos[0] for s in before],
                           [s.agent_pos[1] for s in before], [s.battery for s in before],
                           [s.steps for s in before], np.array([s.countdown for s in before]))
        played = set(agent.state_keys(batch).tolist())
        written = set(agent.table_keys().tolist())
        assert set(agent.state_keys(batch[:-1]).tolist()) <= written <= played, seed
