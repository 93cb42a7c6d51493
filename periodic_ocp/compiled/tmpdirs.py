"""The compile's temporary build directories, and the sweep of those that killed processes left.

Every build directory is ``TMP_PREFIX<pid>_<random>`` in the temporary directory (``$TMPDIR``),
``pid`` being the process that uses it: the process generating the C, then the compile worker
(:mod:`periodic_ocp.compiled.worker`) that moves the C into a directory of its own. A process
killed outright (``kill -9``) cannot remove its directories; the next process that compiles
removes those whose process has ended (:func:`sweep_stale_tmpdirs`, once per process).
"""

from __future__ import annotations

import logging
import os
import re
import shutil
import stat
import tempfile
import time
from pathlib import Path
from typing import Optional

log = logging.getLogger("periodic_ocp.codegen")

# the temporary build directories: TMP_PREFIX, the pid of the process that made it, "_", and
# tempfile's random part (8 characters of [a-z0-9_]; so an older version's name, TMP_PREFIX and 8
# random characters alone, is never read as a pid)
TMP_PREFIX = "periodic_ocp_cc_"
_TMP_NAME = re.compile(re.escape(TMP_PREFIX) + r"([0-9]+)_[a-z0-9_]{8,}")
# a build directory lives as long as its compile (the walker's largest: minutes), so one a day old
# whose owner cannot be told dead or alive (a name of an older version, or no /proc) is stale
STALE_SECONDS = 24 * 3600


def _process_start(pid: int) -> Optional[float]:
    """When process ``pid`` started (seconds since the epoch, to about a second), where ``/proc``
    says; None where it does not."""
    try:
        with open(f"/proc/{pid}/stat", "rb") as fh:
            fields = fh.read().rsplit(b")", 1)[1].split()  # after the command name, which may hold ")"
        with open("/proc/stat", "rb") as fh:
            boot = next(int(line.split()[1]) for line in fh if line.startswith(b"btime "))
        return boot + int(fields[19]) / os.sysconf("SC_CLK_TCK")  # field 22, starttime, in ticks
    except (OSError, ValueError, IndexError, StopIteration):
        return None


def _zombie(pid: int) -> bool:
    """Whether process ``pid`` has ended but not been reaped (where ``/proc`` says)."""
    try:
        with open(f"/proc/{pid}/stat", "rb") as fh:
            return fh.read().rsplit(b")", 1)[1].split()[0] == b"Z"
    except (OSError, IndexError):
        return False


def _owner_gone(pid: int, made: float) -> Optional[bool]:
    """Whether the process ``pid`` that made a directory last changed at ``made`` has ended: True
    when no such process runs, or the one that does started after the directory was last
    changed (the pid was reused); False when it runs and may be the owner; None when that cannot
    be told (where there is no ``/proc``, a running process may hold a reused pid)."""
    if pid <= 0:
        return None  # os.kill(0, ...) would signal our own process group
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    except PermissionError:  # runs, as another user
        pass
    except (OSError, OverflowError):
        return None
    if _zombie(pid):  # ended, and its parent (init, for an orphan) has not reaped it
        return True
    started = _process_start(pid)
    if started is None:
        return None  # no /proc: alive, or its pid reused
    # a minute's slack: btime has whole seconds, and a step of the wall clock since the directory
    # was changed shifts the start time, which must never make a running owner look like a newcomer
    return started > made + 60.0


def sweep_stale_tmpdirs(root=None, max_age: float = STALE_SECONDS, keep=()) -> list:
    """Remove the build directories that processes killed during a compile left in ``root`` (by
    default the temporary directory, ``tempfile.gettempdir()``): those named ``TMP_PREFIX<pid>_...``
    whose process has ended, and any named ``TMP_PREFIX...`` older than ``max_age`` seconds whose
    owner cannot be told alive (a name without a pid, or no ``/proc``). Only directories of this
    user are touched, never a link or a file, never one in ``keep`` (a process's own, by path)
    and never one whose process still runs (and started before the directory last changed). Returns the paths removed."""
    root = Path(root) if root is not None else Path(tempfile.gettempdir())
    try:
        entries = [e for e in os.scandir(root) if e.name.startswith(TMP_PREFIX)]
    except OSError:
        return []
    uid = os.getuid() if hasattr(os, "getuid") else None
    ours = {str(path) for path in keep}
    removed = []
    for entry in entries:
        path = root / entry.name
        try:
            st = entry.stat(follow_symlinks=False)
        except OSError:
            continue
        if not stat.S_ISDIR(st.st_mode) or (uid is not None and st.st_uid != uid) or str(path) in ours:
            continue
        name = _TMP_NAME.fullmatch(entry.name)
        pid = int(name.group(1)) if name else None
        if pid == os.getpid():
            continue
        gone = _owner_gone(pid, st.st_mtime) if pid is not None else None
        if gone is False or (gone is None and time.time() - st.st_mtime <= max_age):
            continue
        shutil.rmtree(path, ignore_errors=True)
        if not os.path.lexists(path):
            removed.append(path)
    if removed:
        log.info("removed %d temporary build director%s left by ended processes in %s", len(removed),
                 "y" if len(removed) == 1 else "ies", root)
    return removed
