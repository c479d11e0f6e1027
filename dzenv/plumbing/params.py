"""Declared parameters: one mechanism for agents, extractors and the environment's checks.

Modelled on scikit-learn's estimators (explicit keyword parameters, ``get_params`` /
``set_params``, a repr of what differs from the defaults, ``check_is_fitted``) and its
``_parameter_constraints`` tables. A class declares its parameters as keyword-only dataclass
fields and what each may hold in ``constraints``; one function, ``check_params``, tests them::

    @declared
    class MyExtractor(Extractor):
        name = "mine"
        constraints = {"depth": Int(1), "criterion": OneOf("gini", "entropy")}
        depth: int = 3
        criterion: str = "gini"

The constructor runs ``_validate`` (the table, then any cross-parameter checks a class adds),
so a bad value fails when the object is built, before anything trains. Fields that are not
keyword-only (an agent's ``env_config`` and ``seed``) are context, not parameters.

The single helpers for scalar checks (``check_int``, ``check_number``, ``check_choice``) live
here too, so every one-line error about a bad value reads the same.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from functools import partial
from typing import Any, ClassVar

import numpy as np

#: The decorator for a class with declared parameters: keyword-only fields, identity equality
#: (estimators are not values), and ``Declared.__repr__`` instead of the dataclass's.
declared = partial(dataclass, kw_only=True, eq=False, repr=False)


class NotFittedError(ValueError, AttributeError):
    """An estimator used before ``fit``/``learn`` gave it the state it needs."""


def check_int(name: str, value, low: int | None = None, high: int | None = None,
              none_ok: bool = False) -> None:
    """A ValueError unless ``value`` is an integer (not a bool) in ``[low, high]``, or None
    where ``none_ok``."""
    if value is None and none_ok:
        return
    bad = isinstance(value, bool) or not isinstance(value, (int, np.integer))
    if not bad:
        bad = (low is not None and value < low) or (high is not None and value > high)
    if bad:
        if low is not None and high is not None:
            span = f"in {low}..{high}"
        elif low is not None:
            span = f">= {low}"
        elif high is not None:
            span = f"<= {high}"
        else:
            span = ""
        what = " ".join(w for w in ("integer", span, "or null" if none_ok else "") if w)
        raise ValueError(f"{name} must be an {what}, got {value!r}")


def check_number(name: str, value, low: float = -math.inf, high: float = math.inf,
                 open_low: bool = False, none_ok: bool = False) -> None:
    """A ValueError unless ``value`` is a finite-or-bounded number in ``[low, high]``
    (``(low, high]`` when ``open_low``), or None where ``none_ok``."""
    if value is None and none_ok:
        return
    bad = isinstance(value, bool) or not isinstance(value, (int, float, np.number))
    if not bad:
        bad = math.isnan(value) or not (low < value <= high if open_low else low <= value <= high)
    if bad:
        span = f"{'(' if open_low else '['}{low}, {high}]"
        extra = " or null" if none_ok else ""
        raise ValueError(f"{name} must be a number in {span}{extra}, got {value!r}")


def check_choice(name: str, value, allowed) -> None:
    """A ValueError unless ``value`` is one of ``allowed`` (True never passes for 1)."""
    scalar = value is None or isinstance(value, (str, int, float, np.number, np.bool_))
    ok = scalar and any(value is a if isinstance(a, bool) or isinstance(value, bool) else
                        value == a for a in allowed)
    if not ok:
        shown = ", ".join(str(a).lower() if isinstance(a, bool) else str(a) for a in allowed)
        raise ValueError(f"{name} must be one of {shown}; got {value!r}")


# --- constraints: what one parameter may hold ----------------------------------------------
@dataclass(frozen=True)
class Int:
    low: int | None = None
    high: int | None = None
    none_ok: bool = False

    def check(self, name, value):
        check_int(name, value, self.low, self.high, self.none_ok)


@dataclass(frozen=True)
class Real:
    low: float = -math.inf
    high: float = math.inf
    open_low: bool = False
    none_ok: bool = False

    def check(self, name, value):
        check_number(name, value, self.low, self.high, self.open_low, self.none_ok)


class OneOf:
    def __init__(self, *values):
        self.values = values

    def check(self, name, value):
        check_choice(name, value, self.values)

    def __repr__(self):
        return f"OneOf{self.values!r}"


@dataclass(frozen=True)
class IntList:
    """A non-empty list or tuple of integers >= ``low`` (layer sizes)."""

    low: int = 1

    def check(self, name, value):
        if not (isinstance(value, (list, tuple)) and value and all(
                isinstance(v, (int, np.integer)) and not isinstance(v, bool) and v >= self.low
                for v in value)):
            raise ValueError(f"{name} must be a non-empty list of integers >= {self.low}, "
                             f"got {value!r}")


@dataclass(frozen=True)
class Names:
    """A non-empty list or tuple of distinct names out of ``allowed`` (or None)."""

    allowed: tuple[str, ...]
    none_ok: bool = True

    def check(self, name, value):
        if value is None and self.none_ok:
            return
        ok = isinstance(value, (list, tuple)) and len(value) > 0 and \
            all(isinstance(v, str) and v in self.allowed for v in value) and \
            len(set(value)) == len(value)
        if not ok:
            extra = " (or null)" if self.none_ok else ""
            raise ValueError(f"{name} must be a list of distinct names out of "
                             f"{', '.join(self.allowed)}{extra}, got {value!r}")


@dataclass(frozen=True)
class AutoOr:
    """``"auto"`` (or another of ``words``) or what ``inner`` allows."""

    inner: Any
    words: tuple[str, ...] = ("auto",)

    def check(self, name, value):
        if isinstance(value, str) and value in self.words:
            return
        try:
            self.inner.check(name, value)
        except ValueError as exc:
            said = ", ".join(repr(w) for w in self.words)
            raise ValueError(str(exc).replace(f"{name} must be", f"{name} must be {said} or",
                                              1)) from None


def parameter_fields(cls) -> list[dataclasses.Field]:
    """The declared parameters of ``cls``: its keyword-only dataclass fields."""
    return [f for f in dataclasses.fields(cls) if f.init and f.kw_only]


def check_params(obj) -> None:
    """Test every declared parameter of ``obj`` against its class's ``constraints``; a
    ``TypeError`` if the class left a parameter without one (the table must be whole)."""
    table = type(obj).constraints
    for f in parameter_fields(type(obj)):
        if f.name not in table:
            raise TypeError(f"{type(obj).__name__} declares no constraint for parameter "
                            f"{f.name!r}")
        table[f.name].check(f.name, getattr(obj, f.name))


def check_is_fitted(obj, attributes: str | tuple[str, ...] | None = None) -> None:
    """A ``NotFittedError`` unless ``obj`` holds the fitted state (``attributes``, or any
    attribute ending in ``_``), as scikit-learn's function of the same name."""
    names = (attributes,) if isinstance(attributes, str) else attributes
    if names is None:
        fitted = any(k.endswith("_") and not k.startswith("__") for k in vars(obj))
    else:
        fitted = all(hasattr(obj, n) for n in names)
    if not fitted:
        who = getattr(obj, "name", type(obj).__name__)
        what = ", ".join(names) if names else "its fitted state"
        raise NotFittedError(f"{who!r} is not fitted: {what} missing (call fit or learn first; "
                             "a fit must set it)")


