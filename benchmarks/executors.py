"""Where groups of cells run: in this process, in a local process pool, or as Ray tasks.

Each executor takes the group specs of ``benchmarks.study.group_specs`` and yields
``(spec, result)`` as groups finish, in any order; a worker that dies yields a failure record
for its cells instead of stopping the study.
"""

from __future__ import annotations

import multiprocessing
import os
from collections.abc import Iterable, Iterator
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

from benchmarks.config import HarnessError
from benchmarks.study import agent_relpath, commit_packed, pack, run_group, worker_failure

RAY_INSTALL_HINT = "pip install -e '.[ray]' (or pip install 'ray[default]>=2.9')"


def _exit_with_parent(parent: int) -> None:
    """A pool worker outlives a driver killed by a signal (even kill -9) and would go on
    training and committing cells into a study folder no driver holds; end it instead."""
    import threading
    import time

    def watch():
        while os.getppid() == parent:
            time.sleep(1.0)
        os._exit(1)

    threading.Thread(target=watch, daemon=True, name="exit-with-parent").start()


def init_local_worker(parent: int) -> None:
    _exit_with_parent(parent)
    init_worker()


def init_worker() -> None:
    # Several trainings at once: one intra-op thread each, or they fight over the cores.
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    try:
        import torch
    except ImportError:
        return
    torch.set_num_threads(1)


class LocalExecutor:
    """``jobs == 1`` runs groups here, in order (training progress bars work);
    more runs them in fresh ``spawn`` processes, safe next to numba and torch state."""

    def __init__(self, jobs: int = 1):
        if jobs < 1:
            raise HarnessError(f"--jobs must be at least 1, got {jobs}")
        self.jobs = jobs

    def run(self, specs: Iterable[dict], out: Path) -> Iterator[tuple[dict, dict]]:
        specs = list(specs)
        if self.jobs == 1 or len(specs) <= 1:
            for spec in specs:
                yield spec, run_group(spec, str(out))
            return
        pool = ProcessPoolExecutor(max_workers=min(self.jobs, len(specs)),
                                   mp_context=multiprocessing.get_context("spawn"),
                                   initializer=init_local_worker, initargs=(os.getpid(),))
        try:
            futures = {pool.submit(run_group, spec, str(out)): spec for spec in specs}
            for future in as_completed(futures):
                spec = futures[future]
                try:
                    result = future.result()
                except Exception as exc:  # BrokenProcessPool: a worker crashed or was killed
                    result = worker_failure(spec, out, f"{type(exc).__name__}: {exc}")
                yield spec, result
        finally:
            pool.shutdown(wait=True, cancel_futures=True)


def _ray_task(spec: dict) -> dict:
    init_worker()
    return run_group(spec, None)


class RayExecutor:
    """Each (agent, seed) group is one Ray task of one CPU. Workers need no shared disk: the
    driver ships a trained agent in, and writes the finished folders that come back."""

    def __init__(self, address: str | None = None, quiet: bool = False):
        try:
            import ray
        except ImportError as exc:
            raise HarnessError(f"--executor ray needs Ray, which is not installed: "
                               f"{RAY_INSTALL_HINT}") from exc
        self.ray, self.address, self.quiet = ray, address, quiet

    def run(self, specs: Iterable[dict], out: Path) -> Iterator[tuple[dict, dict]]:
        ray = self.ray
        owns = not ray.is_initialized()
        if owns:
            try:
                ray.init(address=self.address, log_to_driver=not self.quiet)
            except (ConnectionError, ValueError, RuntimeError) as exc:
                raise HarnessError(f"cannot reach the Ray cluster at {self.address!r}: "
                                   f"{exc}") from exc
        try:
            task = ray.remote(num_cpus=1)(_ray_task)
            pending = {task.remote(self._with_agent(spec, out)): spec for spec in specs}
            while pending:
                done, _ = ray.wait(list(pending), num_returns=1)
                for ref in done:
                    spec = pending.pop(ref)
                    try:
                        result = ray.get(ref)
                        commit_packed(result, out)
                    except Exception as exc:  # RayTaskError, a lost worker or node
                        result = worker_failure(spec, out, f"{type(exc).__name__}: {exc}")
                    yield spec, result
        finally:
            if owns:
                ray.shutdown()

    @staticmethod
    def _with_agent(spec: dict, out: Path) -> dict:
        rel = agent_relpath(spec["preset"], spec["agent"], spec["seed"])
        if (out / rel / "training.json").is_file():
            return {**spec, "agent_files": pack(out, [rel])}
        return spec


def make_executor(name: str, jobs: int = 1, ray_address: str | None = None,
                  quiet: bool = False):
    if name == "local":
        return LocalExecutor(jobs)
    if name == "ray":
        return RayExecutor(ray_address, quiet=quiet)
    raise HarnessError(f"unknown executor {name!r}; allowed: local, ray")
