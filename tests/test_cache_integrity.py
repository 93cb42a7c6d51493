"""A damaged compile cache never gives a wrong answer: the oscillator solved with --compile on a
cache whose libraries or records were replaced, damaged or made unusable gives the correct cost
with a warning; an interrupt during a compile stops at once and leaves nothing behind."""

import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from conftest import run_cli, source_env

COST = 14.204676910116795  # the default oscillator's cost, uncompiled


def solve_on_cache(cache, *args, cwd, env=None, timeout=300):
    """``periodic-ocp solve oscillator --compile --json ARGS`` on cache ``cache``, in a fresh process
    (a process keeps the libraries it loaded): (rc, payload, stderr)."""
    env = dict(os.environ if env is None else env, PERIODIC_OCP_CACHE=str(cache))
    proc = run_cli("solve", "oscillator", "--compile", "--json", *args, cwd=cwd, env=env, timeout=timeout)
    payload = json.loads(proc.stdout) if proc.returncode == 0 else None
    return proc.returncode, payload, proc.stderr


@pytest.fixture(scope="module")
def caches(tmp_path_factory):
    """Caches of the default oscillator (A), at c_x=5 (B) and with Gauss-Newton Hessians (G)."""
    root = tmp_path_factory.mktemp("caches")
    for name, args in (("A", ()), ("B", ("--param", "c_x=5")), ("G", ("--hessian", "gauss-newton"))):
        rc, payload, err = solve_on_cache(root / name, *args, cwd=root)
        assert rc == 0, err
        if name == "A":
            assert payload["cost"] == pytest.approx(COST, rel=1e-9)
    return root


def fresh(caches, tmp_path, name="A") -> Path:
    cache = tmp_path / "cache"
    shutil.copytree(caches / name, cache)
    return cache


def library(cache: Path, stem: str) -> Path:
    (lib,) = cache.glob(f"{stem}_*.so")
    return lib


def solves_correctly(cache, tmp_path, warning=True):
    rc, payload, err = solve_on_cache(cache, cwd=tmp_path)
    assert rc == 0, err
    assert payload["converged"] and payload["cost"] == pytest.approx(COST, rel=1e-9)
    if warning:
        assert "periodic_ocp cache:" in err, err
    assert "Traceback" not in err
    return err


def test_an_uncompiled_solve_gives_the_reference_cost(tmp_path):
    proc = run_cli("solve", "oscillator", "--json", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout)["cost"] == pytest.approx(COST, rel=1e-12)


def test_a_valid_cache_loads_without_a_warning(caches, tmp_path):
    err = solves_correctly(fresh(caches, tmp_path), tmp_path, warning=False)
    assert "compiling" not in err


@pytest.mark.parametrize("with_digest", [False, True])
def test_case1_another_problems_libraries_are_refused(caches, tmp_path, with_digest):
    """Case 1: B's (c_x=5) libraries copied over A's files of the same names, with or without
    their digest records: refused (digest, or the check), recompiled, the correct cost."""
    cache = fresh(caches, tmp_path)
    for stem in ("map150_edge_value", "edge_derivs"):
        src, dst = library(caches / "B", stem), library(cache, stem)
        shutil.copyfile(src, dst)
        if with_digest:
            shutil.copyfile(src.with_name(src.name + ".sha256"), dst.with_name(dst.name + ".sha256"))
    err = solves_correctly(cache, tmp_path)
    assert "edge_derivs" in err and list(cache.glob("*.rejected"))
    solves_correctly(cache, tmp_path, warning=False)  # repaired


@pytest.mark.parametrize("damage", ["truncate", "random", "text", "empty", "directory"])
def test_cases2_3_a_damaged_library_is_never_opened(caches, tmp_path, damage):
    """Case 2 (a truncated library: SIGBUS when mapped) and case 3 (random bytes, text, zero
    length; a directory in its place)."""
    cache = fresh(caches, tmp_path)
    lib = library(cache, "edge_derivs")
    if damage == "truncate":
        os.truncate(lib, 4000)
    elif damage == "random":
        lib.write_bytes(os.urandom(20000))
    elif damage == "text":
        lib.write_text("not a library\n")
    elif damage == "empty":
        lib.write_bytes(b"")
    else:
        lib.unlink()
        lib.mkdir()
    err = solves_correctly(cache, tmp_path)
    assert lib.name in err
    solves_correctly(cache, tmp_path, warning=False)


