"""Studies of many solves on Dask (sweeps, multistarts): a real two-worker LocalCluster of
processes, against the in-process serial path.

Checked: a chained sweep gives the same points to the last digit on one process and on two
workers; each point starts from its neighbour toward the anchor, and after a failed point from
the last converged one; a multistart groups its starts into the problem's distinct cycles (the
double pendulum's two, as docs/rotation.md reports them); a study stopped by Ctrl-C and resumed,
and one whose worker is killed with SIGKILL mid-study, give the table of an undisturbed run, the
resumed one recomputing no finished task; two workers on an empty cache compile each library
once; bad input is refused before any work, with nothing written.
"""

import json
import signal
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from distributed import Client, LocalCluster

from conftest import run_cli, source_env
from periodic_ocp.cluster import engine as engine_module
from periodic_ocp.cluster.store import read_table, study_progress
from periodic_ocp.compiled.integrity import compile_log
from periodic_ocp.studies.multistart import multistart
from periodic_ocp.studies.sweep import sweep

# the oscillator with its cost weight c_x a runtime parameter; at c_x = 5 exactly the cost is
# NaN, so that point's solve fails while its neighbours converge
GAIN_OSCILLATOR = textwrap.dedent('''
    import casadi as ca
    import numpy as np
    from periodic_ocp import problem_from_expressions

    def make_problem(c_x: float = 4.0, N: int = 150):
        x, theta = ca.SX.sym("x", 2), ca.SX.sym("theta", 1)
        drift = ca.vertcat(x[1], -(x[0] ** 3 + x[1] ** 3) / 6)
        cost = theta[0] * (1 - ca.exp(-(x[1] - 2) ** 2) - ca.exp(-(x[1] + 2) ** 2))
        cost = cost + ca.if_else(theta[0] == 5.0, np.nan, 0.0)

        def guess(N, period, rng):
            phase = 2 * np.pi * np.arange(N) / N
            ring = np.column_stack([2 * period / (2 * np.pi) * np.sin(phase), 2 * np.cos(phase)])
            return ring + 0.2 * rng.standard_normal((N, 2))

        return problem_from_expressions("gain_oscillator", x, drift, ca.DM([[0.0], [1.0]]), cost, theta=theta,
                                        runtime_params=dict(c_x=c_x), state_names=("x1", "x2"), sigma=0.5,
                                        N=N, period=7.5, initial_guess=guess)
''')
VALUES = [3.0, 3.5, 4.0, 4.5, 5.0, 5.5]


@pytest.fixture(scope="module")
def problem_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("studies") / "gain_oscillator.py"
    path.write_text(GAIN_OSCILLATOR)
    return path


@pytest.fixture(scope="module")
def cluster():
    """A running two-worker LocalCluster of processes (the 'running cluster' path: a scheduler
    address), shared by the module's studies."""
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=":0") as c, \
            Client(c) as client:
        yield c, client


def test_a_chained_sweep_is_the_same_on_two_workers_and_in_process(problem_file, cluster, tmp_path):
    serial = sweep(str(problem_file), {"c_x": VALUES}, chain="c_x", workers=1, progress=False)
    parallel = sweep(str(problem_file), {"c_x": VALUES}, chain="c_x", scheduler=cluster[0].scheduler_address,
                     out=tmp_path / "sweep", progress=False)
    assert parallel.engine == "cluster" and parallel.workers == 2
    assert [r["c_x"] for r in serial.rows] == VALUES
    for a, b in zip(serial.rows, parallel.rows):  # costs, iterations, statuses, starts: to the last digit
        assert json.dumps(a) == json.dumps(b)  # (as text: the failed point's cost is NaN)
    for k, r in serial.results.items():
        assert np.array_equal(r.means, parallel.results[k].means)
        assert np.array_equal(r.gains, parallel.results[k].gains)
    by_value = {r["c_x"]: r for r in serial.rows}
    key_of = {v: r["key"] for v, r in by_value.items()}
    # the anchor is the grid value nearest the problem's own c_x (4.0): cold; the rest walk outward
    assert by_value[4.0]["start"] == "cold"
    assert by_value[3.5]["start"] == key_of[4.0] and by_value[3.0]["start"] == key_of[3.5]
    assert by_value[4.5]["start"] == key_of[4.0]
    # c_x = 5 fails (its cost is NaN) and is recorded as failed; 5.5 starts from 4.5, the last converged
    assert not by_value[5.0]["converged"] and by_value[5.0]["status"] != "converged"
    assert by_value[5.5]["start"] == key_of[4.5] and by_value[5.5]["converged"]
    assert serial.status == "incomplete"
    table = read_table(tmp_path / "sweep")
    assert list(table["c_x"]) == VALUES and list(table["converged"]) == [r["converged"] for r in serial.rows]
    csv = pd.read_csv(tmp_path / "sweep" / "study.csv")
    assert np.allclose(csv["cost"], table["cost"], rtol=1e-15, atol=0, equal_nan=True)


