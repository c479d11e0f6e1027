"""RL agents behind one registry: ``make_agent(name, env_config, seed, **params)``.

Agents are found through the entry-point group ``dzrules.agents``; the built-ins register in
this project's ``pyproject.toml`` the same way a plugin does in its own.
"""

from agents.base import (
    ENTRY_POINT_GROUP,
    Agent,
    AgentFileError,
    AgentNotInstalledError,
    UnknownAgentError,
    agent_class,
    available_agents,
    load_agent,
    make_agent,
)
from dzenv.plumbing.plugins import PluginLoadError  # one error for every failing plugin

__all__ = ["ENTRY_POINT_GROUP", "Agent", "AgentFileError", "AgentNotInstalledError",
           "PluginLoadError", "UnknownAgentError", "agent_class", "available_agents", "load_agent",
           "make_agent"]
