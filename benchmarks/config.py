"""Presets (``presets.toml``), ``--set SECTION.KEY=VALUE`` overrides, and their validation.

Everything a study runs with is resolved here, before any work starts, so that a typo fails in
the first second with one line naming the allowed keys instead of an hour into a sweep.
"""

from __future__ import annotations

import copy
import dataclasses
import difflib
import hashlib
import json
import re
import tomllib
from dataclasses import dataclass, field
from decimal import Decimal
from pathlib import Path

PRESETS_PATH = Path(__file__).with_name("presets.toml")
SECTIONS = ("env", "budget", "agents", "extractors", "experience", "validator")


class HarnessError(ValueError):
    """Bad input to the harness: the CLI prints it as one line and exits with status 2."""


def did_you_mean(word: str, choices) -> str:
    """``"; did you mean 'size'?"`` when ``word`` is a near miss of one of ``choices``, else
    ``""``: the tail of a one-line error about an unknown name."""
    close = difflib.get_close_matches(str(word), [str(c) for c in choices], n=1)
    return f"; did you mean {close[0]!r}?" if close else ""


@dataclass
class StudyConfig:
    """One study's fully resolved settings (JSON-ready)."""

    preset: str
    env: dict
    agents: dict = field(default_factory=dict)       # name -> {"budget": int, "params": {}}
    extractors: dict = field(default_factory=dict)   # name -> params
    experience: dict = field(default_factory=dict)
    validator: dict = field(default_factory=dict)

    def as_dict(self) -> dict:
        return dataclasses.asdict(self)


# --- presets ---------------------------------------------------------------------------------
def load_presets(path: Path = PRESETS_PATH) -> dict[str, dict]:
    try:
        with open(path, "rb") as fh:
            presets = tomllib.load(fh, parse_float=parse_float)
    except tomllib.TOMLDecodeError as exc:
        raise HarnessError(f"{path}: not valid TOML ({exc})") from exc
    for name, preset in presets.items():
        unknown = sorted(set(preset) - set(SECTIONS) - {"description", "base"})
        if unknown:
            raise HarnessError(f"{path}: preset {name!r} has unknown section {unknown[0]!r}; "
                               f"allowed: {', '.join(SECTIONS)}, description, base")
    return {name: _with_base(presets, name, path, ()) for name in presets}


def _with_base(presets: dict, name: str, path: Path, seen: tuple) -> dict:
    """A preset with ``base = "OTHER"`` is OTHER's tables overlaid, key by key, with its own
    (a variant states only what differs)."""
    preset = presets[name]
    base = preset.get("base")
    if base is None:
        return preset
    if base not in presets:
        raise HarnessError(f"{path}: preset {name!r} has unknown base {base!r}; allowed: "
                           f"{', '.join(p for p in presets if p != name)}")
    if base in seen or base == name:
        raise HarnessError(f"{path}: preset {name!r}: its bases form a cycle "
                           f"({' -> '.join((*seen, name, base))})")
    merged = _overlay(_with_base(presets, base, path, (*seen, name)),
                      {k: v for k, v in preset.items() if k != "base"})
    return merged


def _overlay(under: dict, over: dict) -> dict:
    out = copy.deepcopy(under)
    for key, value in over.items():
        out[key] = _overlay(out[key], value) if isinstance(value, dict) and isinstance(
            out.get(key), dict) else copy.deepcopy(value)
    return out


def get_preset(name: str, path: Path = PRESETS_PATH) -> dict:
    presets = load_presets(path)
    if name not in presets:
        raise HarnessError(f"unknown preset {name!r}; allowed: {', '.join(presets)}"
                           f"{did_you_mean(name, presets)}")
    return copy.deepcopy(presets[name])


# --- --set parsing ---------------------------------------------------------------------------
_INT = re.compile(r"[+-]?\d[\d_]*")
_EXPONENT = re.compile(r"[+-]?\d[\d_]*(\.[\d_]*)?[eE][+-]?\d+")
_WORDS = {"true": True, "false": False, "null": None, "none": None}
# Beyond a float's range ``1e400`` is inf as a float; built as an int it would only cost time.
_MAX_EXPONENT = 308


