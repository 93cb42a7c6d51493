"""Trust in the on-disk cache by content: a library's SHA-256 is recorded when it is built and
checked before the library is opened; what fails is moved aside with a one-line warning.

A library ``NAME_KEY.so`` has its digest in ``NAME_KEY.so.sha256`` (64 hex characters), written
into place before the library itself, so a library that exists has its digest. A library whose
digest is missing or differs (truncated, overwritten, random bytes, text, empty) is never mapped:
it is renamed to ``NAME_KEY.so.rejected`` and the caller compiles it anew. A cache directory that
cannot be created or written gives uncompiled evaluation (the caller's choice) and one warning.

One library is built by one process at a time, whatever the number of processes sharing the
cache: each build holds the library's lock file ``NAME_KEY.so.lock`` (:func:`build_lock`, an
``flock`` that the kernel releases when its holder dies), and a build that had to wait finds the
library in place and uses it instead of compiling it again. Every compile that lands appends a
line to the cache's ``compile-log.jsonl`` (:func:`log_compile`: library, host, process, time),
so how often each library was compiled, by whom, can be counted afterwards (:func:`compile_log`).
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import json
import logging
import os
import shutil
import socket
import threading
import time
from pathlib import Path
from typing import Iterator, Optional

log = logging.getLogger("periodic_ocp.codegen")

_WARNED: set = set()  # the unusable cache directories already warned about in this process
COMPILE_LOG = "compile-log.jsonl"


def log_compile(lib: Path) -> None:
    """Append the compile of ``lib`` to its cache directory's :data:`COMPILE_LOG`: one JSON line
    (``library``, ``host``, ``pid``, ``time``), written with one append, which the kernel does
    not interleave with another process's."""
    line = json.dumps(dict(library=lib.name, host=socket.gethostname(), pid=os.getpid(), time=time.time())) + "\n"
    try:
        with open(lib.parent / COMPILE_LOG, "a", encoding="utf-8") as fh:
            fh.write(line)
    except OSError as exc:  # the count is a record, not the cache: the library stands without it
        log.warning("could not record the compile of %s in %s (%s)", lib.name, COMPILE_LOG, exc)


def compile_log(directory: Path) -> list:
    """The compiles recorded in cache ``directory`` (:func:`log_compile`), oldest first; [] when none."""
    path = Path(directory) / COMPILE_LOG
    if not path.is_file():
        return []
    return [json.loads(line) for line in path.read_text(encoding="utf-8").splitlines() if line.strip()]


def digest_path(lib: Path) -> Path:
    """Where the digest of library ``lib`` is recorded."""
    return lib.with_name(lib.name + ".sha256")


