"""One library's compile and install, in a process of its own: ``python .../compiled/worker.py SPEC``.

Why a process: a compile started in the background (``compile="background"``) must outlive the
solve that started it. A first run of the walker finishes its solve in the virtual machine while
its largest libraries still compile; the process then exits at once, and the compiles finish and
land in the cache for the next run, instead of holding the exit for minutes or being thrown away.
The worker runs in a session of its own, so a terminal's Ctrl-C reaches only the process that
started it, which kills its workers itself (:func:`periodic_ocp.compiled.codegen.cancel_compiles`).

``SPEC`` is a JSON object: ``src`` (the generated C file, moved here into a build directory of
this process's own, ``TMP_PREFIX<pid>_<random>``, so that no other process's sweep takes it while
it runs), ``lib`` (the library's path in the cache), ``memo`` (the provenance record to write, or
null), ``key``, ``compiler``, ``flags``, ``tmp_prefix`` and ``nice`` (a niceness increment for
this process and its compiler, 0 for none). The compiler runs in the build directory on relative
names, its own temporary files there too (``TMPDIR``). The library is copied next to its target,
its digest recorded, and renamed into place, so no one ever sees a half-written library. The build
holds the library's lock (:func:`periodic_ocp.compiled.integrity.build_lock`): a worker that finds
another process building the same library waits for it and then uses its library, compiling
nothing. Exit status 0 when the library is in place, with ``compiled`` or ``reused`` on stdout;
otherwise 1, the compiler's message on stderr.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

if __package__:
    from .integrity import build_lock, log_compile, trusted, write_digest, write_record
else:  # run by path, as compiles run it: importing the package first would cost a second or two
    from integrity import build_lock, log_compile, trusted, write_digest, write_record


def lower_priority(nice: int) -> None:
    """Lower this process's priority (and its compiler's) by ``nice``. Under Linux's autogroup
    scheduling the worker's session (its own, see the module docstring) is a group of its own,
    weighted against the solve's group by the group's niceness, not the process's: that is set
    too, where the kernel has it (``/proc/self/autogroup``)."""
    os.nice(nice)
    try:
        with open("/proc/self/autogroup", "w") as group:
            group.write(str(nice))
    except OSError:  # no autogroup scheduling here: the process niceness is what counts
        pass


def build(spec: dict) -> str:
    """Compile ``spec["src"]`` into ``spec["lib"]`` and record it (module docstring), holding the
    library's build lock; ``"reused"`` when another process built it while this one waited for
    the lock (nothing compiled), else ``"compiled"``. Raises RuntimeError with the compiler's
    message when it fails."""
    src, lib = Path(spec["src"]), Path(spec["lib"])
    if spec.get("nice"):
        lower_priority(int(spec["nice"]))
    tmp = tempfile.mkdtemp(prefix=f"{spec['tmp_prefix']}{os.getpid()}_")
    try:
        os.replace(src, Path(tmp) / src.name)
        with build_lock(lib):
            if trusted(lib):
                outcome = "reused"
            else:
                _compile(spec, Path(tmp) / src.name, lib)
                log_compile(lib)
                outcome = "compiled"
            if spec.get("memo"):
                write_record(Path(spec["memo"]), spec["key"])
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return outcome


def _compile(spec: dict, src: Path, lib: Path) -> None:
    """Run the compiler on ``src`` in its directory and install the library at ``lib``: its digest
    recorded first, then the library renamed into place."""
    tmp = src.parent
    out = tmp / lib.name
    cmd = [spec["compiler"], *spec["flags"], src.name, "-o", out.name, "-lm"]
    proc = subprocess.run(cmd, cwd=tmp, capture_output=True, text=True,
                          env=dict(os.environ, TMPDIR=os.path.abspath(tmp)))
    if proc.returncode != 0:
        raise RuntimeError(proc.stderr[-2000:])
    staged = lib.parent / f".{lib.name}.{os.getpid()}.tmp"
    try:
        shutil.copyfile(out, staged)
        write_digest(staged, lib)
        os.replace(staged, lib)
    finally:
        if staged.exists():
            staged.unlink()


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    try:
        print(build(json.loads(argv[0])))  # the parent reads whether it compiled
    except Exception as exc:  # the parent reads the message; the cache holds nothing of it
        print(exc, file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