def parse_float(text: str):
    """A float literal, except that one written with an exponent whose value is a whole
    number (``1e6``, ``2.5e3``) is that int: budgets and counts are written so, and an
    integer parameter refuses floats. ``1.5`` and ``3.0`` stay floats. The same rule for
    ``--set`` values and presets (``tomllib``'s ``parse_float``)."""
    if _EXPONENT.fullmatch(text.strip()):
        exact = Decimal(text.strip().replace("_", ""))
        if exact.adjusted() <= _MAX_EXPONENT and exact == exact.to_integral_value():
            return int(exact)
    return float(text)


def parse_value(text: str):
    """A JSON-ish literal: int (``1_000`` and ``1e6`` too), float, true/false, null/none, a
    JSON list or quoted string; anything else is the string itself. Never ``eval``."""
    stripped = text.strip()
    if stripped.lower() in _WORDS:
        return _WORDS[stripped.lower()]
    if _INT.fullmatch(stripped):
        return int(stripped.replace("_", ""))
    if _EXPONENT.fullmatch(stripped):  # 1_000e3: Python's spelling, which JSON refuses
        return parse_float(stripped)
    try:
        value = json.loads(stripped, parse_float=parse_float)
    except json.JSONDecodeError:
        return text
    return value


def parse_override(item: str) -> tuple[tuple[str, ...], object]:
    key, sep, raw = item.partition("=")
    path = tuple(key.strip().split("."))
    if not sep or not all(path):
        raise HarnessError(f"--set {item!r}: expected SECTION.KEY=VALUE, e.g. "
                           "agents.qtable.alpha=0.2 or env.rules=thesis")
    if path[0] not in SECTIONS:
        raise HarnessError(f"--set {key!r}: unknown section {path[0]!r}; allowed: "
                           f"{', '.join(SECTIONS)}{did_you_mean(path[0], SECTIONS)}")
    depth = 3 if path[0] in ("agents", "extractors") else 2
    if len(path) != depth:
        example = {"agents": "agents.qtable.alpha", "extractors": "extractors.kmeans.k"}
        raise HarnessError(f"--set {key!r}: expected {example.get(path[0], path[0] + '.KEY')}")
    return path, parse_value(raw)


def apply_overrides(preset: dict, items: list[str]) -> dict:
    for item in items:
        path, value = parse_override(item)
        node = preset
        for part in path[:-1]:
            node = node.setdefault(part, {})
        node[path[-1]] = value
    return preset


# --- validation ------------------------------------------------------------------------------
def check_value(where: str, value, default):
    """``value`` converted to ``default``'s type, or a HarnessError naming both types."""
    ok = True
    if default is None or value is None:
        ok = value is None or default is None
    elif isinstance(default, bool):
        ok = isinstance(value, bool)
    elif isinstance(default, int):
        ok = isinstance(value, int) and not isinstance(value, bool)
    elif isinstance(default, float):
        ok = isinstance(value, (int, float)) and not isinstance(value, bool)
        value = float(value) if ok else value
    elif isinstance(default, str):
        # String parameters are often modes next to booleans ("auto" | true | false) or to a
        # list ("auto" | a list of names); the class's constraints have the last word.
        ok = isinstance(value, (str, bool, list))
    elif isinstance(default, dict):
        ok = isinstance(value, dict)
    elif isinstance(default, (list, tuple)):
        ok = isinstance(value, (list, tuple))
        value = type(default)(value) if ok else value
    if not ok:
        raise HarnessError(f"{where}: expected {type(default).__name__} like {default!r}, "
                           f"got {type(value).__name__} {value!r}")
    return value


