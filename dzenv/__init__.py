"""DisasterZone: a search-and-rescue grid world for interpretable RL.

``import dzenv`` registers ``DisasterZone-v0`` (the thesis's world) and the ladder's named
worlds (``dzenv.worlds``) with Gymnasium.
"""

# First, before numba compiles anything: its cache folder, keyed on the source.
from dzenv.plumbing import jit_cache  # noqa: F401, I001

from gymnasium.envs.registration import register, registry

from dzenv.config import EnvConfig
from dzenv.env import DisasterZoneEnv, DZState
from dzenv.features import FEATURE_NAMES, FEATURES
from dzenv.layout import format_grid, parse_map
from dzenv.world import ACTION_NAMES
from dzenv.worlds import WORLDS, registered_ids, world
from dzenv.wrappers import (
    EgocentricObservation,
    FlatObservation,
    StateKeyObservation,
    SymbolicObservation,
)

ENV_ID = "DisasterZone-v0"

if ENV_ID not in registry:
    # No TimeLimit wrapper: the environment truncates at ``max_steps`` itself.
    register(id=ENV_ID, entry_point="dzenv.env:DisasterZoneEnv")
for _id, _cfg in registered_ids().items():
    if _id not in registry and _id != ENV_ID:
        register(id=_id, entry_point="dzenv.env:DisasterZoneEnv", kwargs=_cfg.kwargs())


def make(config: EnvConfig | None = None, view: str | None = None, **kwargs):
    """``gymnasium.make`` for a config, wrapped in a view: None, "flat", "symbolic", "key" or
    "egocentric" (``EgocentricObservation`` with its defaults).

    Keyword arguments that are ``EnvConfig`` fields build the config (or override fields of
    ``config``); the rest (``render_mode``, ``disable_env_checker``, ...) go to ``gymnasium.make``.
    """
    import dataclasses

    import gymnasium

    views = {None: None, "flat": FlatObservation, "symbolic": SymbolicObservation,
             "key": StateKeyObservation, "egocentric": EgocentricObservation}
    if view not in views:
        raise ValueError(f"view must be one of None, 'flat', 'symbolic', 'key', 'egocentric'; "
                         f"got {view!r}")
    fields = {f.name for f in dataclasses.fields(EnvConfig) if f.init}
    overrides = {k: kwargs.pop(k) for k in list(kwargs) if k in fields}
    if config is None:
        cfg = EnvConfig(**overrides)
    else:
        cfg = config.replace(**overrides) if overrides else config
    env = gymnasium.make(ENV_ID, **cfg.kwargs(), **kwargs)
    return env if views[view] is None else views[view](env)


__all__ = [
    "ACTION_NAMES", "DZState", "DisasterZoneEnv", "EgocentricObservation", "EnvConfig", "ENV_ID",
    "FEATURES",
    "FEATURE_NAMES", "FlatObservation", "StateKeyObservation", "SymbolicObservation",
    "WORLDS", "format_grid", "make", "parse_map", "world",
]
