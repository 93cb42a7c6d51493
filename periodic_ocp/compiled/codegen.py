"""C code generation for CasADi Functions, compiled once and cached on disk.

The ring's per-edge Functions of a large model (the walker's rigid-body dynamics, contacts and
their exact Hessians) run far faster compiled than in CasADi's virtual machine. A compiled
library is keyed by the SHA-256 of the Function's serialisation (which fixes its expression
graph, hence the problem and every option that shaped it) and of the compiler command, so a
second run with the same problem loads the library without compiling, and any change to the
problem compiles anew. The cache lives in ``$PERIODIC_OCP_CACHE`` or ``~/.cache/periodic_ocp``.

Serialising a large Function to compute that key costs more than loading its library (0.8 s
for the walker's edge Hessians, of a 1.6 s ring build). So a caller that knows what a Function
is built from may pass its ``provenance`` (:func:`provenance`: the problem's own Functions, the
options, the source of the module that builds it, the library versions): the first build maps
it to the serialisation key in ``keys/``, and later builds look the key up instead of
serialising. A looked-up library is used only after it agrees with the symbolic Function at a
random input (:func:`periodic_ocp.compiled.checks.agrees`, milliseconds); otherwise the full key
is computed from the serialisation.
Where even building the symbolic Function costs (the ring's edge Hessians: about 0.5 s each on
the walker, in every process), :func:`load_recorded` loads a recorded library with a cheaper
check instead, and the caller builds symbolically only when that fails.

Compiles can run side by side (:func:`start_compile`): the C is generated in the caller's
thread, the compiler runs in a worker process (:mod:`periodic_ocp.compiled.worker`, up to
:func:`compile_jobs` at once), and the :func:`compiled` that needs the library waits for it, or
(``compile="background"``, :mod:`periodic_ocp.ring.background`) the ring polls for it between
iterations. Started together, a first walker run's three large libraries share the cores (on two:
517 s against 713 s one at a time, ``benchmarks/bench_first_run.py``). A process that ends with
compiles running does not wait: their workers, in sessions of their own, land their libraries
for the next run (queued compiles are dropped, and said so at exit). One library is compiled by
one process at a time across processes (the worker's build lock).

A damaged cache never gives a wrong answer (:mod:`periodic_ocp.compiled.integrity`): a library is
opened only when its bytes have the SHA-256 recorded when it was built, and used only after it
agrees with its Function; one that fails either is moved aside with a warning and compiled anew. A
damaged provenance record is discarded with a warning. An unusable cache directory gives the
symbolic Functions (uncompiled evaluation) and a warning. An interrupt (Ctrl-C) during a compile
kills the compilers at once (:func:`cancel_compiles`) and leaves no temporary directory and no
partial entry. A process killed outright (``kill -9``) cannot clean up: its build directories
(``periodic_ocp_cc_<pid>_<random>`` in the temporary directory, ``$TMPDIR``, where its compilers
also put their own temporary files) are removed by the next process that compiles
(:func:`sweep_stale_tmpdirs`, once per process).
"""

from __future__ import annotations

import atexit
import json
import logging
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Callable, Optional

import casadi as ca

from . import tmpdirs
from .checks import agrees, open_library
from .integrity import drop_stale_lock, locked_elsewhere, reject, trusted, usable, write_record
from .keys import (DEFAULT_FLAGS, OPTIMISED_NICE, QUICK_FLAGS, QUICK_MIN_MB, cache_dir, compiler,
                   function_key, record_path, recorded_key, serialised_key)
from .pool import DaemonPool, compile_jobs
from .tmpdirs import STALE_SECONDS, TMP_PREFIX

# its own logger: the command line shows compile notices without -v (a first run of the walker
# compiles for about 9 minutes on two cores, silent otherwise), and the Newton tables only with it.
# Its name is part of the interface: the command line and users' logging configurations name it.
log = logging.getLogger("periodic_ocp.codegen")