@pytest.mark.parametrize("damage", ["not-utf8", "garbage", "directory", "empty"])
def test_case3_a_damaged_provenance_record_is_discarded(caches, tmp_path, damage):
    cache = fresh(caches, tmp_path)
    (record,) = (cache / "keys").glob("edge_derivs_*")
    if damage == "not-utf8":
        record.write_bytes(b"\xff\xfe\x00\x81" * 10)
    elif damage == "garbage":
        record.write_text("../../etc/passwd\n")
    elif damage == "empty":
        record.write_text("")
    else:
        record.unlink()
        record.mkdir()
        (record / "x").write_text("x")
    err = solves_correctly(cache, tmp_path)
    assert record.name in err
    solves_correctly(cache, tmp_path, warning=False)


@pytest.mark.parametrize("with_digest", [False, True])
def test_case4_a_gauss_newton_library_in_the_exact_ones_place_is_refused(caches, tmp_path, with_digest):
    cache = fresh(caches, tmp_path)
    exact = library(cache, "edge_derivs")
    # G holds the exact edge derivatives too (a Gauss-Newton ring's exact derivatives): the other one
    (gn,) = [p for p in (caches / "G").glob("edge_derivs_*.so") if p.name != exact.name]
    shutil.copyfile(gn, exact)
    if with_digest:
        shutil.copyfile(gn.with_name(gn.name + ".sha256"), exact.with_name(exact.name + ".sha256"))
    err = solves_correctly(cache, tmp_path)
    assert exact.name in err


def test_case5_a_cache_that_is_a_file_evaluates_uncompiled(tmp_path):
    cache = tmp_path / "cache"
    cache.write_text("not a directory")
    err = solves_correctly(cache, tmp_path)
    assert "evaluating uncompiled" in err and cache.read_text() == "not a directory"


def test_case5_a_cache_below_a_file_evaluates_uncompiled(tmp_path):
    (tmp_path / "file").write_text("x")
    err = solves_correctly(tmp_path / "file" / "cache", tmp_path)
    assert "evaluating uncompiled" in err


@pytest.mark.skipif(hasattr(os, "geteuid") and os.geteuid() == 0, reason="root ignores permissions")
def test_case5_a_read_only_cache_evaluates_uncompiled(tmp_path):
    cache = tmp_path / "cache"
    cache.mkdir()
    cache.chmod(0o500)
    try:
        err = solves_correctly(cache, tmp_path)
    finally:
        cache.chmod(0o700)
    assert "evaluating uncompiled" in err and not list(cache.iterdir())


def rewrite_digest(lib: Path) -> None:
    """Record ``lib``'s present bytes as its digest: damage that the digest check cannot see."""
    import hashlib
    lib.with_name(lib.name + ".sha256").write_text(hashlib.sha256(lib.read_bytes()).hexdigest())


def test_redteam3_two_libraries_swapped_with_their_digests_are_rebuilt(caches, tmp_path):
    """Each file holds the other's Function (no symbol of its own name), each digest matches: both
    are moved aside and compiled anew, and the run after that loads the rebuilt ones quietly.
    Before, ``casadi.external`` raised ("Could not find any function/symbol"), in every later run."""
    cache = fresh(caches, tmp_path)
    a, b = library(cache, "node_value"), library(cache, "node_first")
    data_a, data_b = a.read_bytes(), b.read_bytes()
    a.write_bytes(data_b)
    b.write_bytes(data_a)
    rewrite_digest(a)
    rewrite_digest(b)
    err = solves_correctly(cache, tmp_path)
    assert "cannot be opened as node_value" in err and "cannot be opened as node_first" in err, err
    solves_correctly(cache, tmp_path, warning=False)


def test_redteam3_bytes_that_are_not_a_library_with_a_matching_digest_are_rebuilt(caches, tmp_path):
    cache = fresh(caches, tmp_path)
    lib = library(cache, "node_curvature")
    lib.write_bytes(b"\x7fELF but not really " * 100)
    rewrite_digest(lib)
    err = solves_correctly(cache, tmp_path)
    assert "cannot be opened as node_curvature" in err, err
    solves_correctly(cache, tmp_path, warning=False)