class Declared:
    """Base of every class with declared parameters (use with ``@declared``)."""

    constraints: ClassVar[dict[str, Any]] = {}

    def __post_init__(self):
        self._validate()

    def _validate(self) -> None:
        """The constraint table; subclasses add checks across parameters (call super first)."""
        check_params(self)

    @classmethod
    def param_names(cls) -> list[str]:
        return [f.name for f in parameter_fields(cls)]

    @classmethod
    def param_defaults(cls) -> dict:
        """Every parameter and its default (for ``--help`` and the harness's type checks)."""
        out = {}
        for f in parameter_fields(cls):
            out[f.name] = f.default_factory() if f.default_factory is not dataclasses.MISSING \
                else f.default
        return out

    @classmethod
    def check_names(cls, params: dict, kind: str = "") -> None:
        """A ValueError naming the first unknown parameter and the allowed ones."""
        unknown = sorted(set(params) - set(cls.param_names()))
        if unknown:
            allowed = ", ".join(sorted(cls.param_names())) or "none"
            who = f"{kind} {getattr(cls, 'name', cls.__name__)!r}".strip()
            raise ValueError(f"{who} has no parameter {unknown[0]!r}; allowed: {allowed}")

    def get_params(self) -> dict:
        return {name: getattr(self, name) for name in self.param_names()}

    def set_params(self, **params):
        """Set parameters by name and check them all again; returns ``self``."""
        self.check_names(params)
        old = self.get_params()
        for key, value in params.items():
            setattr(self, key, value)
        try:
            self._validate()
        except (ValueError, TypeError):
            for key, value in old.items():
                setattr(self, key, value)
            self._validate()  # derived settings back to the old parameters'
            raise
        return self

    def __repr__(self) -> str:
        defaults = self.param_defaults()
        changed = [f"{k}={v!r}" for k, v in self.get_params().items()
                   if not _same(v, defaults.get(k, dataclasses.MISSING))]
        return f"{type(self).__name__}({', '.join(changed)})"


def _same(a, b) -> bool:
    try:
        return bool(a == b) and type(a) is type(b)
    except Exception:  # arrays and the like: show them
        return False