# the background compiles of this process: library path -> (Future of its compile seconds, the
# provenance record it will write), and that record -> the key (a waiting compiled() need not
# serialise the Function to find it)
_PENDING: dict = {}
_PENDING_MEMO: dict = {}
_LOCK = threading.Lock()
_POOL = None  # the DaemonPool, made on first use
_PROCS: dict = {}  # the compile workers running -> the library each builds
_TMPDIRS: set = set()  # the temporary build directories not yet removed
_EPOCH = [0]  # raised by cancel_compiles: a compile submitted before it does not start
_SWEPT = [False]  # whether this process has swept the temporary directory (sweep_stale_tmpdirs)

def _pool() -> DaemonPool:
    global _POOL
    with _LOCK:
        if _POOL is None:
            _POOL = DaemonPool(compile_jobs())
        return _POOL


def is_cached(name: str, provenance: str, flags=DEFAULT_FLAGS, directory: Optional[Path] = None) -> bool:
    """Whether the Function ``name`` built from ``provenance`` has its library in the cache (by
    the provenance record alone: no symbolic build, no serialisation)."""
    directory = Path(directory) if directory is not None else cache_dir()
    if not directory.is_dir():
        return False
    return recorded_key(record_path(directory, name, provenance, flags), name, directory) is not None


def is_cached_or_compiling(name: str, provenance: str, flags=DEFAULT_FLAGS, directory: Optional[Path] = None) -> bool:
    """:func:`is_cached`, or started by :func:`start_compile` in this process."""
    directory = Path(directory) if directory is not None else cache_dir()
    return (record_path(directory, name, provenance, flags) in _PENDING_MEMO
            or is_cached(name, provenance, flags, directory))


def compile_state(name: str, provenance: str, flags=DEFAULT_FLAGS, directory: Optional[Path] = None) -> str:
    """Where the library of Function ``name`` built from ``provenance`` stands, without waiting:
    ``"compiling"`` (a :func:`start_compile` of this process runs), ``"landed"`` (it has finished,
    successfully or not; :func:`compiled` collects it), ``"cached"`` (in the cache) or
    ``"missing"``."""
    directory = Path(directory) if directory is not None else cache_dir()
    memo = record_path(directory, name, provenance, flags)
    with _LOCK:
        key = _PENDING_MEMO.get(memo)
        future = _PENDING.get(directory / f"{name}_{key}.so", (None, None))[0] if key is not None else None
    if future is not None:
        return "landed" if future.done() else "compiling"
    return "cached" if is_cached(name, provenance, flags, directory) else "missing"


def sweep_stale_tmpdirs(root=None, max_age: float = STALE_SECONDS) -> list:
    """:func:`periodic_ocp.compiled.tmpdirs.sweep_stale_tmpdirs`, never touching this process's
    own build directories."""
    with _LOCK:
        ours = set(_TMPDIRS)
    return tmpdirs.sweep_stale_tmpdirs(root, max_age, keep=ours)


def _sweep_once() -> None:
    """:func:`sweep_stale_tmpdirs` of the temporary directory, the first time this process compiles."""
    with _LOCK:
        if _SWEPT[0]:
            return
        _SWEPT[0] = True
    try:
        sweep_stale_tmpdirs()
    except Exception as exc:  # noqa: BLE001 -- tidying up never stops a compile
        log.debug("sweeping the temporary directory failed: %r", exc)


def _generate(f: ca.Function, key: str) -> tuple:
    """Write ``f``'s C into a new temporary directory (``TMP_PREFIX<pid>_<random>`` in
    ``tempfile.gettempdir()``, after :func:`_sweep_once`): ``(tmpdir, source path, MB)``."""
    _sweep_once()
    tmp = _build_dir()
    src = f"{f.name()}_{key}.c"
    try:
        gen = ca.CodeGenerator(src, {"with_header": False})
        gen.add(f)
        gen.generate(tmp + os.sep)  # a prefix, not a chdir: the compiler threads share the working directory
    except BaseException:
        _remove(tmp)
        raise
    path = Path(tmp) / src
    return tmp, path, path.stat().st_size / 1e6


