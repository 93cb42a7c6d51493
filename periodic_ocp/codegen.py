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
random input (:func:`_agrees`, milliseconds); otherwise the full key is computed as before.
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

# its own logger: the command line shows compile notices without -v (a first run of the walker
# compiles for about 12 minutes, silent otherwise), and the Newton tables only with it
log = logging.getLogger("periodic_ocp.codegen")

# -O1: on the walker's exact edge Hessians (a 6.6 MB library) -O2 took 1174 s to compile against
# about 160 s, and evaluated no faster (60.4 against 54.1 ms for the 80 edges, 2026-12-15)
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


def provenance(*parts) -> str:
    """A digest of what a Function is built from: strings, bytes, numbers, casadi Functions
    (serialised), numpy arrays, None; plus the casadi and numpy versions."""
    import numpy as np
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


def _agrees(f: ca.Function, g: ca.Function, seed: int = 0) -> bool:
    """Whether ``g`` (a loaded library) computes ``f`` at one seeded random input in (0.05, 0.5)
    per entry (positive: steps and noise floors are inputs too): every output equal to 1e-8
    relative, non-finite entries in the same places."""
    import numpy as np
    if (f.n_in(), f.n_out()) != (g.n_in(), g.n_out()):
        return False
    rng = np.random.default_rng(seed)
    args = []
    for i in range(f.n_in()):
        if f.sparsity_in(i).shape != g.sparsity_in(i).shape:
            return False
        args.append(rng.uniform(0.05, 0.5, f.sparsity_in(i).shape))
    a, b = f(*args), g(*args)
    a, b = (a,) if f.n_out() == 1 else a, (b,) if g.n_out() == 1 else b
    for u, v in zip(a, b):
        u, v = np.asarray(ca.DM(u)), np.asarray(ca.DM(v))
        if u.shape != v.shape or not np.array_equal(np.isfinite(u), np.isfinite(v)):
            return False
        ok = np.isfinite(u)
        scale = np.abs(u[ok]).max() if ok.any() else 0.0
        if not np.allclose(u[ok], v[ok], rtol=1e-8, atol=1e-8 * scale):
            return False
    return True


def compiled(f: ca.Function, flags=DEFAULT_FLAGS, directory: Optional[Path] = None,
             provenance: Optional[str] = None) -> tuple[ca.Function, dict]:
    """``f`` as a compiled external Function, from the cache when possible.

    ``provenance``: a :func:`provenance` digest of what ``f`` is built from, to find its key
    without serialising ``f`` (module docstring). Returns ``(function, info)`` with
    ``info = {"key", "path", "cached", "compile_seconds", "key_from"}`` (``key_from``:
    ``"provenance"`` or ``"serialisation"``).
    """
    directory = Path(directory) if directory is not None else cache_dir()
    directory.mkdir(parents=True, exist_ok=True)
    memo = None
    if provenance is not None:
        tag = hashlib.sha256(" ".join((provenance, f.name(), os.path.basename(compiler()), *flags)).encode())
        memo = directory / "keys" / f"{f.name()}_{tag.hexdigest()[:24]}"
        if memo.exists():
            key = memo.read_text().strip()
            lib = directory / f"{f.name()}_{key}.so"
            if lib.exists():
                g = ca.external(f.name(), str(lib))
                if _agrees(f, g):
                    return g, {"key": key, "path": str(lib), "cached": True, "compile_seconds": 0.0,
                               "key_from": "provenance"}
                log.warning("the library recorded for %s does not compute it; taking the full key", f.name())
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
            size_mb = (Path(tmp) / src).stat().st_size / 1e6
            log.info("compiling %s (%.1f MB of C; once, then cached in %s) ...", f.name(), size_mb, directory)
            log.debug("%s", " ".join(cmd))
            proc = subprocess.run(cmd, capture_output=True, text=True)
            if proc.returncode != 0:
                raise RuntimeError(f"compiling {f.name()} failed:\n{proc.stderr[-2000:]}")
            # rename into place: another process never sees a half-written library
            tmp_lib = directory / f".{lib.name}.{os.getpid()}.tmp"
            shutil.copyfile(out, tmp_lib)
            os.replace(tmp_lib, lib)
        info["compile_seconds"] = time.perf_counter() - t0
        log.info("compiled %s in %.1f s", f.name(), info["compile_seconds"])
    info["key_from"] = "serialisation"
    if memo is not None:  # written into place, like the library
        memo.parent.mkdir(exist_ok=True)
        tmp_memo = memo.parent / f".{memo.name}.{os.getpid()}.tmp"
        tmp_memo.write_text(key)
        os.replace(tmp_memo, memo)
    return ca.external(f.name(), str(lib)), info