def check_section(where: str, params: dict, defaults: dict, also: tuple[str, ...] = ()) -> dict:
    """``params`` checked against ``defaults``; ``also`` names keys taken out before (an
    agent's budget), for the list of allowed keys only."""
    out = {}
    for key, value in params.items():
        if key not in defaults:
            names = sorted({*defaults, *also})
            raise HarnessError(f"{where}: unknown key {key!r}; allowed: "
                               f"{', '.join(names) or 'none'}{did_you_mean(key, names)}")
        out[key] = check_value(f"{where}.{key}", value, defaults[key])
    return out


def env_defaults() -> dict:
    from dzenv.config import EnvConfig

    return {f.name: f.default for f in dataclasses.fields(EnvConfig) if f.init}


def resolve(preset_name: str, overrides: list[str], agent_names: list[str],
            extractor_names: list[str], presets_path: Path = PRESETS_PATH) -> StudyConfig:
    """The preset with ``--set`` overrides applied, checked against the classes it names."""
    from agents import agent_class
    from dzenv.config import EnvConfig
    from extractors import extractor_class
    from extractors.experience import ExperienceSettings
    from extractors.validator import RuleValidator

    raw = get_preset(preset_name, presets_path)
    if any(parse_override(item)[0] == ("env", "world") for item in overrides):
        # --set env.world=NAME plays that world, not the preset's with some of its keys.
        raw["env"] = {}
    raw = apply_overrides(raw, overrides)
    env = check_section("env", _no_limit(_named_world(raw.get("env", {}))), env_defaults())
    try:
        EnvConfig(**env)
    except ValueError as exc:
        raise HarnessError(f"env: {exc}") from exc
    budgets = check_section("budget", raw.get("budget", {}), {"episodes": 1, "steps": 1})

    agents = {}
    agent_sections = raw.get("agents", {})
    for name in sorted(set(agent_names) | _overridden(overrides, "agents")):
        cls = agent_class(name)
        section = dict(agent_sections.get(name, {}))
        budget = section.pop("budget", budgets.get(cls.budget_unit))
        if budget is None:
            raise HarnessError(f"preset {preset_name!r} sets no budget for agent {name!r}; "
                               f"use --set agents.{name}.budget=N ({cls.budget_unit})")
        budget = check_value(f"agents.{name}.budget", budget, 1)
        if budget < 1:
            raise HarnessError(f"agents.{name}.budget must be positive, got {budget}")
        params = check_section(f"agents.{name}", section, cls.param_defaults(),
                               also=("budget",))
        check_agent(name, cls, env, params)
        if name in agent_names:
            agents[name] = {"budget": budget, "budget_unit": cls.budget_unit, "params": params}

    extractors = {}
    extractor_sections = raw.get("extractors", {})
    for name in sorted(set(extractor_names) | _overridden(overrides, "extractors")):
        cls = extractor_class(name)
        params = check_section(f"extractors.{name}", extractor_sections.get(name, {}),
                              cls.param_defaults())
        _construct(f"extractors.{name}", lambda: cls(**params))  # noqa: B023 (called now)
        if name in extractor_names:
            extractors[name] = params

    # Checked as the agents and extractors are: the declared classes' own constraints.
    experience = check_section("experience", raw.get("experience", {}),
                               ExperienceSettings.param_defaults())
    _construct("experience", lambda: ExperienceSettings(**experience))
    validator = check_section("validator", raw.get("validator", {}),
                              RuleValidator.param_defaults())
    _construct("validator", lambda: RuleValidator(EnvConfig(**env), **validator))
    check_memory(EnvConfig(**env), experience, validator)
    return StudyConfig(preset=preset_name, env=env, agents=agents, extractors=extractors,
                       experience=experience, validator=validator)


# --- dry checks: construct what the study will build, before anything trains ----------------
_BIG_INT = re.compile(r"\d{16,}")


def readable(message: str) -> str:
    """A message with any huge integer written as ``~3.0e617``: a state count of a 32x32 grid
    has hundreds of digits and would drown the line it explains."""
    return _BIG_INT.sub(lambda m: f"~{m.group()[0]}.{m.group()[1]}e{len(m.group()) - 1}",
                        message)