def _build_dir() -> str:
    """A new temporary build directory of this process (``TMP_PREFIX<pid>_<random>``), recorded
    so that :func:`cancel_compiles` and a failed compile remove it."""
    tmp = tempfile.mkdtemp(prefix=f"{TMP_PREFIX}{os.getpid()}_")
    with _LOCK:
        _TMPDIRS.add(tmp)
    return tmp


def _remove(tmp: str) -> None:
    shutil.rmtree(tmp, ignore_errors=True)
    with _LOCK:
        _TMPDIRS.discard(tmp)


def _start_worker(name: str, spec: dict, epoch: int) -> subprocess.Popen:
    """Start the compile worker (:mod:`periodic_ocp.compiled.worker`) on ``spec``. The worker has
    a session of its own: a compile left running when this process exits (``compile="background"``)
    finishes and lands in the cache. Raises RuntimeError when compiles were cancelled since."""
    with _LOCK:
        if epoch != _EPOCH[0]:
            raise RuntimeError(f"compiling {name} was cancelled")
        proc = subprocess.Popen([sys.executable, str(Path(__file__).with_name("worker.py")), json.dumps(spec)],
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                start_new_session=True)
        _PROCS[proc] = Path(spec["lib"])
    return proc


def _wait_worker(name: str, proc: subprocess.Popen, spec: dict, epoch: int) -> str:
    """Wait for a compile worker: ``"compiled"``, or ``"reused"`` when another process built the
    library meanwhile. Killed at once by an exception here (KeyboardInterrupt) or by
    :func:`cancel_compiles`. Raises RuntimeError when it failed or was cancelled."""
    try:
        out, err = proc.communicate()
    except BaseException:
        _kill(proc, Path(spec["lib"]))
        raise
    finally:
        with _LOCK:
            _PROCS.pop(proc, None)
    if proc.returncode != 0 or epoch != _EPOCH[0]:
        raise RuntimeError(f"compiling {name} failed:\n{err[-2000:]}")
    return out.strip()


@atexit.register
def _report_unfinished() -> None:
    """At exit, say which background compiles go on without this process (their workers land
    their libraries in the cache) and how many queued ones never started."""
    with _LOCK:
        running = [lib.name for lib in _PROCS.values()]
        queued = len(_PENDING) - len(running)
    if running:
        log.info("%d librar%s still compiling in the background (%s); the next run uses %s",
                 len(running), "y" if len(running) == 1 else "ies", ", ".join(running),
                 "it" if len(running) == 1 else "them")
    if queued > 0:
        log.info("%d queued compile%s not started; the next run compiles %s", queued,
                 "" if queued == 1 else "s", "it" if queued == 1 else "them")


def _kill(proc: subprocess.Popen, lib: Path) -> None:
    """Kill a compile worker and remove what it leaves: its build directory (named for its pid)
    and its staged library next to ``lib``. The worker leads a process group of its own: the
    compiler it runs goes with it."""
    try:
        os.killpg(proc.pid, signal.SIGKILL)
    except (ProcessLookupError, PermissionError, AttributeError):
        proc.kill()
    proc.wait()
    staged = lib.parent / f".{lib.name}.{proc.pid}.tmp"
    if staged.exists():
        staged.unlink()
    drop_stale_lock(lib)
    for entry in Path(tempfile.gettempdir()).glob(f"{TMP_PREFIX}{proc.pid}_*"):
        shutil.rmtree(entry, ignore_errors=True)