def test_redteam3_a_file_in_place_of_the_records_directory_is_moved_aside(caches, tmp_path):
    """Before: ``FileExistsError`` from writing the first provenance record."""
    cache = fresh(caches, tmp_path)
    shutil.rmtree(cache / "keys")
    (cache / "keys").write_text("not a directory")
    err = solves_correctly(cache, tmp_path)
    assert "keys is not a directory of provenance records" in err, err
    assert (cache / "keys").is_dir()
    solves_correctly(cache, tmp_path, warning=False)


def test_redteam4_a_compile_that_fails_for_a_full_disk_falls_back_to_uncompiled(tmp_path):
    """``--compile on`` where the compiler cannot write its output (a compiler that fails as gcc
    does on a full disk; a real full file system needs privileges a test does not have): the run
    solves uncompiled, with a warning naming each library, and nothing half-written is cached.
    Before: a RuntimeError traceback after the first library."""
    cc = tmp_path / "fullcc"
    cc.write_text("#!/bin/sh\necho 'fatal error: cannot write output: No space left on device' >&2\nexit 1\n")
    cc.chmod(0o755)
    cache = tmp_path / "cache"
    rc, payload, err = solve_on_cache(cache, cwd=tmp_path, env=dict(os.environ, CC=str(cc)))
    assert rc == 0, err
    assert payload["converged"] and payload["cost"] == pytest.approx(COST, rel=1e-9)
    assert "runs uncompiled: compiling it failed" in err and "No space left on device" in err, err
    assert "Traceback" not in err
    assert not list(cache.glob("*.so")) and not list(cache.glob(".*"))


def slow_compiler(tmp_path: Path) -> tuple[Path, Path]:
    """A compiler that records its pid in a marker file and then runs for a minute."""
    marker = tmp_path / "compiler.pid"
    cc = tmp_path / "slowcc"
    cc.write_text(f"#!/bin/sh\necho $$ > {marker}.tmp\nmv {marker}.tmp {marker}\nexec sleep 60\n")
    cc.chmod(0o755)
    return cc, marker


def compiling_cli(tmp_path, cache, tmp) -> tuple:
    """``periodic-ocp solve oscillator --compile`` in a session of its own, with ``cache`` and the
    temporary directory ``tmp`` (made here), returned once its (slow) compiler runs: ``(process,
    the compiler's pid file)``. The caller stops the process; it is killed here if it never gets
    that far."""
    cc, marker = slow_compiler(tmp_path)
    tmp.mkdir()
    env = source_env(PERIODIC_OCP_CACHE=str(cache), CC=str(cc), TMPDIR=str(tmp))
    # SIGINT at its default, whatever this process inherited: a shell's background job starts with
    # it ignored, and an ignored SIGINT is inherited through exec (the CLI would never see it)
    proc = subprocess.Popen([sys.executable, "-m", "periodic_ocp.cli", "solve", "oscillator", "--compile"],
                            cwd=tmp_path, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True, preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    deadline = time.monotonic() + 120
    while not marker.exists():
        if proc.poll() is not None or time.monotonic() > deadline:
            if proc.poll() is None:
                os.killpg(proc.pid, signal.SIGKILL)
            pytest.fail(f"the compile never started: {proc.communicate()}")
        time.sleep(0.05)
    return proc, marker


def running(pid: int, settle: float = 5.0) -> bool:
    """Whether process ``pid`` still runs ``settle`` seconds after it was killed: it exists and is
    not a zombie. A compiler killed with its worker (its parent) is an orphan until init reaps it,
    which a container's init may never do; a zombie runs nothing and holds nothing but its pid.
    A SIGKILL takes effect when the process is next scheduled, milliseconds on a loaded machine."""
    deadline = time.monotonic() + settle
    while _alive(pid) and time.monotonic() < deadline:
        time.sleep(0.01)
    return _alive(pid)


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().rsplit(")", 1)[1].split()[0] != "Z"
    except FileNotFoundError:
        return False
    except OSError:  # no /proc: ask the kernel
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return False
        return True


@pytest.mark.parametrize("to_group", [False, True])
def test_case10_an_interrupt_during_a_compile_stops_at_once_and_leaves_nothing(tmp_path, to_group):
    """SIGINT to the CLI (or to its process group, as a terminal's Ctrl-C) while its compiler
    runs: it exits within about a second, the compiler is gone, and no temporary directory
    and no cache entry is left."""
    cache, tmp = tmp_path / "cache", tmp_path / "tmp"
    proc, marker = compiling_cli(tmp_path, cache, tmp)
    try:
        compiler_pid = int(marker.read_text())
        time.sleep(0.3)
        t0 = time.monotonic()
        if to_group:
            os.killpg(proc.pid, signal.SIGINT)
        else:
            proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=30)
        seconds = time.monotonic() - t0
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    print(f"exit {proc.returncode} {seconds:.3f} s after SIGINT")
    assert seconds < 3.0, seconds  # about 1 s; slack for a loaded machine
    assert proc.returncode == 130, err
    assert not running(compiler_pid)
    assert not list(tmp.iterdir())
    left = [p for p in cache.rglob("*") if p.is_file()] if cache.exists() else []
    assert not left, left


