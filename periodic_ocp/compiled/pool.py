"""How many compilers run at once, and in what order: the compile queue of one process.

Compiles are queued by priority, then in the order they were asked for. ``compile="background"``
asks for each large library twice (:mod:`periodic_ocp.ring.background`): a quick build at
``-O0`` first (priority 0), so that a first solve leaves the virtual machine within seconds, and
the optimised build after every quick one (priority 1), which replaces it when it lands.
"""

from __future__ import annotations

import heapq
import itertools
import os
import threading
from concurrent.futures import Future
from typing import Callable

from ..errors import InputError

COMPILE_JOB_BYTES = 5 * 2 ** 30  # memory per compiler: gcc -O1 peaked at 4.1 GB on the walker's edge Hessians


def compile_jobs() -> int:
    """How many compilers run at once: ``$PERIODIC_OCP_COMPILE_JOBS``, by default one per core but
    no more than the memory holds at :data:`COMPILE_JOB_BYTES` each (gcc -O1 on the walker's
    15 MB of edge-Hessian C: 4 min 21 s and 4.1 GB resident)."""
    raw = os.environ.get("PERIODIC_OCP_COMPILE_JOBS")
    if raw is None or raw == "":
        try:
            memory = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
        except (ValueError, OSError, AttributeError):  # not every system says
            memory = COMPILE_JOB_BYTES
        return max(1, min(os.cpu_count() or 1, memory // COMPILE_JOB_BYTES))
    try:
        jobs = int(raw)
    except ValueError:
        jobs = 0
    if jobs < 1:
        raise InputError("PERIODIC_OCP_COMPILE_JOBS", f"must be a whole number >= 1, got {raw!r}; unset it for one per core")
    return jobs


class DaemonPool:
    """At most ``jobs`` compiles at once, each waited for on a daemon thread; the rest queued by
    priority (lower first), then in submission order. A compile of priority above 0 (an
    optimised build) starts only while no compile of priority 0 (a quick build) runs or waits:
    else the optimised build of the first library would take the slot the quick build of the
    next one needs (on the walker that held its second curvature half's quick build back by 20 s).
    Unlike a ThreadPoolExecutor, whose threads a process waits for at exit, a process ends while
    its background compiles run: their workers go on and land their libraries without it. A
    compile that can start when it is submitted starts its worker at once, in the caller's
    thread, so that even a process that exits right after has handed it over; a queued one
    starts on the thread of the compile whose slot it takes."""

    def __init__(self, jobs: int):
        self._free = jobs
        self._urgent = 0  # priority-0 compiles running
        self._queue: list = []
        self._order = itertools.count()
        self._lock = threading.Lock()

    def submit(self, start: Callable, finish: Callable, priority: int = 0) -> Future:
        """A Future of ``finish(start())``: ``start`` launches, ``finish`` waits."""
        future: Future = Future()
        with self._lock:
            heapq.heappush(self._queue, (priority, next(self._order), start, finish, future))
            ready = self._ready()
        for job in ready:
            self._launch(*job)
        return future

    def _ready(self) -> list:
        """The queued compiles that may start now, taken off the queue (under the lock)."""
        ready = []
        while self._free > 0 and self._queue and (self._queue[0][0] == 0 or self._urgent == 0):
            priority, _, start, finish, future = heapq.heappop(self._queue)
            self._free -= 1
            self._urgent += priority == 0
            ready.append((priority, start, finish, future))
        return ready

    def _launch(self, priority: int, start: Callable, finish: Callable, future: Future) -> None:
        if not future.set_running_or_notify_cancel():  # cancelled while queued
            self._release(priority)
            return
        try:
            started = start()
        except BaseException as exc:  # raised where the compile is waited for
            future.set_exception(exc)
            self._release(priority)
            return
        threading.Thread(target=self._wait, args=(priority, started, finish, future), name="periodic_ocp_cc",
                         daemon=True).start()

    def _wait(self, priority: int, started, finish: Callable, future: Future) -> None:
        try:
            future.set_result(finish(started))
        except BaseException as exc:
            future.set_exception(exc)
        finally:
            self._release(priority)

    def _release(self, priority: int) -> None:
        """A slot comes free: the queued compiles that may start now take the free slots."""
        with self._lock:
            self._free += 1
            self._urgent -= priority == 0
            ready = self._ready()
        for job in ready:
            self._launch(*job)