def _compile_steps(name: str, tmp: str, src: Path, lib: Path, memo: Optional[Path], key: str, flags,
                   epoch: Optional[int] = None, nice: int = 0) -> tuple[Callable, Callable]:
    """``(start, finish)`` of compiling ``src`` into ``lib`` and recording the key in a worker
    process (:mod:`periodic_ocp.compiled.worker`: the digest recorded first, then the library
    renamed into place, so no one sees a half-written library): ``start()`` launches the worker,
    ``finish(worker)`` waits for it, removes ``tmp`` and returns the seconds taken. The compiler
    runs on relative names, so the library's bytes do not depend on the build directory's name
    (racing writers write the same bytes). ``nice``: the worker's niceness increment."""
    t0 = time.perf_counter()
    epoch = _EPOCH[0] if epoch is None else epoch
    spec = {"src": str(src), "lib": str(lib), "memo": None if memo is None else str(memo), "key": key,
            "compiler": compiler(), "flags": list(flags), "tmp_prefix": TMP_PREFIX, "nice": nice}

    def start() -> subprocess.Popen:
        log.debug("%s %s", compiler(), " ".join(flags))
        if locked_elsewhere(lib):
            log.info("%s is being compiled by another process; waiting for its library", name)
        try:
            return _start_worker(name, spec, epoch)
        except BaseException:
            _remove(tmp)
            raise

    def finish(proc: subprocess.Popen) -> float:
        try:
            outcome = _wait_worker(name, proc, spec, epoch)
        finally:
            _remove(tmp)
        seconds = time.perf_counter() - t0
        quick = " (quick build)" if tuple(flags) == QUICK_FLAGS else ""
        if outcome == "reused":
            log.info("%s%s: another process's build landed after %.1f s; using it", name, quick, seconds)
        else:
            log.info("compiled %s%s in %.1f s", name, quick, seconds)
        return seconds
    return start, finish


def cancel_compiles() -> int:
    """Stop every compile of this process at once (on an interrupt): kill the running compilers,
    drop the queued compiles, remove their temporary directories. Nothing enters the cache.
    Returns how many compiles were pending."""
    with _LOCK:
        _EPOCH[0] += 1
        pending = list(_PENDING.values())
        procs, tmps = list(_PROCS.items()), list(_TMPDIRS)
        _PENDING.clear()
        _PENDING_MEMO.clear()
    for future, _ in pending:
        future.cancel()
    for proc, lib in procs:
        _kill(proc, lib)
    for tmp in tmps:
        _remove(tmp)
    if pending or procs:
        log.warning("interrupted: %d compile(s) stopped; nothing of them was cached", len(pending))
    return len(pending)


def start_compile(f: ca.Function, flags=DEFAULT_FLAGS, directory: Optional[Path] = None,
                  provenance: Optional[str] = None, quick_first: bool = False) -> bool:
    """Begin compiling ``f``'s library in the background, unless it is cached or already being
    compiled; the :func:`compiled` that asks for it waits for that compile. The C is generated
    here (CasADi holds the interpreter meanwhile: about 3 s for the walker's 15 MB edge
    Hessians), the compiler runs on one of :func:`compile_jobs` threads. ``quick_first``
    (``compile="background"``): for C of at least :data:`~periodic_ocp.compiled.keys.QUICK_MIN_MB`,
    a :data:`~periodic_ocp.compiled.keys.QUICK_FLAGS` build too, from the same C, queued ahead of
    every optimised build, which then runs niced (:data:`~periodic_ocp.compiled.keys.OPTIMISED_NICE`).
    Returns whether a compile began."""
    directory = Path(directory) if directory is not None else cache_dir()
    if not usable(directory):
        return False
    wanted = [(QUICK_FLAGS, 0, 0), (tuple(flags), 1, OPTIMISED_NICE)] if quick_first else [(tuple(flags), 0, 0)]
    jobs, serialised = [], None
    for tier_flags, priority, nice in wanted:
        memo = record_path(directory, f.name(), provenance, tier_flags) if provenance is not None else None
        if memo is not None and (memo in _PENDING_MEMO or is_cached(f.name(), provenance, tier_flags, directory)):
            continue
        serialised = f.serialize() if serialised is None else serialised
        key = serialised_key(serialised, tier_flags)
        lib = directory / f"{f.name()}_{key}.so"
        with _LOCK:
            if lib in _PENDING:
                continue
        if trusted(lib):
            write_record(memo, key)
            continue
        jobs.append((tier_flags, priority, nice, memo, key, lib))
    if not jobs:
        return False
    tmp, src, size_mb = _generate(f, jobs[0][4])
    if quick_first and size_mb < QUICK_MIN_MB:  # small enough to build optimised at once
        jobs = [(fl, 0, 0, memo, key, lib) for fl, _, _, memo, key, lib in jobs if fl != QUICK_FLAGS]
        if not jobs:
            _remove(tmp)
            return False
        if src.name != f"{f.name()}_{jobs[0][4]}.c":
            src = src.rename(src.with_name(f"{f.name()}_{jobs[0][4]}.c"))
    quick = " a quick build first, then optimised;" if any(job[0] == QUICK_FLAGS for job in jobs) else ""
    log.info("compiling %s (%.1f MB of C;%s once, then cached in %s) in the background ...", f.name(), size_mb,
             quick, directory)
    builds = [(tmp, src)]
    for _, _, _, _, key, _ in jobs[1:]:  # each worker moves its C into a directory of its own: a copy
        other = _build_dir()  # each, made before any worker starts
        builds.append((other, Path(shutil.copyfile(src, Path(other) / f"{f.name()}_{key}.c"))))
    pool = _pool()  # not under _LOCK, which _pool and a worker's start take
    for (tier_flags, priority, nice, memo, key, lib), (build_dir, build_src) in zip(jobs, builds):
        future = pool.submit(*_compile_steps(f.name(), build_dir, build_src, lib, memo, key, tier_flags, _EPOCH[0],
                                             nice), priority=priority)
        with _LOCK:
            _PENDING[lib] = (future, memo)
            if memo is not None:
                _PENDING_MEMO[memo] = key
    return True