def test_the_default_engine_is_a_local_cluster_it_starts_and_closes(problem_file, capsys):
    before = {p.pid for p in _children()}
    study = sweep(str(problem_file), {"c_x": [3.5, 4.0]}, workers=2, progress=False)
    assert study.engine == "local cluster" and study.workers == 2
    assert "dashboard http://" in capsys.readouterr().out
    time.sleep(0.5)
    assert {p.pid for p in _children()} <= before  # its worker processes are gone


def _children():
    import psutil

    return psutil.Process().children(recursive=True)


def test_the_double_pendulums_multistart_finds_its_two_cycles(cluster, tmp_path):
    study = multistart("double_pendulum", 10, scheduler=cluster[0].scheduler_address, out=tmp_path / "ms",
                       progress=False)
    cycles = study.extra["cycles"]
    # docs/rotation.md, "Seeded starts": seeds 0 and 2 folded (10.285736), 1 and 3-9 straight (11.185051)
    assert [c["seeds"] for c in cycles] == [[0, 2], [1, 3, 4, 5, 6, 7, 8, 9]]
    assert [round(c["cost"], 6) for c in cycles] == [10.285736, 11.185051]
    assert all(c["stable"] and c["largest_multiplier"] < 1 for c in cycles)
    assert [r["cycle"] for r in study.rows] == [0, 1, 0, 1, 1, 1, 1, 1, 1, 1]
    saved = read_table(tmp_path / "ms" / "cycles.parquet")
    assert saved["count"].tolist() == [2, 8]
    serial = multistart("double_pendulum", seeds=[0, 1, 2], workers=1, progress=False)
    for seed in (0, 1, 2):
        assert serial.rows[seed]["cost"] == study.rows[seed]["cost"]


