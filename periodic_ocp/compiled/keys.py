"""Where compiled libraries live and what names them: the cache directory, the compiler, the
serialisation key of a library and the provenance digest and record that find it without
serialising (:mod:`periodic_ocp.compiled.codegen` explains the scheme), and the compiler flags
of the two builds."""

from __future__ import annotations

import hashlib
import os
import re
import shutil
from pathlib import Path
from typing import Optional

import casadi as ca
import numpy as np

from .integrity import reject
from ..errors import InputError

# -O1: on the walker's exact edge Hessians (a 6.6 MB library) -O2 took 1174 s to compile against
# about 160 s, and evaluated no faster (60.4 against 54.1 ms for the 80 edges)
DEFAULT_FLAGS = ("-O1", "-fPIC", "-shared")
# The quick build of compile="background" (start_compile's quick_first), for libraries of at least
# QUICK_MIN_MB of C: on the walker's node libraries (one at a time, quiet machine) gcc -O0 took
# 7.3 s on node_first (2.5 MB) and 14.5 s on node_curvature_0 (4.7 MB) against 19.4 s and 53.0 s
# at -O1, and evaluated 2.3 and 3.7 times slower (16.1 against 6.9 ms, 44.5 against 12.0 ms, 80
# nodes), still 7 times faster than the virtual machine. Below 1 MB -O1 takes a few seconds and a
# second build would only add one. The optimised build then runs niced (OPTIMISED_NICE), so that
# the solve it serves keeps the cores.
QUICK_FLAGS = ("-O0", "-fPIC", "-shared")
QUICK_MIN_MB = 1.0
OPTIMISED_NICE = 10


def cache_dir() -> Path:
    return Path(os.environ.get("PERIODIC_OCP_CACHE", Path.home() / ".cache" / "periodic_ocp"))


def compiler() -> str:
    cc = os.environ.get("CC") or shutil.which("gcc") or shutil.which("cc") or shutil.which("clang")
    if not cc:
        raise InputError("compile", "no C compiler found (set CC, or install gcc); or build without compile=True")
    return cc


def function_key(f: ca.Function, flags=DEFAULT_FLAGS) -> str:
    return serialised_key(f.serialize(), flags)


def serialised_key(serialised: str, flags) -> str:
    """:func:`function_key` of a Function serialised once (one serialisation for two builds)."""
    h = hashlib.sha256()
    h.update(serialised.encode())
    h.update(" ".join((os.path.basename(compiler()),) + tuple(flags)).encode())
    h.update(ca.__version__.encode())
    return h.hexdigest()[:24]


def provenance(*parts) -> str:
    """A digest of what a Function is built from: strings, bytes, numbers, casadi Functions
    (serialised), numpy arrays, None; plus the casadi and numpy versions."""
    h = hashlib.sha256()
    for part in (ca.__version__, np.__version__) + parts:
        if isinstance(part, ca.Function):
            part = part.serialize()
        elif isinstance(part, np.ndarray):
            part = repr((part.dtype.str, part.shape)) + part.tobytes().hex()
        elif not isinstance(part, (str, bytes)):
            part = repr(part)
        h.update(part if isinstance(part, bytes) else part.encode())
        h.update(b"\0")
    return h.hexdigest()


def source_of(module_file: str) -> bytes:
    """The source text of a module (by its ``__file__``), for :func:`provenance`."""
    return Path(module_file).read_bytes()


_KEY = re.compile(r"[0-9a-f]{24}")


def record_path(directory: Path, f_name: str, provenance: str, flags) -> Path:
    """The provenance record of Function ``f_name`` built from ``provenance`` (a file under
    ``directory / "keys"`` holding its serialisation key)."""
    tag = hashlib.sha256(" ".join((provenance, f_name, os.path.basename(compiler()), *flags)).encode())
    return directory / "keys" / f"{f_name}_{tag.hexdigest()[:24]}"


def recorded_key(memo: Path, name: str, directory: Path) -> Optional[str]:
    """The key a provenance record holds, if the record and its library both exist; a record
    that is not a file of one key is discarded with a warning."""
    if not memo.exists():
        return None
    try:
        key = memo.read_bytes().decode("ascii").strip()
    except (OSError, UnicodeDecodeError):
        key = None
    if key is None or not _KEY.fullmatch(key):
        reject(memo, "is not a provenance record (one key of 24 hex digits)")
        return None
    return key if (directory / f"{name}_{key}.so").exists() else None
