"""One compile of each library across processes that share a cache directory: the build lock
(``periodic_ocp.compiled.integrity.build_lock``), real processes and a real compiler."""

import json
import os
import signal
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

import pytest

from conftest import source_env

from periodic_ocp.compiled.integrity import build_lock, lock_path, locked_elsewhere


def counting_compiler(tmp_path: Path) -> tuple[Path, Path]:
    """gcc behind a script that logs the C file of each call and waits a second first, so that
    two processes started together overlap on every library."""
    log = tmp_path / "compiles.log"
    cc = tmp_path / "countcc"
    gcc = subprocess.run(["sh", "-c", "command -v gcc || command -v cc"], capture_output=True, text=True).stdout.strip()
    cc.write_text(f'#!/bin/sh\nfor a in "$@"; do case "$a" in *.c) echo "$a" >> {log};; esac; done\n'
                  f'sleep 1\nexec {gcc} "$@"\n')
    cc.chmod(0o755)
    return cc, log


def test_two_processes_on_an_empty_cache_compile_each_library_once(tmp_path):
    """Both solve with every library compiled (``--compile on``); without the lock each process
    compiled what the other was compiling (12 compiles of the 6 libraries here, measured)."""
    cc, log = counting_compiler(tmp_path)
    env = source_env(PERIODIC_OCP_CACHE=str(tmp_path / "cache"), CC=str(cc))
    procs = [subprocess.Popen([sys.executable, "-m", "periodic_ocp.cli", "solve", "oscillator", "--compile", "on",
                               "--json"], cwd=tmp_path, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                              text=True) for _ in range(2)]
    outs = [p.communicate(timeout=300) for p in procs]
    for p, (out, err) in zip(procs, outs):
        assert p.returncode == 0, err
    compiles = Counter(Path(line).name for line in log.read_text().split())
    print(dict(compiles))
    assert len(compiles) == 6 and set(compiles.values()) == {1}, compiles
    costs = [json.loads(out)["cost"] for out, _ in outs]
    assert costs[0] == costs[1]
    assert not list((tmp_path / "cache").glob("*.lock"))  # each holder removed its lock file


def test_a_lock_held_by_a_killed_process_is_released(tmp_path):
    """``kill -9`` of the holder: the kernel drops its flock, and the next build gets the lock at
    once (no stale lock blocks a later run)."""
    lib = tmp_path / "f_0123.so"
    holder = subprocess.Popen([sys.executable, "-c",
                               "import sys, time; from pathlib import Path\n"
                               "from periodic_ocp.compiled.integrity import build_lock\n"
                               f"with build_lock(Path({str(lib)!r})):\n"
                               "    print('held', flush=True); time.sleep(120)"],
                              env=source_env(), stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "held"
        assert locked_elsewhere(lib)
        os.kill(holder.pid, signal.SIGKILL)
        holder.wait(timeout=30)
        t0 = time.monotonic()
        with build_lock(lib):
            waited = time.monotonic() - t0
            assert lock_path(lib).exists()
        assert waited < 2.0, waited
        assert not lock_path(lib).exists()
    finally:
        if holder.poll() is None:
            holder.kill()


def test_a_second_build_waits_for_the_first_and_uses_its_library(tmp_path):
    """The worker itself, twice on one library: the second holds off while the first holds the
    lock, then finds the library in place and compiles nothing."""
    import threading

    from periodic_ocp.compiled import worker
    from periodic_ocp.compiled.tmpdirs import TMP_PREFIX
    lib = tmp_path / "twice_0123.so"
    cc, log = counting_compiler(tmp_path)

    def spec(i):
        src = tmp_path / f"twice_{i}.c"
        src.write_text("double twice(double x) { return 2 * x; }\n")
        return {"src": str(src), "lib": str(lib), "memo": None, "key": "0123", "compiler": str(cc),
                "flags": ["-O1", "-fPIC", "-shared"], "tmp_prefix": TMP_PREFIX, "nice": 0}
    outcomes = []
    with build_lock(lib):
        threads = [threading.Thread(target=lambda i=i: outcomes.append(worker.build(spec(i)))) for i in range(2)]
        for t in threads:
            t.start()
        time.sleep(0.5)
        assert not outcomes and not log.exists()  # both wait for this holder
    for t in threads:
        t.join(timeout=60)
    assert sorted(outcomes) == ["compiled", "reused"]
    assert len(log.read_text().split()) == 1 and lib.exists()
