"""Shared helpers for the harness tests: a real entry-point plugin with stand-in extractors.

The plugin is installed the way a third party would install one (a module plus a
``*.dist-info/entry_points.txt`` on the path), so it reaches subprocesses, spawned workers
and Ray workers through ``PYTHONPATH`` without monkeypatching the registry.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

PLUGIN_MODULE = '''
import time

import numpy as np

from dzenv.plumbing.params import Real, declared
from extractors.base import Extractor
from extractors.ruleset import Rule, RuleSet


@declared
class LookupExtractor(Extractor):
    """One exact-state rule per action: the agent's greedy choice, state by state."""

    name = "lookup"
    constraints = {"delay": Real(0.0)}
    delay: float = 0.0

    def fit(self, experience):
        time.sleep(self.delay)
        keys, actions = experience.keys, np.asarray(experience.actions)
        rules = [Rule(action=a, states=keys[actions == a], support=int((actions == a).sum()))
                 for a in range(4) if (actions == a).any()]
        cfg = experience.env_config
        self.rules_ = RuleSet(rules, cfg.n_rows, cfg.n_cols, cfg.max_battery,
                              meta={"extractor": self.name})
        return self


class FailingExtractor(Extractor):
    name = "failing"

    def fit(self, experience):
        raise RuntimeError("deliberate failure from the test plugin")
'''

ENTRY_POINTS = """[dzrules.extractors]
lookup = dzfake_plugin:LookupExtractor
failing = dzfake_plugin:FailingExtractor
"""


def install_plugin(folder: Path) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "dzfake_plugin.py").write_text(PLUGIN_MODULE)
    info = folder / "dzfake_plugin-0.1.dist-info"
    info.mkdir(exist_ok=True)
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: dzfake-plugin\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text(ENTRY_POINTS)
    return folder


def plugin_env(folder: Path) -> dict:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(p for p in (str(folder), env.get("PYTHONPATH")) if p)
    return env


def run_cli(args: list[str], folder: Path, cwd: Path | None = None, timeout: float = 120):
    return subprocess.run([sys.executable, "-m", "benchmarks.run", *args],
                          env=plugin_env(folder), cwd=cwd or Path(__file__).parent.parent,
                          capture_output=True, text=True, timeout=timeout)


MAJORITY = '''

class MajorityExtractor(Extractor):
    """A single unconditional rule (an empty conjunction): the agent's most common action."""

    name = "majority"

    def fit(self, experience):
        action = int(np.bincount(np.asarray(experience.actions), minlength=4).argmax())
        cfg = experience.env_config
        self.rules_ = RuleSet([Rule(action=action, predicates=())], cfg.n_rows, cfg.n_cols,
                              cfg.max_battery, meta={"extractor": self.name})
        return self
'''
PLUGIN_MODULE += MAJORITY
ENTRY_POINTS += "majority = dzfake_plugin:MajorityExtractor\n"


def timing_free(record):
    """A record without its wall-clock timings (``*_seconds``), at any depth."""
    if isinstance(record, dict):
        return {k: timing_free(v) for k, v in record.items() if not k.endswith("_seconds")}
    if isinstance(record, list):
        return [timing_free(v) for v in record]
    return record