def test_ctrl_c_then_resume_gives_the_undisturbed_table_recomputing_nothing_done(problem_file, tmp_path):
    whole = tmp_path / "whole"
    run = run_cli("sweep", problem_file, "--param", "c_x=3.0:4.5:25", "--chain", "c_x",
                  "--workers", "1", "--out", whole, "--no-figure", "--no-progress")
    assert run.returncode == 0, run.stderr
    stopped = tmp_path / "stopped"
    args = [sys.executable, "-m", "periodic_ocp.cli", "sweep", str(problem_file), "--param", "c_x=3.0:4.5:25",
            "--chain", "c_x", "--workers", "1", "--out", str(stopped), "--no-figure",
            "--no-progress"]
    proc = subprocess.Popen(args, env=source_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 120
    while len(list((stopped / "tasks").glob("*.json"))) < 2 and time.time() < deadline and proc.poll() is None:
        time.sleep(0.02)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    done = len(list((stopped / "tasks").glob("*.json")))
    assert 2 <= done < 25
    resumed = run_cli("sweep", problem_file, "--param", "c_x=3.0:4.5:25", "--chain", "c_x",
                      "--workers", "1", "--out", stopped, "--resume", "--no-figure", "--no-progress")
    assert resumed.returncode == 0, resumed.stderr
    assert study_progress(stopped) == dict(tasks=25, computed=25 - done, reused=done)
    pd.testing.assert_frame_equal(read_table(stopped), read_table(whole))  # every column: no clock time in it


def _worker_processes():
    """The Dask worker processes this process's local cluster spawned."""
    return [p for p in _children() if "spawn_main" in " ".join(p.cmdline())]


def test_a_worker_killed_mid_study_has_its_task_rerun_and_the_table_is_the_same(tmp_path):
    reference = multistart("double_pendulum", 8, workers=1, progress=False, stability=False)
    killed = []

    def kill_one():  # a worker dies with its task running (after the first starts have landed)
        while len(list((tmp_path / "ms" / "tasks").glob("start*.json"))) < 2:
            time.sleep(0.005)
        victim = _worker_processes()[0]
        victim.send_signal(signal.SIGKILL)
        killed.append(victim.pid)

    killer = threading.Thread(target=kill_one, daemon=True)
    killer.start()
    study = multistart("double_pendulum", 8, workers=2, out=tmp_path / "ms", progress=False, stability=False)
    killer.join(timeout=5)
    assert killed, "no worker was killed: the study ended first"
    assert study.status == "complete" and study.computed == 8
    assert [r["cost"] for r in study.rows] == [r["cost"] for r in reference.rows]
    assert [r["cycle"] for r in study.rows] == [r["cycle"] for r in reference.rows]


def test_two_workers_on_an_empty_cache_compile_each_library_once(problem_file, tmp_path, monkeypatch):
    cache = tmp_path / "cache"
    monkeypatch.setenv("PERIODIC_OCP_CACHE", str(cache))  # the workers inherit it
    study = sweep(str(problem_file), {"c_x": [3.5, 4.0, 4.5]}, seeds=[0, 1], options=dict(compile="on"),
                  workers=2, progress=False)
    assert study.complete and len(study.rows) == 6
    log = compile_log(cache)
    libraries = [entry["library"] for entry in log]
    assert libraries, "nothing was compiled: the test did not exercise the cache"
    assert len(libraries) == len(set(libraries)), f"a library was compiled twice: {libraries}"
    assert len({entry["pid"] for entry in log}) >= 1


def test_bad_input_is_refused_before_any_work_with_nothing_written(problem_file, tmp_path, monkeypatch):
    out = tmp_path / "never"
    unknown = run_cli("sweep", problem_file, "--param", "speed=1:2:3", "--out", out, "--workers", "1")
    assert unknown.returncode == 2 and "speed" in unknown.stderr and "c_x" in unknown.stderr
    empty = run_cli("sweep", problem_file, "--param", "c_x=1:2:0", "--out", out, "--workers", "1")
    assert empty.returncode == 2 and "K must be >= 1" in empty.stderr
    chain = run_cli("sweep", problem_file, "--param", "c_x=1:2:3", "--chain", "k", "--out", out, "--workers", "1")
    assert chain.returncode == 2 and "chain" in chain.stderr
    monkeypatch.setattr(engine_module, "CONNECT_SECONDS", 1.0)
    nobody = run_cli("multistart", "oscillator", "--starts", "2", "--scheduler", "tcp://127.0.0.1:9", "--out", out)
    assert nobody.returncode == 2 and "scheduler" in nobody.stderr and "no Dask scheduler answers" in nobody.stderr
    both = run_cli("multistart", "oscillator", "--workers", "2", "--scheduler", "tcp://127.0.0.1:9", "--out", out)
    assert both.returncode == 2 and "workers" in both.stderr
    assert not out.exists()
    (tmp_path / "used").mkdir()
    (tmp_path / "used" / "x").write_text("")
    busy = run_cli("multistart", "oscillator", "--starts", "2", "--workers", "1", "--out", tmp_path / "used")
    assert busy.returncode == 2 and "--resume" in busy.stderr
    nothing = run_cli("multistart", "oscillator", "--starts", "2", "--workers", "1", "--out", tmp_path / "n2",
                      "--resume")
    assert nothing.returncode == 2 and "no study to resume" in nothing.stderr


def test_resume_with_other_settings_is_refused(problem_file, tmp_path):
    out = tmp_path / "s"
    first = run_cli("sweep", problem_file, "--param", "c_x=3.5,4.0", "--workers", "1", "--out", out, "--no-figure")
    assert first.returncode == 0, first.stderr
    other = run_cli("sweep", problem_file, "--param", "c_x=3.5,4.5", "--workers", "1", "--out", out, "--resume")
    assert other.returncode == 2 and "params" in other.stderr and "4.5" in other.stderr
    again = run_cli("sweep", problem_file, "--param", "c_x=3.5,4.0", "--workers", "1", "--out", out, "--resume",
                    "--json")
    assert again.returncode == 0
    payload = json.loads(again.stdout)
    assert payload["computed"] == 0 and payload["reused"] == 2 and Path(payload["files"][0]).exists()
