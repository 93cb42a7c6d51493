"""Two concurrent writers to one ``--out``, with a concurrent reader (issue 18, acceptance 3).

Two ``periodic-ocp solve oscillator`` processes with different parameters (result A: the default
c_x = 4, result B: c_x = 5) write to the same ``--out`` path at the same time while a reader
thread loads that path in a loop with :meth:`RingResult.load`. Every read must be "not there yet"
(only before the first write), complete result A or complete result B, identical to a reference
solve; both writers exit 0 and no temporary file is left. The solves are tiny (N = 30, a start
near the cycle), yet a repetition is two process start-ups: 1.5 to 1.7 s on two idle cores, up to
7 s on busy ones. So the twenty repetitions of the acceptance criterion are marked ``slow``
(``python3 -m pytest -m slow``; 34 s idle) and the default suite runs three (about 5 s idle).

Result files are written to a temporary name unique to the writer and renamed over the target
(:func:`periodic_ocp.results.file_format._atomic_write`); a writer that ``np.savez``-es straight to the target
fails this test (the reader loads a truncated archive).
"""

from __future__ import annotations

import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import source_env

from periodic_ocp.errors import ResultFileError
from periodic_ocp.results.result import RingResult

# quick and converging (exit 0): N = 30 nodes from the ellipse through the cost wells
SOLVE = ("solve", "oscillator", "--N", "30", "--param", "guess=circle")
WRITERS = {"A": (), "B": ("--param", "c_x=5")}
C_X = {4.0: "A", 5.0: "B"}


def solver(tag: str, out: Path) -> subprocess.Popen:
    """Start ``periodic-ocp solve`` of result ``tag`` writing to ``out``."""
    env = source_env(OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1", MKL_NUM_THREADS="1")
    return subprocess.Popen([sys.executable, "-m", "periodic_ocp.cli", *SOLVE, *WRITERS[tag], "--out", str(out)],
                            env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def finish(proc: subprocess.Popen, timeout: float = 120) -> None:
    try:
        out, err = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, err = proc.communicate()
    assert proc.returncode == 0, (proc.returncode, out, err)


@pytest.fixture(scope="module")
def references(tmp_path_factory) -> dict:
    """Results A and B, each solved alone: what every concurrent read must equal."""
    root = tmp_path_factory.mktemp("references")
    procs = {tag: solver(tag, root / f"{tag}.npz") for tag in WRITERS}
    for proc in procs.values():
        finish(proc)
    refs = {tag: RingResult.load(root / f"{tag}.npz") for tag in WRITERS}
    assert all(r.converged for r in refs.values())
    assert not np.allclose(refs["A"].means, refs["B"].means)  # the reads can be told apart
    return refs


class Reader(threading.Thread):
    """Loads ``target`` in a loop until stopped: counts reads by what they were; any other
    outcome (an exception, a file that disappears after it was there, a result that is neither
    A nor B) is recorded in ``failures``."""

    def __init__(self, target: Path, references: dict):
        super().__init__(daemon=True)
        self.target, self.references = target, references
        self.stop = threading.Event()
        self.counts = {"missing": 0, "A": 0, "B": 0}
        self.failures: list = []

    def read_once(self) -> None:
        try:
            result = RingResult.load(self.target)
        except ResultFileError as exc:
            if "no such result file" in str(exc) and not (self.counts["A"] or self.counts["B"]):
                self.counts["missing"] += 1  # before the first write: wait a little, leaving
                time.sleep(0.0005)  # the cores to the writers' start-up
            else:
                self.failures.append(f"{exc.__class__.__name__}: {exc}")
            return
        except Exception as exc:  # noqa: BLE001 -- anything else is a failure to report
            self.failures.append(f"{exc.__class__.__name__}: {exc}")
            return
        tag = C_X.get(result.problem_params.get("c_x"))
        ref = self.references.get(tag)
        if ref is None or not (result.converged and result.means.shape == ref.means.shape
                               and np.allclose(result.means, ref.means, rtol=1e-9, atol=1e-12)
                               and np.allclose(result.gains, ref.gains, rtol=1e-9, atol=1e-12)):
            self.failures.append(f"a result that is neither A nor B: {result.problem_params}")
            return
        self.counts[tag] += 1

    def run(self) -> None:
        while not self.stop.is_set() and len(self.failures) < 20:
            self.read_once()


def two_writers_and_a_reader(root: Path, references: dict, repetitions: int) -> dict:
    """``repetitions`` rounds of two solver processes writing one fresh ``--out`` while a reader
    thread loads it; returns the reader's counts summed over the rounds."""
    totals = {"missing": 0, "A": 0, "B": 0}
    t0 = time.perf_counter()
    for rep in range(repetitions):
        folder = root / f"rep{rep}"
        folder.mkdir()
        target = folder / "shared.npz"
        reader = Reader(target, references)
        reader.start()
        writers = [solver(tag, target) for tag in WRITERS]
        try:
            for w in writers:
                finish(w)
        finally:
            for w in writers:
                if w.poll() is None:
                    w.kill()
                    w.wait()
            reader.stop.set()
            reader.join(timeout=30)
        reader.read_once()  # the file both left behind
        assert not reader.failures, (rep, reader.failures[:5])
        assert reader.counts["A"] + reader.counts["B"] >= 1
        assert sorted(p.name for p in folder.iterdir()) == ["shared.npz"]  # no temporary file left
        for k, v in reader.counts.items():
            totals[k] += v
    seconds = time.perf_counter() - t0
    print(f"{repetitions} repetitions in {seconds:.1f} s ({seconds / repetitions:.2f} s each); reads {totals}")
    return totals


def test_two_cli_writers_and_a_reader_3_times(references, tmp_path):
    """The default suite's version: three rounds."""
    totals = two_writers_and_a_reader(tmp_path, references, 3)
    assert totals["A"] + totals["B"] >= 3


@pytest.mark.slow
def test_two_cli_writers_and_a_reader_20_times(references, tmp_path):
    """Acceptance 3 as stated: twenty rounds."""
    totals = two_writers_and_a_reader(tmp_path, references, 20)
    assert totals["A"] + totals["B"] >= 20