def test_case10_an_interrupt_in_a_foreground_compile_kills_the_compiler(tmp_path, monkeypatch):
    """In process: KeyboardInterrupt while ``compiled`` waits for its own compiler."""
    import threading

    import casadi as ca

    from periodic_ocp.compiled import codegen
    cc, marker = slow_compiler(tmp_path)
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    monkeypatch.setenv("CC", str(cc))
    monkeypatch.setenv("TMPDIR", str(tmp))
    monkeypatch.setattr("tempfile.tempdir", None)
    x = ca.SX.sym("x", 2)
    f = ca.Function("interrupted", [x], [ca.sin(x)])

    def interrupt():
        while not marker.exists():
            time.sleep(0.02)
        os.kill(os.getpid(), signal.SIGINT)
    threading.Thread(target=interrupt, daemon=True).start()
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)  # even where it was inherited ignored
    t0 = time.monotonic()
    try:
        with pytest.raises(KeyboardInterrupt):
            codegen.compiled(f, directory=tmp_path / "cache")
    finally:
        signal.signal(signal.SIGINT, previous)
    assert time.monotonic() - t0 < 30
    assert not running(int(marker.read_text()))
    assert not list(tmp.iterdir()) and not list((tmp_path / "cache").iterdir())
    assert not codegen._PROCS and not codegen._TMPDIRS


def test_racing_writers_write_the_same_bytes(tmp_path, monkeypatch):
    """The compiler runs on relative names in its temporary directory, so two compiles of one
    Function give the same library bytes (and the digest of either holds for both)."""
    import casadi as ca

    from periodic_ocp.compiled import codegen
    monkeypatch.delenv("CC", raising=False)
    x = ca.SX.sym("x", 2)
    f = ca.Function("twice", [x], [ca.sin(x) * x[0]])
    digests = []
    for name in ("a", "b"):
        _, info = codegen.compiled(f, directory=tmp_path / name)
        digests.append(Path(info["path"] + ".sha256").read_text())
    assert digests[0] == digests[1]


def test_case5_an_unwritable_cache_gives_the_uncompiled_function(tmp_path, monkeypatch, caplog):
    """In process, with permissions simulated (root ignores them): the symbolic Function itself,
    flagged uncompiled, and one warning naming the directory."""
    import logging

    import casadi as ca

    from periodic_ocp.compiled import codegen, integrity, keys
    cache = tmp_path / "cache"
    cache.mkdir()
    monkeypatch.setattr(integrity.os, "access", lambda path, mode: False)
    x = ca.SX.sym("x", 2)
    f = ca.Function("unwritable", [x], [ca.sin(x)])
    with caplog.at_level(logging.WARNING, logger="periodic_ocp.codegen"):
        g, info = codegen.compiled(f, directory=cache, provenance=keys.provenance("unwritable"))
        assert not codegen.start_compile(f, directory=cache)
    assert g is f and info["uncompiled"] and not list(cache.iterdir())
    assert caplog.text.count(str(cache)) == 1 and "not writable" in caplog.text


# ---- kill -9 during a compile: the next process that compiles removes the build directory ------
def dead_pid() -> int:
    """The pid of a process that has ended and been reaped."""
    child = subprocess.Popen([sys.executable, "-c", "pass"])
    child.wait()
    with pytest.raises(ProcessLookupError):
        os.kill(child.pid, 0)
    return child.pid