def _wait(lib: Path, name: str) -> Optional[tuple]:
    """Wait for a background compile of ``lib``: ``(compiler seconds, seconds waited here)``, or
    None if none is pending."""
    with _LOCK:
        future, memo = _PENDING.get(lib, (None, None))
    if future is None:
        return None
    if not future.done():
        log.info("waiting for %s, compiling in the background ...", name)
    t0 = time.perf_counter()
    try:
        return future.result(), time.perf_counter() - t0
    finally:
        with _LOCK:
            _PENDING.pop(lib, None)
            _PENDING_MEMO.pop(memo, None)


def load_recorded(name: str, provenance: str, check: Callable[[ca.Function], bool], flags=DEFAULT_FLAGS,
                  directory: Optional[Path] = None) -> tuple:
    """The library of Function ``name`` that a provenance record names, loaded without building
    the symbolic Function: ``(function, info)`` as :func:`compiled`, or ``(None, None)`` when
    there is no record (or a compile of it is still running: :func:`compiled` waits for it), or
    when ``check(library)`` is false.

    Why: a ring's edge Hessians are the costly part of its symbolic build (about 0.5 s of
    CasADi's on the walker, per ring and per process), and a recorded library needs them only
    for :func:`periodic_ocp.compiled.checks.agrees`. ``check`` tests the library more cheaply:
    for the ring, its value, gradient and constraints against the symbolic first-order Function
    (``agrees`` with ``outputs``), the graph the Hessians are derived from. A library of another
    problem or singular-noise mode fails it. The first-order outputs do not tell the Hessian
    kinds apart (exact against Gauss-Newton), so the ring checks H too, against the symbolic
    product of its kind's Hessian with a random vector
    (:func:`periodic_ocp.compiled.checks.product_agrees`): a corrupted record that names
    the other kind's library fails it."""
    directory = Path(directory) if directory is not None else cache_dir()
    if not directory.is_dir():
        return None, None
    memo = record_path(directory, name, provenance, flags)
    if memo in _PENDING_MEMO:
        return None, None
    key = recorded_key(memo, name, directory)
    if key is None:
        return None, None
    lib = directory / f"{name}_{key}.so"
    g = open_library(name, lib) if trusted(lib) else None  # the digest is checked before it is opened
    if g is None:
        return None, None
    if not check(g):
        # the record or the library is wrong: the record goes; the caller's full key finds out
        del g
        reject(memo, f"names a library ({lib.name}) that does not pass its check")
        return None, None
    return g, {"key": key, "path": str(lib), "cached": True, "compile_seconds": 0.0, "compiler_seconds": 0.0,
               "key_from": "provenance", "background": False, "quick": tuple(flags) == QUICK_FLAGS}


