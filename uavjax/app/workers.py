"""Run one job per item: in this process, on a pool of worker processes, or on Ray.

Outcomes arrive as the jobs finish, in any order (`on_done`). A job whose worker died
(killed, out of memory, a lost Ray node) runs once more (`Backend.retries`), then comes
back as failed with the reason; an exception raised BY a job is its outcome's error and
is not retried: jobs are deterministic, a second run would raise it again. A job's
function must be importable by name (module level), and should write its own result
file: then a parent that is killed loses nothing its workers finished.

The pool is this module's own, not `concurrent.futures`: a worker killed there breaks the
whole pool and fails every job in flight, here only the dead worker's job is retried.
Workers are started with "spawn": the parent may hold JAX's threads, which `fork` copies
in an undefined state, and a fresh interpreter imports only what the jobs need.
"""

from __future__ import annotations

import multiprocessing
import os
import re
import signal
import traceback
from dataclasses import dataclass
from multiprocessing.connection import wait
from typing import Any, Callable

BACKENDS = ("serial", "pool", "ray")


@dataclass(frozen=True)
class Backend:
    """Where jobs run. name: serial (this process) | pool (`workers` local processes) |
    ray (`ray_address`: "auto" joins the running cluster, "host:port" that one, "" starts
    a local Ray with `workers` CPUs); workers: 0 = the CPUs this process may use;
    retries: runs more of a job whose worker died."""

    name: str = "pool"
    workers: int = 0
    ray_address: str = ""
    retries: int = 1

    def __post_init__(self):
        if self.name not in BACKENDS:
            raise ValueError(f"backend: must be one of {BACKENDS}, got {self.name!r}")
        if self.workers < 0:
            raise ValueError(f"workers: must be >= 0 (0: every CPU), got {self.workers}")
        if self.retries < 0:
            raise ValueError(f"retries: must be >= 0, got {self.retries}")

    @property
    def n_workers(self) -> int:
        return self.workers or len(os.sched_getaffinity(0))


@dataclass(frozen=True)
class Outcome:
    """One job's end. index: the item's position; value: what the job returned (None when
    it has none); error: why not (the job's exception, or how its worker died); attempts:
    how many times it ran."""

    index: int
    value: Any = None
    error: str = ""
    attempts: int = 1

    @property
    def ok(self) -> bool:
        return not self.error


def run_jobs(fn: Callable, items: list, backend: Backend, on_done: Callable[[Outcome], None] = lambda o: None,
             on_start: Callable[[int, int], None] = lambda index, pid: None) -> list[Outcome]:
    """`fn(item)` for every item on `backend`; `on_done(outcome)` as each finishes,
    `on_start(index, worker_pid)` as each starts (pool only). Returns the outcomes in
    item order."""
    run = {"serial": _serial, "pool": _pool, "ray": _ray}[backend.name]
    outcomes = {}

    def done(outcome):
        outcomes[outcome.index] = outcome
        on_done(outcome)

    run(fn, items, backend, done, on_start)
    return [outcomes[i] for i in range(len(items))]


def _call(fn, item):
    """(value, "") or (None, the job's exception in one line, with where it was raised)."""
    try:
        return fn(item), ""
    except Exception as e:  # the job's own failure is its outcome, not the runner's
        message = f"{type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''}"
        if isinstance(e, ValueError):  # bad input: its message names the field
            return None, message
        where = traceback.extract_tb(e.__traceback__)[-1]  # a bug: say where
        return None, f"{message} ({os.path.basename(where.filename)}:{where.lineno})"


def _serial(fn, items, backend, done, on_start):
    for i, item in enumerate(items):
        value, error = _call(fn, item)
        done(Outcome(i, value, error))