def file_digest(path: Path) -> str:
    """The SHA-256 of a file's bytes, as 64 hex characters."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def write_text_atomic(target: Path, text: str) -> None:
    """Write ``text`` to ``target`` through a temporary name of this process and thread, then
    rename it into place: a reader sees the old file or the new one, never a part."""
    tmp = target.parent / f".{target.name}.{os.getpid()}.{threading.get_ident()}.tmp"
    tmp.write_text(text)
    os.replace(tmp, target)


def write_digest(built: Path, lib: Path) -> None:
    """Record the digest of ``built`` (the library about to be renamed to ``lib``), into place."""
    write_text_atomic(digest_path(lib), file_digest(built))


def write_record(memo: Optional[Path], key: str) -> None:
    """Write the provenance record ``memo`` (a file under the cache's ``keys/`` holding a
    library's key) into place; None writes nothing. A directory in its place is moved aside."""
    if memo is not None:
        if memo.parent.exists() and not memo.parent.is_dir():
            reject(memo.parent, "is not a directory of provenance records")
        memo.parent.mkdir(exist_ok=True)
        if memo.is_dir():
            reject(memo, "is a directory, not a provenance record")
        write_text_atomic(memo, key)


def reject(path: Path, why: str) -> None:
    """Move a damaged cache entry aside (to ``PATH.rejected``, or delete it where that fails),
    and its digest record, with a one-line warning naming it."""
    aside = path.with_name(path.name + ".rejected")
    try:
        if aside.is_dir() and not aside.is_symlink():
            shutil.rmtree(aside, ignore_errors=True)
        os.replace(path, aside)
        where = f"moved aside to {aside.name}"
    except OSError:
        try:
            shutil.rmtree(path) if path.is_dir() else path.unlink()
            where = "deleted"
        except OSError as exc:
            where = f"could not be removed ({exc.strerror}): delete it"
    if path.suffix == ".so":
        try:
            digest_path(path).unlink()
        except OSError:
            pass
    log.warning("periodic_ocp cache: %s %s; %s, it will be rebuilt", path, why, where)


def trusted(lib: Path) -> bool:
    """Whether ``lib`` is a file whose bytes have the recorded digest. Read, never mapped; a
    library that fails is rejected (:func:`reject`). False, without a warning, if it is absent."""
    if not lib.exists():
        return False
    if not lib.is_file():
        reject(lib, "is not a file")
        return False
    try:
        want = digest_path(lib).read_bytes().decode("ascii").strip()
    except (OSError, UnicodeDecodeError):
        reject(lib, "has no readable digest record")
        return False
    try:
        got = file_digest(lib)
    except OSError as exc:
        reject(lib, f"cannot be read ({exc.strerror})")
        return False
    if got != want:
        reject(lib, "does not have its recorded digest (damaged or replaced)")
        return False
    return True


def usable(directory: Path) -> bool:
    """Whether ``directory`` can hold the cache (created if missing; a writable directory). An
    unusable one is warned about once per process."""
    why = None
    try:
        directory.mkdir(parents=True, exist_ok=True)
        if not os.access(directory, os.W_OK | os.X_OK):
            why = "is not writable"
    except FileExistsError:
        why = "is not a directory"
    except OSError as exc:
        why = f"cannot be created ({exc.strerror})"
    if why is None:
        return True
    if str(directory) not in _WARNED:
        _WARNED.add(str(directory))
        log.warning("periodic_ocp cache: %s %s; evaluating uncompiled (set PERIODIC_OCP_CACHE to a "
                    "writable directory)", directory, why)
    return False


def lock_path(lib: Path) -> Path:
    """The lock file that one build of library ``lib`` holds (:func:`build_lock`)."""
    return lib.with_name(lib.name + ".lock")


def _acquire(path: Path, blocking: bool, create: bool = True) -> Optional[int]:
    """An exclusive ``flock`` on the file at ``path`` (created if missing, where ``create``): its
    descriptor, or None when not ``blocking`` and another process holds it, or when the file is
    missing and not ``create``. The lock is taken again when the file was unlinked or replaced
    while this process waited for it (its holder removes it on release), so that two holders can
    never hold two different files of one name."""
    while True:
        try:
            fd = os.open(path, os.O_RDWR | (os.O_CREAT if create else 0), 0o644)
        except FileNotFoundError:
            if create:
                raise
            return None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | (0 if blocking else fcntl.LOCK_NB))
        except BlockingIOError:
            os.close(fd)
            return None
        except BaseException:
            os.close(fd)
            raise
        try:
            if os.fstat(fd).st_ino == os.stat(path).st_ino:
                return fd
        except FileNotFoundError:
            pass
        os.close(fd)


def _release(path: Path, fd: int) -> None:
    try:
        path.unlink()
    except OSError:
        pass
    os.close(fd)


@contextlib.contextmanager
def build_lock(lib: Path) -> Iterator[None]:
    """Hold the build lock of library ``lib`` for the block: one compile of a library at a time
    across every process sharing the cache directory. It waits while another process holds it;
    the kernel releases the lock of a process that dies (even by ``kill -9``), so a crashed build
    never blocks the next one. The lock file is removed on release."""
    path = lock_path(lib)
    fd = _acquire(path, blocking=True)
    try:
        yield
    finally:
        _release(path, fd)


def locked_elsewhere(lib: Path) -> bool:
    """Whether another process holds the build lock of ``lib`` now (a look, not a wait; a missing
    lock file is not created, so a look leaves nothing behind)."""
    path = lock_path(lib)
    try:
        fd = _acquire(path, blocking=False, create=False)
    except OSError:
        return False
    if fd is None:
        return path.exists()  # held (the file is there) or missing (no build)
    os.close(fd)  # the file stays: unlinking a lock we only looked at would race its next holder
    return False


def drop_stale_lock(lib: Path) -> None:
    """Remove the build lock file of ``lib`` if no process holds it (left by a worker killed while
    it held or waited for it)."""
    path = lock_path(lib)
    try:
        fd = _acquire(path, blocking=False, create=False)
    except OSError:
        return
    if fd is not None:
        _release(path, fd)