def compiled(f: ca.Function, flags=DEFAULT_FLAGS, directory: Optional[Path] = None,
             provenance: Optional[str] = None) -> tuple[ca.Function, dict]:
    """``f`` as a compiled external Function, from the cache when possible.

    ``provenance``: a :func:`provenance` digest of what ``f`` is built from, to find its key
    without serialising ``f`` (module docstring). Waits for a :func:`start_compile` of ``f``
    still running. Returns ``(function, info)`` with ``info = {"key", "path", "cached",
    "compile_seconds", "compiler_seconds", "key_from", "background", "quick"}``: ``quick`` whether
    ``flags`` are the quick build's (:data:`~periodic_ocp.compiled.keys.QUICK_FLAGS`); ``key_from`` is
    ``"provenance"`` or ``"serialisation"``; ``compiler_seconds`` the compiler's time for this
    library, on a background thread when ``background``; ``compile_seconds`` the part of it
    this call spent (all of it in the foreground; only the wait in the background, so that
    summed over a build it is the wall time the build lost to compiling).

    A cached library is opened only when its bytes have their recorded digest, and used only when
    it agrees with ``f``; otherwise it is moved aside with a warning and compiled anew. Where the
    cache directory is unusable, returns ``f`` itself (uncompiled) with ``info["uncompiled"]``.
    An interrupt stops this and every background compile at once (:func:`cancel_compiles`).
    """
    directory = Path(directory) if directory is not None else cache_dir()
    if not usable(directory):
        return f, uncompiled_info()
    try:
        return _compiled(f, flags, directory, provenance)
    except KeyboardInterrupt:
        cancel_compiles()
        raise


def uncompiled_info() -> dict:
    """The ``info`` of a Function that runs uncompiled where :func:`compiled` was asked for."""
    return {"key": None, "path": None, "cached": False, "compile_seconds": 0.0, "compiler_seconds": 0.0,
            "key_from": None, "background": False, "uncompiled": True}


def _cached(f: ca.Function, lib: Path) -> Optional[ca.Function]:
    """The cached library ``lib`` of ``f``, if its digest holds and it agrees with ``f`` (else it is
    moved aside)."""
    g = open_library(f.name(), lib) if trusted(lib) else None
    if g is None:
        return None
    if agrees(f, g):
        return g
    del g  # closed before a new library is compiled to its path
    reject(lib, f"does not compute {f.name()}")
    return None


def _compiled(f: ca.Function, flags, directory: Path, provenance: Optional[str]) -> tuple:
    """:func:`compiled` in a usable cache directory."""
    memo = None
    key = None
    if provenance is not None:
        memo = record_path(directory, f.name(), provenance, flags)
        key = _PENDING_MEMO.get(memo)
        if key is None:  # a failed check falls through to the full key
            g, info = load_recorded(f.name(), provenance, lambda g: agrees(f, g), flags, directory)
            if g is not None:
                return g, info
    key_from = "provenance" if key is not None else "serialisation"
    key = function_key(f, flags) if key is None else key
    lib = directory / f"{f.name()}_{key}.so"
    info = {"key": key, "path": str(lib), "cached": False, "compile_seconds": 0.0, "compiler_seconds": 0.0,
            "key_from": key_from, "background": False, "quick": tuple(flags) == QUICK_FLAGS}
    waited = _wait(lib, f.name())
    if waited is not None:
        info.update(compiler_seconds=waited[0], compile_seconds=waited[1], background=True)
    else:
        g = _cached(f, lib) if lib.exists() else None
        if g is not None:
            info["cached"] = True
            write_record(memo, key)
            return g, info
        tmp, src, size_mb = _generate(f, key)
        log.info("compiling %s (%.1f MB of C; once, then cached in %s) ...", f.name(), size_mb, directory)
        start, finish = _compile_steps(f.name(), tmp, src, lib, memo, key, tuple(flags))
        info["compile_seconds"] = info["compiler_seconds"] = finish(start())
    g = open_library(f.name(), lib)
    if g is None:
        raise RuntimeError(f"compiling {f.name()} failed: its library {lib.name} cannot be opened")
    return g, info
