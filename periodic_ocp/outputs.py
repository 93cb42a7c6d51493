"""Where the toolbox writes: every output path checked one way, before any work, and every file
written whole or not at all.

The rule, for each command-line output (``solve --out``, ``simulate --states``, ``plot
--out-dir``, ``compare --out``) and each save from Python:

- A file is written to a new path or over an existing regular file (a symlink to one is
  replaced by the new file). Anything else there -- a directory, a device, a FIFO, a socket, a
  symlink to one of those -- is refused with :class:`~periodic_ocp.errors.InputError` naming the
  field, and left as it is: renaming a file over it would replace ``/dev/null`` for a root user,
  or a pipe another program reads from, with a regular file.
- The directory an output goes in must exist. An output directory is itself created if missing,
  but not its parents: a file and a directory follow one rule (what the flag names may be new,
  what holds it may not), and a mistyped parent fails at once instead of growing a tree of
  directories in an unexpected place.
- Whether files can be created there is checked by creating and removing a probe file.
- A file is written to a temporary name unique to the writer (``.NAME.<pid>.<random>.tmp``) in
  its directory and renamed over the target, so that a failed write (a full disk) leaves the old
  file or none, never a partial one, and two writers never collide.
"""

from __future__ import annotations

import os
import secrets
import stat
import tempfile
from pathlib import Path
from typing import Callable, Iterable, Optional

from .errors import InputError

_KINDS = ((stat.S_ISDIR, "a directory"), (stat.S_ISCHR, "a character device"),
          (stat.S_ISBLK, "a block device"), (stat.S_ISFIFO, "a FIFO (named pipe)"),
          (stat.S_ISSOCK, "a socket"), (stat.S_ISREG, "a regular file"))


def what_is_at(path) -> Optional[str]:
    """What exists at ``path``, symlinks followed: "a regular file", "a directory", "a FIFO
    (named pipe)", ...; None when nothing does (a broken symlink: "a broken symlink")."""
    try:
        mode = os.stat(path).st_mode
    except (FileNotFoundError, NotADirectoryError):
        return "a broken symlink" if os.path.islink(path) else None
    except OSError:  # a symlink loop, an unsearchable directory: the probe reports the latter
        return None
    return next((kind for test, kind in _KINDS if test(mode)), "a special file")


def check_file_target(path, field: str) -> None:
    """Refuse a file target where something other than a regular file exists."""
    kind = what_is_at(path)
    if kind == "a directory":
        example = Path(path) / f"result{Path(path).suffix or '.npz'}"
        raise InputError(field, f"{str(path)!r} is a directory; give a file path such as {str(example)!r}")
    if kind not in (None, "a regular file", "a broken symlink"):
        raise InputError(field, f"{str(path)!r} is {kind}, not a regular file: only a new path or an "
                                "existing regular file is written, never replaced; choose another path")


def _probe(folder: Path, field: str) -> None:
    try:
        fd, probe = tempfile.mkstemp(prefix=".periodic_ocp.", suffix=".probe", dir=folder)
    except OSError as exc:
        raise InputError(field, f"cannot create files in {str(folder)!r} ({exc.strerror or exc}); "
                                "choose a writable directory") from None
    os.close(fd)
    os.unlink(probe)


def _check_holder(folder: Path, field: str) -> None:
    """The directory an output goes in: it must exist and be a directory."""
    kind = what_is_at(folder)
    if kind is None or kind == "a broken symlink":
        raise InputError(field, f"the directory {str(folder)!r} does not exist; create it first "
                                "(mkdir -p) or choose another path (only the last directory of an "
                                "output directory is created)")
    if kind != "a directory":
        raise InputError(field, f"{str(folder)!r} is {kind}, not a directory; choose a path in a directory")


def _nonempty(path, field: str, example: str) -> Path:
    if path is None or str(path).strip() == "":
        raise InputError(field, f"is empty; give a path such as {example}")
    return Path(path)


def check_out_path(path, field: str = "out") -> Path:
    """Validate a file's target before any work: a non-empty path, new or an existing regular
    file, in an existing directory that this process can create files in. Returns it as a Path;
    raises :class:`InputError` naming ``field``."""
    path = _nonempty(path, field, "result.npz")
    check_file_target(path, field)
    _check_holder(path.parent, field)
    _probe(path.parent, field)
    return path


def _check_directory(path: Path, field: str, names: Iterable[str]) -> bool:
    """Refuse ``path`` as an output directory unless it is one (or nothing is there), and each
    of ``names`` in it unless it may be written; True when the directory exists."""
    kind = what_is_at(path)
    if kind not in (None, "a directory"):
        raise InputError(field, f"{str(path)!r} is {kind}, not a directory; give a directory path "
                                "(created if missing, in an existing directory)")
    if kind is None:
        return False
    for name in names:
        check_file_target(path / name, field)
    return True


def check_out_dir(path, field: str, names: Iterable[str] = ()) -> Path:
    """Validate an output directory before any work: a non-empty path, an existing directory or
    a new one whose parent exists, where this process can create files, with none of ``names``
    (the files to be written in it) anything but a regular file. Returns it as a Path; raises
    :class:`InputError` naming ``field``. Creates nothing."""
    path = _nonempty(path, field, "figures")
    if _check_directory(path, field, names):
        _probe(path, field)
    else:
        _check_holder(path.parent, field)
        _probe(path.parent, field)
    return path


def make_out_dir(path, field: str, names: Iterable[str] = ()) -> Path:
    """The output directory ``path``, created with its parents if missing (the Python API's
    callers build their paths; the command line checks the one-level rule first, with
    :func:`check_out_dir`), after the same checks of what is there and of ``names``."""
    path = _nonempty(path, field, "figures")
    if not _check_directory(path, field, names):
        try:
            path.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise InputError(field, f"cannot create the directory {str(path)!r} ({exc.strerror or exc}); "
                                    "choose another path") from None
    return path


def replace_checked(tmp, path, field: str) -> None:
    """``os.replace(tmp, path)`` unless ``path`` has become something other than a regular file
    since it was checked (then :class:`InputError`, and ``tmp`` is left to its writer)."""
    check_file_target(path, field)
    os.replace(tmp, path)


def write_atomically(path, write: Callable[[Path], None], field: str, suffix: str = "") -> Path:
    """``write(tmp)`` creates a temporary file beside ``path`` (the name is not reserved: open it
    with ``"x"``, or let a library create it; it ends in ``.tmp`` and then ``suffix``, so name
    the format or give a suffix a writer picks it by: Pillow's GIF writer does), then it is
    renamed over ``path``. A target that is not a regular file is refused (:class:`InputError`
    naming ``field``) before and after writing; a failed write removes the temporary file and
    raises an OSError whose ``filename`` is ``path``. Returns ``path``."""
    path = Path(path)
    check_file_target(path, field)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.{secrets.token_hex(6)}.tmp{suffix}")
    try:
        write(tmp)
        replace_checked(tmp, path, field)
    except OSError as exc:
        # the temporary name means nothing to the user: the error names the file asked for
        raise OSError(exc.errno, exc.strerror or str(exc), str(path)) from exc
    finally:
        if os.path.lexists(tmp):
            os.unlink(tmp)
    return path


def write_failure(field: str, exc: OSError) -> InputError:
    """A write that failed (a full disk, a directory made read-only meanwhile) as the error of
    the output ``field``: which file, why, and that nothing partial was left."""
    return InputError(field, f"could not write {exc.filename} ({exc.strerror or exc}); no partial file "
                             "is left: free space there or choose another place")
