"""Where work units run: in this process, in a local process pool, or as Ray tasks.

Each executor takes the work units of ``benchmarks.plan.plan_units`` and yields
``(unit, result)`` as units finish, in any order; a worker that dies yields a failure record
for its own cells instead of stopping the study.
"""

from __future__ import annotations

import multiprocessing
import multiprocessing.connection
import os
import socket
import sys
import threading
from collections.abc import Iterable, Iterator
from dataclasses import replace
from pathlib import Path

from benchmarks.config import HarnessError
from benchmarks.folder import pack
from benchmarks.plan import WorkUnit
from benchmarks.worker import UnitResult, commit_packed, run_unit, unit_failure

RAY_INSTALL_HINT = "pip install -e '.[ray]' (or pip install 'ray[default]>=2.9')"
RAY_TIMEOUT = 30.0  # seconds to reach a Ray cluster before giving up (--ray-timeout)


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


def _child(unit: WorkUnit, out: str, conn, parent: int) -> None:
    """One unit in its own process; the result goes back through ``conn``."""
    import signal

    # Ctrl-C reaches the whole process group; the driver ends its children itself.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    init_local_worker(parent)
    try:
        result = run_unit(unit, out)
    except Exception as exc:  # outside any cell (e.g. the disk): the unit fails
        result = unit_failure(unit, Path(out), f"{type(exc).__name__}: {exc}")
    conn.send(result)
    conn.close()


class LocalExecutor:
    """``jobs == 1`` runs units here, in order (training progress bars work); more runs
    each unit in a fresh ``spawn`` process of its own (safe next to numba and torch state),
    ``jobs`` at a time. A process that dies (a crash, the OOM killer, ``kill -9``) fails
    only its own unit's cells; the others go on. Each worker's training bar has its own
    line (``TQDM_POSITION``)."""

    def __init__(self, jobs: int = 1):
        if jobs < 1:
            raise HarnessError(f"--jobs must be at least 1, got {jobs}")
        self.jobs = jobs

    def run(self, units: Iterable[WorkUnit],
            out: Path) -> Iterator[tuple[WorkUnit, UnitResult]]:
        units = list(units)
        if self.jobs == 1 or len(units) <= 1:
            for unit in units:
                yield unit, run_unit(unit, str(out))
            return
        ctx = multiprocessing.get_context("spawn")
        queue, running, free = list(units), {}, list(range(min(self.jobs, len(units))))
        try:
            while queue or running:
                while queue and free:
                    unit, slot = queue.pop(0), free.pop(0)
                    recv, send = ctx.Pipe(duplex=False)
                    proc = ctx.Process(target=_child, args=(unit, str(out), send, os.getpid()),
                                       name=f"dzrules-{unit.agent}-seed{unit.seed}")
                    old = os.environ.get("TQDM_POSITION")
                    os.environ["TQDM_POSITION"] = str(slot + 1)  # the child's copy only
                    try:
                        proc.start()
                    finally:
                        _restore("TQDM_POSITION", old)
                    send.close()  # so that the child's exit reads as EOF here
                    running[recv] = (proc, unit, slot)
                for recv in multiprocessing.connection.wait(list(running)):
                    proc, unit, slot = running.pop(recv)
                    try:
                        result = recv.recv()
                    except (EOFError, OSError):
                        result = None
                    recv.close()
                    proc.join()
                    if result is None:
                        result = unit_failure(
                            unit, out, f"WorkerDied: the worker process {proc.pid} of "
                            f"{unit.agent} seed {unit.seed} ended with exit code "
                            f"{proc.exitcode} before finishing")
                    free.append(slot)
                    yield unit, result
        finally:
            for proc, _unit, _slot in running.values():  # interrupted: end what still runs
                proc.terminate()
            for proc, _unit, _slot in running.values():
                proc.join(timeout=10)


def _restore(name: str, value: str | None) -> None:
    if value is None:
        os.environ.pop(name, None)
    else:
        os.environ[name] = value


def _ray_task(unit: WorkUnit) -> UnitResult:
    init_worker()
    return run_unit(unit, None)