def build_dir(root: Path, name: str, age: float = 0.0) -> Path:
    """A build directory with a file and a subdirectory in it, last changed ``age`` seconds ago."""
    d = root / name
    (d / "sub").mkdir(parents=True)
    (d / "f_0123.c").write_text("int x;\n")
    if age:
        t = time.time() - age
        os.utime(d, (t, t))
    return d


def test_the_sweep_removes_ended_processes_build_dirs_and_nothing_else(tmp_path):
    from periodic_ocp.compiled import codegen, tmpdirs
    day = 24 * 3600
    dead = dead_pid()
    sleeper = subprocess.Popen(["sleep", "60"])
    try:
        outside = tmp_path / "outside"
        outside.mkdir()
        (outside / "keep.txt").write_text("keep")
        root = tmp_path / "tmp"
        root.mkdir()
        stale = build_dir(root, f"periodic_ocp_cc_{dead}_ab_c1234")
        mine = build_dir(root, f"periodic_ocp_cc_{os.getpid()}_xyz98765", age=2 * day)  # ours: never
        running = build_dir(root, f"periodic_ocp_cc_{sleeper.pid}_run01234")  # a live compile elsewhere
        reused = build_dir(root, f"periodic_ocp_cc_{sleeper.pid}_old01234", age=3600)  # made before it ran
        legacy_new = build_dir(root, "periodic_ocp_cc_k3j4h5g6")  # an older version's name: by age
        legacy_old = build_dir(root, "periodic_ocp_cc_q1w2e3r4", age=2 * day)
        # an older version's 8 random characters that happen to read "<dead pid>_...": not a pid
        legacy_like = build_dir(root, f"periodic_ocp_cc_{dead}_{'a' * max(1, 7 - len(str(dead)))}")
        others = [build_dir(root, f"other_{dead}_ab_c1234"), build_dir(root, f"periodic_ocp_c_{dead}_x")]
        (root / f"periodic_ocp_cc_{dead}_file0000").write_text("a file, not a build directory")
        (root / f"periodic_ocp_cc_{dead}_link0000").symlink_to(outside, target_is_directory=True)
        removed = codegen.sweep_stale_tmpdirs(root)
        gone = {stale, legacy_old} | ({reused} if tmpdirs._process_start(sleeper.pid) is not None else set())
        assert set(removed) == gone
        assert not any(p.exists() for p in gone)
        for kept in (mine, running, legacy_new, legacy_like, *others):
            assert (kept / "f_0123.c").is_file(), kept
        if reused not in gone:  # no /proc: the owner cannot be told from a reused pid for a day
            assert (reused / "f_0123.c").is_file()
        assert (root / f"periodic_ocp_cc_{dead}_file0000").is_file()
        assert (root / f"periodic_ocp_cc_{dead}_link0000").is_symlink() and (outside / "keep.txt").is_file()
        assert codegen.sweep_stale_tmpdirs(tmp_path / "no_such_dir") == []
    finally:
        sleeper.kill()
        sleeper.wait()


def test_without_proc_a_running_pids_build_dir_is_stale_after_a_day(tmp_path, monkeypatch):
    """Where the process start time is unknown (no /proc), a running pid may be a reused one: its
    directory is kept for a day, then removed."""
    from periodic_ocp.compiled import codegen, tmpdirs
    monkeypatch.setattr(tmpdirs, "_process_start", lambda pid: None)
    sleeper = subprocess.Popen(["sleep", "60"])
    try:
        young = build_dir(tmp_path, f"periodic_ocp_cc_{sleeper.pid}_young123", age=3600)
        old = build_dir(tmp_path, f"periodic_ocp_cc_{sleeper.pid}_old12345", age=2 * 24 * 3600)
        assert codegen.sweep_stale_tmpdirs(tmp_path) == [old]
        assert young.is_dir() and not old.exists()
    finally:
        sleeper.kill()
        sleeper.wait()


