"""The plugin registry: classes found by name through entry points, with one error each for an
unknown name and for a plugin that fails to load."""

from __future__ import annotations

import difflib
from importlib import metadata


class UnknownPluginError(ValueError):
    """No plugin of that name is installed."""


class PluginLoadError(RuntimeError):
    """A plugin is installed but fails to import, or is not the kind of class it should be."""


def _entry_points(group: str) -> dict[str, metadata.EntryPoint]:
    return {ep.name: ep for ep in metadata.entry_points(group=group)}


def plugin_names(group: str) -> list[str]:
    """Every name registered under the entry-point ``group``, sorted."""
    return sorted(_entry_points(group))


def plugin_targets(group: str) -> dict[str, str]:
    """Name -> ``module:Class`` of every plugin registered under ``group`` (nothing loaded)."""
    return {name: ep.value for name, ep in sorted(_entry_points(group).items())}


def load_plugin(group: str, name: str, kind: str, base: type,
                unknown: type[UnknownPluginError] = UnknownPluginError) -> type:
    """The class registered as ``name`` in ``group``, checked to subclass ``base``. ``kind``
    names it in messages ("agent", "extractor"); ``unknown`` is the error for a missing name."""
    eps = _entry_points(group)
    if name not in eps:
        close = difflib.get_close_matches(str(name), sorted(eps), n=1)
        hint = f"; did you mean {close[0]!r}?" if close else ""
        raise unknown(f"unknown {kind} {name!r}; allowed: "
                      f"{', '.join(sorted(eps)) or 'none installed'}{hint}")
    try:
        cls = eps[name].load()
    except Exception as exc:  # a plugin may fail in any way; name it and say why
        raise PluginLoadError(f"{kind} plugin {name!r} ({eps[name].value}) failed to load: "
                              f"{type(exc).__name__}: {exc}") from exc
    if not (isinstance(cls, type) and issubclass(cls, base)):
        raise PluginLoadError(f"{kind} plugin {name!r} ({eps[name].value}) is not a subclass "
                              f"of {base.__module__}.{base.__qualname__}")
    return cls
