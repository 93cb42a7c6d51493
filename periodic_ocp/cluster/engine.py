"""Where a study's tasks run: in this process, on a local Dask cluster, or on a running one.

A study (a sweep, a multistart, a batch of rollouts) is a :class:`Graph` of :class:`Task`
objects: a module-level function, its arguments, and the keys of the tasks whose results it
takes first (a sweep's chain: each point takes its neighbour's outcome). An :class:`Engine` runs
the graph and hands each result to the caller as the task finishes, in the caller's process,
which writes it to the study's directory at once (:mod:`periodic_ocp.cluster.store`).

Three engines, one behaviour:

- ``workers=1``: :class:`InProcess`, the tasks one after another in this process, in the graph's
  order, without Dask: for debugging (a breakpoint in a task stops there) and as the serial
  reference;
- ``workers=W`` (W >= 2) or ``None`` (one a core): a Dask ``LocalCluster`` of W worker processes
  of one thread each, started and closed by the study (its dashboard's address printed);
- ``scheduler="tcp://host:port"``: a running Dask cluster (``dask scheduler`` and ``dask worker``,
  or a Slurm allocation through ``dask-jobqueue``); the study connects, runs and disconnects,
  and the cluster stays up.

Why a task's results are the same on every engine: a task gets the same inputs whatever runs
it, every worker runs one thread, and the in-process engine limits the BLAS and OpenMP pools to
one thread while a task runs, as the workers do (a multi-threaded BLAS may sum in another order).
Why Dask: a worker that dies mid-task (killed, out of memory) is replaced by its nanny and the
scheduler runs its task again elsewhere; the same engine reaches a cluster of machines.
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import os
import secrets
from typing import Any, Callable, Iterator, Mapping, Optional

from ..errors import InputError
from ..validation import integer

# how long a study waits for a scheduler address to answer before refusing it (a mistyped
# address must fail before any work, not hang)
CONNECT_SECONDS = 10.0
# how many times the scheduler reruns a task whose worker died under it (Dask's
# ``allowed-failures``; a task that raises is not rerun: its error is the study's)
WORKER_DEATHS = 3
DASK_SUBMIT_NAMES = frozenset({"key", "pure", "workers", "retries", "priority", "resources", "actor", "actors",
                               "allow_other_workers", "fifo_timeout"})


@dataclasses.dataclass(frozen=True)
class Task:
    """One unit of a study: ``fn(*results of needs, *args, **kwargs)``.

    key: unique within the graph, and a file name's stem (the study directory names the task's
    record by it); fn: a module-level function (workers import it by name); needs: the keys of
    earlier tasks whose results come first in fn's arguments. ``kwargs`` may not use the names
    that Dask's ``Client.submit`` takes for itself (``key``, ``pure``, ``workers``, ``retries``,
    ``priority``, ``resources``, ``actor``)."""

    key: str
    fn: Callable
    args: tuple = ()
    kwargs: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    needs: tuple = ()


class Graph:
    """Tasks in an order where every task comes after the tasks it needs."""

    def __init__(self) -> None:
        self.tasks: dict[str, Task] = {}

    def add(self, key: str, fn: Callable, /, *args, needs: tuple = (), **kwargs) -> str:
        """Add a task (see :class:`Task`); returns its key."""
        if key in self.tasks:
            raise ValueError(f"task {key!r} is in the graph already")
        missing = [k for k in needs if k not in self.tasks]
        if missing:
            raise ValueError(f"task {key!r} needs {missing}, which are not in the graph (add them first)")
        taken = sorted(set(kwargs) & DASK_SUBMIT_NAMES)
        if taken:
            raise ValueError(f"task {key!r}: the keyword arguments {taken} are Dask's own (Client.submit); rename them")
        self.tasks[key] = Task(key, fn, tuple(args), dict(kwargs), tuple(needs))
        return key

    def __len__(self) -> int:
        return len(self.tasks)

    def __iter__(self):
        return iter(self.tasks.values())


class Engine:
    """Runs a :class:`Graph`. ``workers``: how many tasks can run at once; ``kind``: ``"in
    process"``, ``"local cluster"`` or ``"cluster"``; ``address``: the scheduler's, else "";
    ``task_threads``: the threads a task may use for the ring's own threaded evaluation (the
    ``threads`` option): 0 (automatic, one a core) in process, where a task has the machine to
    itself, 1 on a Dask worker, which is one core of a machine that runs others beside it."""

    workers: int = 1
    kind: str = "in process"
    address: str = ""
    task_threads: int = 0

    def share(self, value):
        """A handle for a value many tasks take (a problem's source, a ring result): sent to
        the workers once, not with every task. Pass the handle as a task argument."""
        return value

    def run(self, graph: Graph, known: Mapping[str, Any], on_done: Callable[[str, Any], None]) -> dict:
        """Run every task of ``graph`` whose key is not in ``known`` (results of an earlier run,
        given to the tasks that need them); ``on_done(key, result)`` in this process as each
        task finishes. Returns ``{key: result}`` of every task. A task that raises stops the run
        (the tasks not yet finished are cancelled) with its error."""
        raise NotImplementedError


class InProcess(Engine):
    """The tasks one after another in this process, in the graph's order (``workers=1``)."""

    def run(self, graph, known, on_done) -> dict:
        from threadpoolctl import threadpool_limits  # lazy: it scans the loaded libraries

        results = dict(known)
        with threadpool_limits(limits=1):  # as a Dask worker runs: one thread (module docstring)
            for task in graph:
                if task.key in results:
                    continue
                value = task.fn(*(results[k] for k in task.needs), *task.args, **task.kwargs)
                results[task.key] = value
                on_done(task.key, value)
        return results


class DaskEngine(Engine):
    """The tasks on a Dask cluster through ``client``; results come back as they finish."""

    task_threads = 1

    def __init__(self, client, kind: str, address: str):
        self.client, self.kind, self.address = client, kind, address
        self.workers = max(1, len(client.scheduler_info(n_workers=-1).get("workers", {})))

    def share(self, value):
        return self.client.scatter(value, broadcast=True, hash=False)

    def run(self, graph, known, on_done) -> dict:
        from distributed import as_completed

        run_id = secrets.token_hex(4)  # a rerun of the same study must not meet the old keys
        futures, results = {}, dict(known)
        for task in graph:
            if task.key in results:
                continue
            inputs = [futures[k] if k in futures else results[k] for k in task.needs]
            futures[task.key] = self.client.submit(task.fn, *inputs, *task.args, key=f"{task.key}-{run_id}",
                                                   pure=False, **task.kwargs)
        keys = {future.key: key for key, future in futures.items()}
        try:
            for future in as_completed(list(futures.values())):
                value = future.result()  # a task's own error is raised here, in the caller
                key = keys[future.key]
                results[key] = value
                on_done(key, value)
        finally:
            self.client.cancel([f for f in futures.values() if not f.done()])
        return results


def checked_workers(workers, scheduler) -> tuple[Optional[int], Optional[str]]:
    """``(workers, scheduler)`` validated: workers None or >= 1, scheduler None or an address
    ``tcp://host:port`` (or ``tls://``, ``ws://``, ``inproc://``); not both (a running cluster
    brings its own workers)."""
    if workers is not None:
        workers = integer("workers", workers, 1)
    if scheduler is None:
        return workers, None
    if not isinstance(scheduler, str) or "://" not in scheduler:
        raise InputError("scheduler", f"must be a Dask scheduler address such as tcp://host:8786, got {scheduler!r}")
    if workers is not None:
        raise InputError("workers", "was given with a scheduler: the running cluster's own workers run the study; "
                                    "drop workers (--workers), or drop the scheduler for a local cluster")
    return None, scheduler


@contextlib.contextmanager
def open_engine(workers=None, scheduler=None, *, log: Callable[[str], None] = print) -> Iterator[Engine]:
    """The engine for ``workers`` / ``scheduler`` (module docstring), opened for the block and
    closed after it: a local cluster is shut down, a connection to a running one closed. A
    scheduler address that does not answer within :data:`CONNECT_SECONDS` is an InputError
    naming ``scheduler``, before any work. ``log`` gets the dashboard's address."""
    workers, scheduler = checked_workers(workers, scheduler)
    if scheduler is None and workers == 1:
        yield InProcess()
        return
    from distributed import Client, LocalCluster  # lazy: 0.6 s to import, and workers=1 needs none

    from dask import config
    with config.set({"distributed.scheduler.allowed-failures": WORKER_DEATHS}):
        if scheduler is not None:
            client = _connect(Client, scheduler)
            try:
                yield DaskEngine(client, "cluster", scheduler)
            finally:
                client.close()
            return
        count = workers or os.cpu_count() or 1
        quiet = logging.getLogger("distributed")
        level = quiet.level
        quiet.setLevel(logging.ERROR)  # its start and shutdown chatter is not the study's output
        # dashboard on a free port: a second study (or another program) may hold 8787
        cluster = LocalCluster(n_workers=count, threads_per_worker=1, processes=True, dashboard_address=":0",
                               silence_logs=logging.ERROR)
        client = Client(cluster)
        try:
            log(f"Dask local cluster: {count} workers, dashboard {client.dashboard_link}")
            yield DaskEngine(client, "local cluster", cluster.scheduler_address)
        finally:
            client.close()
            cluster.close()
            quiet.setLevel(level)


def _connect(client_type, address: str):
    """A client of the scheduler at ``address``, or InputError ``scheduler`` when none answers."""
    try:
        return client_type(address, timeout=CONNECT_SECONDS)
    except (OSError, TimeoutError, ValueError) as exc:
        raise InputError("scheduler", f"no Dask scheduler answers at {address} ({type(exc).__name__}: {exc}); "
                                      "start one (dask scheduler, then dask worker ADDRESS on each machine), "
                                      "check the address, or leave the scheduler out for a local cluster") from None
