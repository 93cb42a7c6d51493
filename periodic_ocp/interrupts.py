"""Ctrl-C through compiled solvers that would swallow it.

CasADi's Ipopt interface checks for a pending interrupt at each iteration and turns it into a
stop of that solve: it logs ``KeyboardInterruptException`` and returns with a failed status, and
the Python caller sees no exception. A staged recipe would then go on to its next stage and write
a result the user never asked for (a different answer with exit 0). :func:`watch_interrupts`
records a SIGINT that arrives inside its block, so that the caller raises ``KeyboardInterrupt``
itself once the solver has returned, and lets an iteration callback stop the solve at its next
iteration (:attr:`InterruptWatch.interrupted`) when the interrupt was consumed elsewhere (inside
an evaluation callback, where CasADi treats it as a failed evaluation). :func:`interruptible`
runs one long call into compiled code that checks no signals at all (a sparse LU) where Ctrl-C can
still end the wait at once.
"""

from __future__ import annotations

import atexit
import contextlib
import os
import signal
import sys
import threading
from typing import Callable, Iterator, TypeVar

T = TypeVar("T")


class InterruptWatch:
    """Whether a SIGINT arrived inside a :func:`watch_interrupts` block."""

    def __init__(self) -> None:
        self.interrupted = False

    def raise_if_interrupted(self) -> None:
        if self.interrupted:
            raise KeyboardInterrupt


@contextlib.contextmanager
def watch_interrupts(defer: bool = False) -> Iterator[InterruptWatch]:
    """Record SIGINT inside the block (the Python handler in place still runs: by default it
    raises ``KeyboardInterrupt`` where the interpreter next checks for signals). ``defer``: only
    record it; the block raises where it is safe to (:meth:`InterruptWatch.raise_if_interrupted`).
    Crocoddyl needs that: it calls the Python action models inside its own parallel loops, and a
    ``KeyboardInterrupt`` raised there ends the process with SIGABRT (seen: exit -6), while its
    iteration callback runs between iterations. Where Python does not handle SIGINT (another
    thread than the main one, SIGINT ignored or left to the system), nothing is installed and
    the watch never fires."""
    watch = InterruptWatch()
    previous = signal.getsignal(signal.SIGINT) if threading.current_thread() is threading.main_thread() else None
    if not callable(previous):
        yield watch
        return

    def handler(signum, frame):
        watch.interrupted = True
        if not defer:
            previous(signum, frame)

    signal.signal(signal.SIGINT, handler)
    try:
        yield watch
    finally:
        signal.signal(signal.SIGINT, previous)


# threads left running by an interrupt (interruptible), which the exit must not wait for
_ABANDONED: list = []  # their threading.Events, set when each ends


def _exit_past_abandoned() -> None:
    """At exit, while an abandoned thread still runs: end the process at once with the interrupt's
    status 130, its streams flushed. Finalising the interpreter under a thread inside SuperLU would
    wait for it as a non-daemon thread, or crash (SIGSEGV, seen) as a daemon one when it returns
    into the finalised interpreter. Registered with atexit by the first abandonment, so the
    handlers registered after it run first (atexit runs them last in, first out); those
    registered before it, the package's own among them, do not run when it ends the process."""
    if not all(done.is_set() for done in _ABANDONED):
        for stream in (sys.stdout, sys.stderr):
            try:
                stream.flush()
            except (OSError, ValueError, AttributeError):
                pass
        os._exit(130)


def interruptible(fn: Callable[..., T], *args, **kwargs) -> T:
    """``fn(*args, **kwargs)`` in a thread of its own, waited for in short steps, so that Ctrl-C
    ends the wait at once where ``fn`` is one long call into compiled code that checks no signals
    (SuperLU's factorisation: a minute on a 401 x 401 LMDP grid, signals handled only after it).
    ``fn`` must release the GIL for the waiting to see the interrupt. On an interrupt the thread
    is abandoned and ``KeyboardInterrupt`` raised here; its work runs on to its end unseen
    (:func:`_exit_past_abandoned` keeps it from holding or crashing the process's exit).
    Exceptions of ``fn`` are raised here."""
    outcome: dict = {}
    done = threading.Event()  # not Thread.is_alive: a join interrupted by Ctrl-C can mark a live thread stopped

    def target():
        try:
            outcome["value"] = fn(*args, **kwargs)
        except BaseException as exc:  # noqa: BLE001 -- handed to the waiting thread
            outcome["error"] = exc
        finally:
            done.set()

    threading.Thread(target=target, name=getattr(fn, "__name__", "interruptible"), daemon=True).start()
    try:
        while not done.wait(0.05):
            pass
    except KeyboardInterrupt:
        if not _ABANDONED:
            atexit.register(_exit_past_abandoned)
        _ABANDONED.append(done)
        raise
    if "error" in outcome:
        raise outcome["error"]
    return outcome["value"]
