"""The agent contract, checkable: ``check_agent`` runs an agent class through every promise the
harness relies on, in the spirit of scikit-learn's ``check_estimator``. Plugin authors run it
on their agent; the tests run it on every built-in one.

An agent (a subclass of ``agents.Agent``, under ``@declared``):

- sets ``name`` and ``budget_unit`` ("episodes" or "steps") and declares its parameters as
  keyword-only fields with a ``constraints`` table; the constructor stores them and nothing
  else, so ``cls(env_config, seed=seed, **agent.get_params())`` builds the same agent;
- ``learn(budget, progress=False)`` trains and returns the learning curve, a DataFrame with
  ``CURVE_COLUMNS``, one row per episode; the same seed gives the same curve;
- ``action_values(states)`` returns ``float64[N, 4]`` for a ``StateBatch`` of N states, and
  ``predict(states)`` ``int64[N]`` in 0..3 (by default the argmax); ``sample_actions(states,
  rng)`` the exploring policy. A ``StateBatch`` holds grids, positions, batteries and steps;
  its views ``states.symbolic(max_battery)``, ``states.flat(max_battery)`` and
  ``states.keys(n)`` (and ``SB3Agent.observations`` for the egocentric window) are what a
  model reads;
- ``save_state(folder)`` writes what ``learn`` set and ``load_state(folder)`` reads it back,
  in safe formats: ``agent.save(folder)`` then ``agents.load_agent(folder)`` gives an agent
  that acts exactly as the saved one (a study's rerun loads its agents this way).
"""

from __future__ import annotations

import json
import tempfile
from pathlib import Path

import numpy as np

from agents.base import CURVE_COLUMNS, Agent, AgentFileError, agent_class, load_agent
from dzenv.batch import StateBatch
from dzenv.config import EnvConfig

# A small world where any agent learns a little in seconds.
CHECK_WORLD = EnvConfig(size=3, n_obstacles=1, n_survivors=2, n_chargers=1, max_battery=8,
                        max_steps=30)


class AgentContractError(AssertionError):
    """An agent that breaks its contract; the message names the check and what was seen."""


def _states(env_config: EnvConfig, n_episodes: int = 8) -> StateBatch:
    import dzenv
    from dzenv.rollout import rollout

    rng = np.random.default_rng(0)
    return rollout(lambda: dzenv.make(env_config), list(range(n_episodes)),
                   lambda s: rng.integers(0, 4, len(s)), max_episode_steps=20).states


def _fail(check: str, message: str) -> None:
    raise AgentContractError(f"{check}: {message}")


def check_agent(agent: str | type[Agent], env_config: EnvConfig = CHECK_WORLD,
                budget: int | None = None, **params) -> None:
    """Raise ``AgentContractError`` at the first broken promise of the module docstring.
    ``agent`` is a registered name or a class; ``budget`` defaults to 20 episodes or 2,000
    steps; ``params`` are passed to the constructor."""
    cls = agent_class(agent) if isinstance(agent, str) else agent
    if not (isinstance(cls, type) and issubclass(cls, Agent)):
        _fail("class", f"{cls!r} is not a subclass of agents.Agent")
    if not isinstance(getattr(cls, "name", None), str) or not cls.name:
        _fail("name", f"{cls.__name__}.name must be a non-empty string")
    if cls.budget_unit not in ("episodes", "steps"):
        _fail("budget_unit", f"must be 'episodes' or 'steps', got {cls.budget_unit!r}")
    budget = budget or (20 if cls.budget_unit == "episodes" else 2_000)

    a = cls(env_config, seed=0, **params)
    got = a.get_params()
    if cls(env_config, seed=0, **got).get_params() != got:
        _fail("get_params", "cls(env_config, seed=seed, **agent.get_params()) has other params")
    if a.set_params(**got) is not a:
        _fail("set_params", "must return the agent itself")
    learnt_before = {k for k in vars(a) if k.endswith("_") and not k.startswith("_")}

    curve = a.learn(budget)
    missing = [c for c in CURVE_COLUMNS if c not in getattr(curve, "columns", [])]
    if missing:
        _fail("learn", f"the curve lacks columns {missing}; it must have {list(CURVE_COLUMNS)}")

    states = _states(env_config)
    n = len(states)
    q = np.asarray(a.action_values(states))
    if q.shape != (n, 4) or not np.issubdtype(q.dtype, np.floating) or not np.isfinite(q).all():
        _fail("action_values", f"expected finite float[{n}, 4], got {q.dtype}{list(q.shape)}")
    actions = np.asarray(a.predict(states))
    if actions.shape != (n,) or actions.dtype != np.int64 or not (
            (actions >= 0) & (actions < 4)).all():
        _fail("predict", f"expected int64[{n}] in 0..3, got {actions.dtype}{list(actions.shape)}")
    if cls.predict_is_argmax and not cls.stochastic_values and \
            not np.array_equal(actions, np.argmax(q, axis=1)):
        _fail("predict", "differs from the argmax of action_values; override predict (which "
                         "sets predict_is_argmax False) or make them agree")
    explored = np.asarray(a.sample_actions(states, np.random.default_rng(0)))
    if explored.shape != (n,) or not ((explored >= 0) & (explored < 4)).all():
        _fail("sample_actions", f"expected {n} actions in 0..3")
    empty = np.asarray(a.predict(states[:0]))
    if len(empty) != 0:
        _fail("predict", "a batch of no states must give no actions")

    twin = cls(env_config, seed=0, **params)
    twin_curve = twin.learn(budget)
    if not curve.reset_index(drop=True).equals(twin_curve.reset_index(drop=True)) or \
            not np.array_equal(twin.action_values(states), q):
        _fail("determinism", "two agents with the same seed and budget learnt differently")

    with tempfile.TemporaryDirectory() as tmp:
        a.save(Path(tmp) / "agent")
        back = load_agent(Path(tmp) / "agent", cls)
        if type(back) is not cls or back.get_params() != a.get_params():
            _fail("save/load", "load_agent gave another class or other parameters")
        if not np.array_equal(np.asarray(back.action_values(states)), q) or (
                not cls.stochastic_values
                and not np.array_equal(np.asarray(back.predict(states)), actions)):
            learnt = sorted({k for k in vars(a) if k.endswith("_") and not k.startswith("_")}
                            - learnt_before)
            _fail("save/load", "the loaded agent acts otherwise than the saved one: override "
                               f"save_state and load_state to keep what learn set ({learnt})")
        meta = Path(tmp) / "agent" / "agent.json"
        doc = json.loads(meta.read_text())
        meta.write_text(json.dumps({**doc, "format": "something-else"}))
        try:
            load_agent(Path(tmp) / "agent", cls)
        except AgentFileError:
            pass
        else:
            _fail("load", "a foreign agent.json was loaded instead of refused")