def _construct(where: str, build):
    """``build()``, with any ValueError or TypeError turned into a one-line HarnessError."""
    try:
        return build()
    except (ValueError, TypeError, OverflowError) as exc:
        text = readable(str(exc)).splitlines()[0] if str(exc) else type(exc).__name__
        raise HarnessError(f"{where}: {text[:300]}") from exc


def check_agent(name: str, cls, env: dict, params: dict) -> None:
    """Build the agent as a cell would (constructors store and check parameters, never
    train), so a bad value fails now rather than after hours of training."""
    from dzenv.config import EnvConfig

    _construct(f"agents.{name}", lambda: cls(EnvConfig(**env), seed=0, **params))


# Rolled-out states a cell may hold at once (experience and held-out states), in bytes: each
# state is its grid (one byte per cell) and five int64s, and experience keeps next states too.
MAX_STATE_BYTES = 4 * 2**30


def check_memory(cfg, experience: dict, validator: dict) -> None:
    """Refuse, before anything runs, settings whose rollouts could not fit in memory: a
    32x32 grid with a million-step limit would need hundreds of GB of states."""
    from dzenv.rollout import episode_cap
    from extractors.experience import ExperienceSettings
    from extractors.validator import RuleValidator

    per_state = cfg.n_rows * cfg.n_cols + 5 * 8
    for section, params, cls, copies in (("experience", experience, ExperienceSettings, 2),
                                         ("validator", validator, RuleValidator, 1)):
        full = {**cls.param_defaults(), **params}
        episodes = int(full.get("n_heldout_episodes", full.get("n_episodes", 0)) or 0)
        cap = episode_cap(cfg, full.get("max_episode_steps"))
        need = episodes * cap * per_state * copies
        if need > MAX_STATE_BYTES:
            raise HarnessError(
                f"{section}: {episodes:,} episodes of up to {cap:,} steps on a "
                f"{cfg.n_rows}x{cfg.n_cols} grid may hold {need / 2**30:,.1f} GiB of states "
                f"(limit {MAX_STATE_BYTES / 2**30:.0f} GiB); lower {section}.n_*episodes, "
                f"env.max_steps or {section}.max_episode_steps")


def _named_world(env: dict) -> dict:
    """``env.world = NAME`` expands to that world's settings (``dzenv.worlds``), under the
    section's other keys: a preset names its world once and never copies its numbers."""
    if "world" not in env:
        return env
    from dzenv.worlds import WORLDS

    rest = dict(env)
    name = rest.pop("world")
    if not isinstance(name, str) or name not in WORLDS:
        raise HarnessError(f"env.world: unknown world {name!r}; allowed: {', '.join(WORLDS)}"
                           f"{did_you_mean(name, WORLDS)}")
    return {**WORLDS[name].kwargs(), **rest}


def preset_env(name: str) -> dict:
    """A preset's environment settings, its named world expanded: ``EnvConfig(**)``-ready."""
    return _no_limit(_named_world(get_preset(name).get("env", {})))


def _no_limit(env: dict) -> dict:
    """TOML has no null: ``max_steps = "none"`` in a preset means no step limit (None)."""
    steps = env.get("max_steps")
    if isinstance(steps, str):
        if steps.strip().lower() not in ("none", "null"):
            raise HarnessError(f"env.max_steps: expected a positive integer or \"none\" (no "
                               f"step limit), got {steps!r}")
        env = {**env, "max_steps": None}
    return env


def _overridden(overrides: list[str], section: str) -> set[str]:
    # A --set for an agent outside the study is still checked, so its typo is not lost silently.
    return {path[1] for path, _ in map(parse_override, overrides) if path[0] == section}


def digest(obj) -> str:
    """A short stable hash of JSON-ready settings, to tell whether a finished cell still
    matches the study that asks for it."""
    text = json.dumps(obj, sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def flatten(obj, prefix: str = "") -> dict:
    if not isinstance(obj, dict):
        return {prefix: obj}
    out = {}
    for key, value in obj.items():
        out.update(flatten(value, f"{prefix}.{key}" if prefix else str(key)))
    return out