def test_a_compile_sweeps_once_and_builds_in_a_directory_named_by_its_pid(tmp_path, monkeypatch):
    """The first compile of a process removes a killed process's build directory (and only the
    first); the compiler runs in ``periodic_ocp_cc_<pid>_...`` under $TMPDIR with TMPDIR set to
    that directory, so its own temporary files go with it."""
    import casadi as ca

    from periodic_ocp.compiled import codegen
    real = shutil.which("gcc") or shutil.which("cc")
    if real is None:
        pytest.skip("no C compiler")
    marker = tmp_path / "compiler.env"
    cc = tmp_path / "cc_spy"
    cc.write_text(f'#!/bin/sh\necho "$TMPDIR" >> {marker}\npwd >> {marker}\nexec {real} "$@"\n')
    cc.chmod(0o755)
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    monkeypatch.setenv("CC", str(cc))
    monkeypatch.setenv("TMPDIR", str(tmp))
    monkeypatch.setattr("tempfile.tempdir", None)
    monkeypatch.setattr(codegen, "_SWEPT", [False])
    stale = build_dir(tmp, f"periodic_ocp_cc_{dead_pid()}_ab_c1234")
    x = ca.SX.sym("x", 2)
    codegen.compiled(ca.Function("swept_first", [x], [ca.sin(x)]), directory=tmp_path / "cache")
    assert not stale.exists() and not list(tmp.iterdir())
    tmpdir, cwd = marker.read_text().split()
    assert tmpdir == cwd and Path(cwd).parent == tmp
    # the compiler ran in its worker's own directory, named for the worker's pid (now ended)
    worker = re.fullmatch(r"periodic_ocp_cc_([0-9]+)_[a-z0-9_]+", Path(cwd).name)
    assert worker and int(worker.group(1)) != os.getpid()
    stale = build_dir(tmp, f"periodic_ocp_cc_{dead_pid()}_de_f5678")
    codegen.compiled(ca.Function("swept_once", [x], [ca.cos(x)]), directory=tmp_path / "cache")
    assert [p.name for p in tmp.iterdir()] == [stale.name]  # once per process


def settle_workers(tmp_path, tmp, timeout: float = 30.0) -> None:
    """Wait until every compile worker of this test (a process whose command line names
    ``tmp_path``) has moved its C into its own build directory in ``tmp``, or has ended: a worker
    the CLI launched just before it was killed may not have yet."""
    def unsettled():
        pids = []
        for entry in Path("/proc").iterdir():
            try:
                cmdline = (entry / "cmdline").read_bytes().decode(errors="replace")
            except (OSError, ValueError):
                continue
            if "worker.py" in cmdline and str(tmp_path) in cmdline and entry.name.isdigit():
                pid = int(entry.name)
                if _alive(pid) and not any(tmp.glob(f"periodic_ocp_cc_{pid}_*/*.c")):
                    pids.append(pid)
        return pids
    deadline = time.monotonic() + timeout
    while unsettled():
        assert time.monotonic() < deadline, unsettled()
        time.sleep(0.05)


def test_kill_9_during_a_compile_leaves_a_directory_the_sweep_removes(tmp_path):
    """SIGKILL to the CLI while it compiles: its compile workers, in sessions of their own, go on
    (as after a normal exit in the background mode) in build directories named for their own
    pids; the CLI leaves its own, named for its pid. The sweep (the next compiling process's)
    removes the CLI's at once and a worker's only once that worker has ended."""
    from periodic_ocp.compiled import codegen
    tmp = tmp_path / "tmp"
    proc, marker = compiling_cli(tmp_path, tmp_path / "cache", tmp)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.communicate()
    settle_workers(tmp_path, tmp)
    left = sorted(tmp.iterdir())
    owners = {d: int(re.fullmatch(r"periodic_ocp_cc_([0-9]+)_[a-z0-9_]+", d.name).group(1)) for d in left}
    mine = [d for d in left if owners[d] == proc.pid]
    workers = sorted({pid for pid in owners.values() if pid != proc.pid})
    assert mine and workers, left
    assert any(list(d.glob("*.c")) for d in left if owners[d] in workers)  # each worker took its C along
    assert sorted(codegen.sweep_stale_tmpdirs(tmp)) == mine  # the workers still run
    for pid in workers:
        os.killpg(pid, signal.SIGKILL)
    deadline = time.monotonic() + 30
    while any(running(pid) for pid in workers) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert sorted(codegen.sweep_stale_tmpdirs(tmp)) == sorted(d for d in left if owners[d] in workers)
    assert not list(tmp.iterdir())
