"""Figure and measurement scripts (``python -m benchmarks.scripts.NAME``), apart from the
harness library in ``benchmarks/`` (as RL Baselines3 Zoo keeps its ``scripts/``). Each prints
its figures and, where it says so, writes the tables under ``results/benchmarks/``."""
