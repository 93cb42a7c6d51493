"""C code generation for CasADi Functions, compiled once and cached on disk.

The ring's per-edge Functions of a large model (the walker's rigid-body dynamics, contacts and
their exact Hessians) run far faster compiled than in CasADi's virtual machine. A compiled
library is keyed by the SHA-256 of the Function's serialisation (which fixes its expression
graph, hence the problem and every option that shaped it) and of the compiler command, so a
second run with the same problem loads the library without compiling, and any change to the
problem compiles anew. The cache lives in ``$PERIODIC_OCP_CACHE`` or ``~/.cache/periodic_ocp``.
"""

from __future__ import annotations

import hashlib
import logging
import os
import shutil
import subprocess
import tempfile
import time
from pathlib import Path
from typing import Optional

import casadi as ca

from .errors import InputError

log = logging.getLogger("periodic_ocp")

DEFAULT_FLAGS = ("-O1", "-fPIC", "-shared")


def cache_dir() -> Path:
    return Path(os.environ.get("PERIODIC_OCP_CACHE", Path.home() / ".cache" / "periodic_ocp"))


def compiler() -> str:
    cc = os.environ.get("CC") or shutil.which("gcc") or shutil.which("cc") or shutil.which("clang")
    if not cc:
        raise InputError("compile", "no C compiler found (set CC, or install gcc); or build without compile=True")
    return cc


def function_key(f: ca.Function, flags=DEFAULT_FLAGS) -> str:
    h = hashlib.sha256()
    h.update(f.serialize().encode())
    h.update(" ".join((os.path.basename(compiler()),) + tuple(flags)).encode())
    h.update(ca.__version__.encode())
    return h.hexdigest()[:24]


def compiled(f: ca.Function, flags=DEFAULT_FLAGS, directory: Optional[Path] = None) -> tuple[ca.Function, dict]:
    """``f`` as a compiled external Function, from the cache when possible.

    Returns ``(function, info)`` with ``info = {"key", "path", "cached", "compile_seconds"}``.
    """
    directory = Path(directory) if directory is not None else cache_dir()
    directory.mkdir(parents=True, exist_ok=True)
    key = function_key(f, flags)
    lib = directory / f"{f.name()}_{key}.so"
    info = {"key": key, "path": str(lib), "cached": lib.exists(), "compile_seconds": 0.0}
    if not lib.exists():
        t0 = time.perf_counter()
        with tempfile.TemporaryDirectory() as tmp:
            src = f"{f.name()}_{key}.c"
            gen = ca.CodeGenerator(src, {"with_header": False})
            gen.add(f)
            cwd = os.getcwd()
            try:
                os.chdir(tmp)
                gen.generate()
            finally:
                os.chdir(cwd)
            out = Path(tmp) / lib.name
            cmd = [compiler(), *flags, str(Path(tmp) / src), "-o", str(out), "-lm"]
            log.info("compiling %s (%s)", f.name(), " ".join(cmd))
            proc = subprocess.run(cmd, capture_output=True, text=True)
            if proc.returncode != 0:
                raise RuntimeError(f"compiling {f.name()} failed:\n{proc.stderr[-2000:]}")
            # rename into place: another process never sees a half-written library
            tmp_lib = directory / f".{lib.name}.{os.getpid()}.tmp"
            shutil.copyfile(out, tmp_lib)
            os.replace(tmp_lib, lib)
        info["compile_seconds"] = time.perf_counter() - t0
    return ca.external(f.name(), str(lib)), info
