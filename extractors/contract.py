"""The extractor contract, checkable (``check_extractor``), as ``agents.check_agent`` is for
agents. An extractor (a subclass of ``extractors.Extractor``, under ``@declared``) sets
``name``, declares its parameters as keyword-only fields with a ``constraints`` table (the
constructor stores them and nothing else), and ``fit(experience)`` returns ``self`` with
``rules_``: a ``RuleSet`` for the experience's grid whose ``predict`` gives an action in 0..3,
or ``NO_RULE`` (-1), per state; the same experience gives the same rules; the rules survive
``rules.json`` unchanged."""

from __future__ import annotations

import numpy as np

from extractors.base import Experience, Extractor, extractor_class
from extractors.formats import from_json, to_json
from extractors.ruleset import NO_RULE, RuleSet


class ExtractorContractError(AssertionError):
    """An extractor that breaks its contract; the message names the check."""


def _fail(check: str, message: str) -> None:
    raise ExtractorContractError(f"{check}: {message}")


def check_extractor(extractor: str | type[Extractor], experience: Experience, **params) -> None:
    """Raise ``ExtractorContractError`` at the first broken promise of the module docstring."""
    cls = extractor_class(extractor) if isinstance(extractor, str) else extractor
    if not (isinstance(cls, type) and issubclass(cls, Extractor)):
        _fail("class", f"{cls!r} is not a subclass of extractors.Extractor")
    if not isinstance(getattr(cls, "name", None), str) or not cls.name:
        _fail("name", f"{cls.__name__}.name must be a non-empty string")
    est = cls(**params)
    got = est.get_params()
    if cls(**got).get_params() != got:
        _fail("get_params", "cls(**extractor.get_params()) has other parameters")
    if any(k.endswith("_") and not k.startswith("_") for k in vars(est)):
        _fail("constructor", "the constructor set fitted state (attributes ending in _)")
    if est.fit(experience) is not est:
        _fail("fit", "must return the extractor itself")
    rules = getattr(est, "rules_", None)
    if not isinstance(rules, RuleSet):
        _fail("fit", f"rules_ must be a RuleSet, got {type(rules).__name__}")
    cfg = experience.env_config
    if (rules.n_rows, rules.n_cols) != (cfg.n_rows, cfg.n_cols):
        _fail("rules_", f"a {rules.n_rows}x{rules.n_cols} rule set for a "
                        f"{cfg.n_rows}x{cfg.n_cols} world")
    states = experience.states
    actions = np.asarray(rules.predict(states))
    if actions.shape != (len(states),) or not ((actions >= NO_RULE) & (actions < 4)).all():
        _fail("rules_.predict", f"expected {len(states)} actions in -1..3")
    again = cls(**params).fit(experience).rules_
    if to_json(again) != to_json(rules):
        _fail("determinism", "two fits on the same experience gave other rules")
    back = from_json(to_json(rules))
    if not np.array_equal(np.asarray(back.predict(states)), actions):
        _fail("rules.json", "the rules read back from JSON decide otherwise")