class RayExecutor:
    """Each (agent, seed) unit is one Ray task of one CPU. Workers need no shared disk: the
    driver ships a trained agent in, and writes the finished folders that come back."""

    def __init__(self, address: str | None = None, quiet: bool = False,
                 timeout: float = RAY_TIMEOUT):
        try:
            import ray
        except ImportError as exc:
            raise HarnessError(f"--executor ray needs Ray, which is not installed: "
                               f"{RAY_INSTALL_HINT}") from exc
        if not timeout > 0:
            raise HarnessError(f"--ray-timeout must be a positive number of seconds, "
                               f"got {timeout}")
        self.ray, self.address, self.quiet, self.timeout = ray, address, quiet, timeout
        self._where = f"the Ray cluster at {address!r}"
        self._hint = (f"(waited up to {timeout:g} s; start one with `ray start --head`, "
                      "check --ray-address, or raise --ray-timeout)")
        self.probe()

    def probe(self) -> None:
        """An explicit ``host:port`` must accept a connection within ``timeout``: checked
        with the rest of the input, before the study folder is touched."""
        address = _host_port(self.address)
        if not address:
            return
        try:
            with socket.create_connection(address, timeout=self.timeout) as sock:
                sock.settimeout(self.timeout)
                # Ray's GCS and Ray Client speak gRPC: an HTTP/2 server answers the client
                # preface with a SETTINGS frame (type 4). Anything else is not Ray, and
                # ray.init would wait on it for many minutes.
                sock.sendall(_H2_PREFACE)
                head = _read(sock, 9)
        except OSError as exc:
            raise HarnessError(f"cannot reach {self._where}: {exc.strerror or exc} "
                               f"{self._hint}") from exc
        if len(head) < 9 or head[3] != 4:
            raise HarnessError(f"{self._where} does not answer as a Ray cluster (no gRPC "
                               f"reply) {self._hint}")

    def connect(self) -> None:
        """``ray.init``, failing within ``timeout`` seconds with one line (Ray itself retries
        an unreachable address for many minutes)."""
        where, hint = self._where, self._hint
        # Ray blocks in C++ on an address that accepts but never completes its handshake,
        # where no Python exception can reach it: a watchdog ends the process instead (one
        # line, exit 2; nothing has run yet). Starting a local Ray (no address) may take
        # longer on a loaded machine and gets no deadline.
        watchdog = None
        if self.address:
            def give_up():
                print(f"error: {where} did not answer {hint}", file=sys.stderr, flush=True)
                os._exit(2)

            watchdog = threading.Timer(self.timeout, give_up)
            watchdog.daemon = True
            watchdog.start()
        try:
            self.ray.init(address=self.address, log_to_driver=not self.quiet)
        except (ConnectionError, ValueError, RuntimeError) as exc:
            text = str(exc).strip().splitlines()[0][:200] if str(exc).strip() else ""
            raise HarnessError(f"cannot reach {where}: {text} {hint}") from exc
        finally:
            if watchdog is not None:
                watchdog.cancel()

    def run(self, units: Iterable[WorkUnit],
            out: Path) -> Iterator[tuple[WorkUnit, UnitResult]]:
        ray = self.ray
        owns = not ray.is_initialized()
        if owns:
            self.connect()
        try:
            task = ray.remote(num_cpus=1)(_ray_task)
            pending = {task.remote(self._with_agent(unit, out)): unit for unit in units}
            while pending:
                done, _ = ray.wait(list(pending), num_returns=1)
                for ref in done:
                    unit = pending.pop(ref)
                    try:
                        result = commit_packed(unit, ray.get(ref), out)
                    except Exception as exc:  # RayTaskError, a lost worker or node
                        result = unit_failure(unit, out, f"{type(exc).__name__}: {exc}")
                    yield unit, result
        finally:
            if owns:
                ray.shutdown()

    @staticmethod
    def _with_agent(unit: WorkUnit, out: Path) -> WorkUnit:
        if (out / unit.agent_dir / "training.json").is_file():
            return replace(unit, agent_files=pack(out, [unit.agent_dir]))
        return unit


_H2_PREFACE = b"PRI * HTTP/2.0\r\n\r\nSM\r\n\r\n" + bytes([0, 0, 0, 4, 0, 0, 0, 0, 0])


def _read(sock: socket.socket, n: int) -> bytes:
    data = b""
    while len(data) < n:
        chunk = sock.recv(n - len(data))
        if not chunk:
            break
        data += chunk
    return data


def _host_port(address: str | None) -> tuple[str, int] | None:
    """``(host, port)`` of an explicit address (``host:port`` or ``ray://host:port``);
    None for ``auto``, none, or anything else Ray resolves itself."""
    if not address or address == "auto":
        return None
    host, sep, port = address.removeprefix("ray://").rpartition(":")
    if not sep or not port.isdigit() or not host:
        return None
    return host.strip("[]"), int(port)


def make_executor(name: str, jobs: int = 1, ray_address: str | None = None,
                  quiet: bool = False, ray_timeout: float = RAY_TIMEOUT):
    if name == "local":
        return LocalExecutor(jobs)
    if name == "ray":
        return RayExecutor(ray_address, quiet=quiet, timeout=ray_timeout)
    raise HarnessError(f"unknown executor {name!r}; allowed: local, ray")