def _serve(conn, parent: int) -> None:
    """A pool worker: run (index, fn, item) messages until the parent closes the pipe."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # ctrl-c is the parent's to handle
    _die_with_parent(parent)
    while True:
        try:
            index, fn, item = conn.recv()
            conn.send((index, *_call(fn, item)))
        except (EOFError, OSError):  # the parent is gone
            return


def _die_with_parent(parent: int) -> None:
    """On Linux, the kernel kills this worker when its parent dies (even by kill -9), so
    that a rerun never races an orphan over the same job; elsewhere an orphan finishes
    its job and then reads EOF."""
    try:
        import ctypes

        ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGKILL)  # 1: PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass
    if os.getppid() != parent:  # it died before the signal was armed
        os._exit(1)


def _died(process) -> str:
    code = process.exitcode
    if code is not None and code < 0:
        return f"its worker was killed by {signal.Signals(-code).name}"
    return f"its worker exited with status {code}"


def _pool(fn, items, backend, done, on_start):
    ctx = multiprocessing.get_context("spawn")
    queue = list(range(len(items)))[::-1]  # popped from the end: item order
    attempts = [0] * len(items)
    workers = {}  # pipe -> [process, the index it runs or None]

    def start_worker():
        parent, child = ctx.Pipe()
        process = ctx.Process(target=_serve, args=(child, os.getpid()), daemon=True)
        process.start()
        child.close()
        workers[parent] = [process, None]

    def feed(conn):
        if queue:
            index = queue.pop()
            attempts[index] += 1
            workers[conn][1] = index
            conn.send((index, fn, items[index]))
            on_start(index, workers[conn][0].pid)

    try:
        for _ in range(min(backend.n_workers, len(items))):
            start_worker()
        for conn in list(workers):
            feed(conn)
        while any(index is not None for _, index in workers.values()):
            sentinels = {w[0].sentinel: conn for conn, w in workers.items()}
            for ready in wait([*workers, *sentinels]):
                conn = sentinels.get(ready, ready)
                if conn not in workers:
                    continue  # its pipe and its sentinel were both ready: handled
                process, index = workers[conn]
                try:  # a worker may have sent its result just before it died
                    message = conn.recv() if conn.poll() else None
                except (EOFError, OSError):
                    message = None
                if message is not None:
                    done(Outcome(message[0], message[1], message[2], attempts[message[0]]))
                    workers[conn][1] = None
                    feed(conn)
                    continue
                process.join()  # its pipe closed or its sentinel fired: it is gone
                del workers[conn]
                conn.close()
                if index is not None:
                    if attempts[index] <= backend.retries:
                        queue.append(index)
                    else:
                        done(Outcome(index, None, f"{_died(process)} on each of {attempts[index]} attempts",
                                     attempts[index]))
                if queue:
                    start_worker()
                    feed(list(workers)[-1])
    finally:
        for conn, (process, _) in workers.items():
            conn.close()  # an idle worker reads EOF and returns
            process.join(timeout=5)
            if process.is_alive():
                process.kill()


def _ray(fn, items, backend, done, on_start):
    try:
        import ray
    except ImportError:
        raise ValueError("backend: 'ray' needs Ray: pip install 'uavjax[ray]'") from None
    started_here = not ray.is_initialized()
    if started_here:
        local = {} if backend.ray_address else {"num_cpus": backend.n_workers, "include_dashboard": False}
        ray.init(address=backend.ray_address or None, log_to_driver=False, **local)
    try:
        remote = ray.remote(num_cpus=1, max_retries=backend.retries)(_call)
        pending = {remote.remote(fn, item): i for i, item in enumerate(items)}
        while pending:
            ready, _ = ray.wait(list(pending), num_returns=1)
            for ref in ready:
                index = pending.pop(ref)
                try:
                    value, error = ray.get(ref)
                    done(Outcome(index, value, error))
                except ray.exceptions.RayError as e:  # the worker or its node died, retries spent
                    reason = re.sub(r"\x1b\[[0-9;]*m", "", str(e)).strip().splitlines()[0]
                    done(Outcome(index, None, f"{type(e).__name__}: {reason}", 1 + backend.retries))
    finally:
        if started_here:
            ray.shutdown()
