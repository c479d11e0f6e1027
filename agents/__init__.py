"""RL agents behind one registry: ``make_agent(name, env_config, seed, **params)``."""

from agents.base import (
    AGENTS,
    Agent,
    AgentFileError,
    UnknownAgentError,
    agent_class,
    load_agent,
    make_agent,
    register_agent,
)

_BUILTINS = ("agents.random_agent", "agents.qtable", "agents.oracle", "agents.sb3")


def _load_builtins() -> None:
    import importlib

    for module in _BUILTINS:
        try:
            importlib.import_module(module)
        except ModuleNotFoundError as exc:
            if exc.name != module:  # a real missing dependency, not a module still to be written
                raise


def available_agents() -> list[str]:
    _load_builtins()
    return sorted(AGENTS)


__all__ = ["AGENTS", "Agent", "AgentFileError", "UnknownAgentError", "agent_class",
           "available_agents", "load_agent", "make_agent", "register_agent"]
