"""Declared parameters (dzenv.plumbing.params): one mechanism for every agent and extractor."""

import json

import pytest

from agents import available_agents, make_agent
from agents.base import agent_class
from dzenv.config import EnvConfig
from dzenv.plumbing.params import (
    Declared,
    Int,
    NotFittedError,
    OneOf,
    Real,
    check_choice,
    check_int,
    check_is_fitted,
    check_number,
    check_params,
    declared,
)
from extractors import available_extractors, make_extractor
from extractors.base import extractor_class

BUILTIN_AGENTS = ["dqn", "nearest", "oracle", "planner", "ppo", "qtable", "random", "two-level"]
BUILTIN_EXTRACTORS = ["kmeans", "kmeans-gen", "rer", "tree", "viper"]


def test_the_scalar_checks_name_the_value_and_what_is_allowed():
    check_int("n", 3, 1, 5)
    check_int("n", None, 1, none_ok=True)
    for value, words in ((0, "n must be an integer >= 1, got 0"),
                         (True, "n must be an integer >= 1, got True"),
                         (2.0, "n must be an integer >= 1, got 2.0")):
        with pytest.raises(ValueError, match=words):
            check_int("n", value, 1)
    with pytest.raises(ValueError, match="n must be an integer in 1..5 or null, got 9"):
        check_int("n", 9, 1, 5, none_ok=True)
    with pytest.raises(ValueError, match=r"x must be a number in \(0.0, 1.0\], got 0.0"):
        check_number("x", 0.0, 0.0, 1.0, open_low=True)
    with pytest.raises(ValueError, match="must be a number"):
        check_number("x", float("nan"))
    check_choice("m", True, ("auto", True, False))
    with pytest.raises(ValueError, match="m must be one of auto, true, false; got 1"):
        check_choice("m", 1, ("auto", True, False))  # 1 == True, but 1 is not a mode
    with pytest.raises(ValueError, match="got"):
        check_choice("m", [1], ("a",))


@declared
class Toy(Declared):
    constraints = {"k": Int(1), "mode": OneOf("a", "b"), "rate": Real(0.0, 1.0)}
    k: int = 3
    mode: str = "a"
    rate: float = 0.5

    def _validate(self):
        super()._validate()
        if self.mode == "b" and self.k > 5:
            raise ValueError("mode b allows k <= 5")


def test_get_set_repr_and_rollback():
    toy = Toy(k=4)
    assert toy.get_params() == {"k": 4, "mode": "a", "rate": 0.5}
    assert repr(toy) == "Toy(k=4)" and repr(Toy()) == "Toy()"
    assert toy.set_params(mode="b", rate=0.1) is toy and repr(toy) == "Toy(k=4, mode='b', rate=0.1)"
    with pytest.raises(ValueError, match="mode b allows k <= 5"):
        toy.set_params(k=9)
    assert toy.get_params() == {"k": 4, "mode": "b", "rate": 0.1}  # unchanged after a refusal
    with pytest.raises(ValueError, match="has no parameter 'q'; allowed: k, mode, rate"):
        toy.set_params(q=1)
    with pytest.raises(ValueError, match="k must be an integer >= 1"):
        Toy(k=0)
    assert Toy.param_defaults() == {"k": 3, "mode": "a", "rate": 0.5}


def test_a_parameter_without_a_constraint_is_refused():
    @declared
    class Loose(Declared):
        constraints = {"a": Int()}
        a: int = 1
        b: int = 2

    with pytest.raises(TypeError, match="declares no constraint for parameter 'b'"):
        Loose()


def test_fitted_check():
    toy = Toy()
    with pytest.raises(NotFittedError, match="rules_ missing"):
        check_is_fitted(toy, "rules_")
    with pytest.raises(AttributeError):  # NotFittedError is an AttributeError too
        check_is_fitted(toy)
    toy.rules_ = object()
    check_is_fitted(toy, "rules_")
    check_is_fitted(toy)


@pytest.mark.parametrize("name", BUILTIN_AGENTS)
def test_every_agent_declares_checked_parameters(name, tmp_path):
    assert name in available_agents()
    cls = agent_class(name)
    agent = make_agent(name, EnvConfig(), seed=0)
    check_params(agent)  # the table covers every parameter
    params = agent.get_params()
    assert params == cls.param_defaults() and set(params) == set(cls.constraints)
    json.dumps(params)  # saved as agent.json
    assert repr(agent) == f"{cls.__name__}()"
    assert "env_config" not in params and "seed" not in params  # context, not parameters
    with pytest.raises(ValueError, match=f"agent '{name}' has no parameter 'nope'"):
        make_agent(name, EnvConfig(), nope=1)


@pytest.mark.parametrize("name", BUILTIN_EXTRACTORS)
def test_every_extractor_declares_checked_parameters(name):
    assert name in available_extractors()
    cls = extractor_class(name)
    est = make_extractor(name)
    check_params(est)
    assert est.get_params() == cls.param_defaults()
    assert set(est.get_params()) == set(cls.constraints)
    assert repr(est) == f"{cls.__name__}()"
    est.set_params(max_rules=8)
    assert est.max_rules == 8 and repr(est) == f"{cls.__name__}(max_rules=8)"
    with pytest.raises(ValueError, match="max_rules"):
        est.set_params(max_rules=0)
    assert est.max_rules == 8
    with pytest.raises(NotFittedError):
        check_is_fitted(est, "rules_")


def test_agent_set_params_rechecks_across_parameters():
    agent = make_agent("qtable", EnvConfig(), seed=0)
    assert agent.key_view == "features"
    agent.set_params(view="state")
    assert agent.key_view == "state" and agent.rates["gamma"] == 0.99  # the state view's rates
    with pytest.raises(ValueError, match="faithful=True"):
        agent.set_params(view="features", faithful=True)
    assert agent.get_params()["view"] == "state"
