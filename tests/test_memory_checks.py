"""Memory-heavy inputs are refused before the work starts, within ``PERIODIC_OCP_MEMORY_LIMIT``:
many rollouts, a large ring, a long receding horizon, a result file declaring large arrays."""

from __future__ import annotations

import tracemalloc
import zipfile

import numpy as np
import pytest
from conftest import bad_input, run_cli

from periodic_ocp.control.factory import make_policy
from periodic_ocp.errors import InputError, ResultFileError
from periodic_ocp.memory import LIMIT_ENV
from periodic_ocp.problem.loading import available_problems, load
from periodic_ocp.results.result import RingResult
from periodic_ocp.simulation.simulate import simulate
from periodic_ocp.solver.pipeline import resolve_options


@pytest.fixture(scope="module")
def result_file(oscillator_result, tmp_path_factory):
    """The session's oscillator result (N = 150) saved to a file."""
    path = tmp_path_factory.mktemp("memory") / "osc.npz"
    oscillator_result.save(path)
    return path


def _peak_bytes(run) -> tuple[object, int]:
    """``run()``'s return value and the peak of the Python and numpy allocations it made."""
    tracemalloc.start()
    try:
        out = run()
        return out, tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()


# ---- rollouts ----------------------------------------------------------------------------------
def test_rollouts_beyond_the_limit_are_refused_and_a_few_still_run(result_file, monkeypatch):
    monkeypatch.setenv(LIMIT_ENV, "20M")
    bad_input(run_cli("simulate", result_file, "--rollouts", "20000", "--steps", "2"),
              "rollouts", "20000 rollouts", "needs about", "available")
    proc = run_cli("simulate", result_file, "--rollouts", "2", "--steps", "20")
    assert proc.returncode == 0, proc.stderr


def test_the_python_simulate_checks_the_rollouts_before_allocating(oscillator, oscillator_result, monkeypatch):
    monkeypatch.setenv(LIMIT_ENV, "20M")
    policy = make_policy(oscillator_result, oscillator, "mixture")
    x0 = oscillator_result.means[0]
    with pytest.raises(InputError) as err:
        simulate(oscillator, policy, x0, steps=2, h=oscillator_result.h, rollouts=20000)
    assert err.value.field == "rollouts" and "needs about" in str(err.value)
    many = np.tile(x0, (20000, 1))  # the rollouts given as their starts are counted too
    with pytest.raises(InputError, match="rollouts"):
        simulate(oscillator, policy, many, steps=2, h=oscillator_result.h)


# ---- the ring ----------------------------------------------------------------------------------
def test_a_ring_beyond_the_limit_is_refused_before_it_is_built(monkeypatch):
    monkeypatch.setenv(LIMIT_ENV, "20M")
    # --max-iter 3: a ring that is built after all (no check) stops in about two seconds
    bad_input(run_cli("solve", "oscillator", "--N", "20000", "--max-iter", "3"), "N", "20000 nodes", "needs about")
    proc = run_cli("solve", "oscillator", "--N", "40")
    assert proc.returncode == 0, proc.stderr


def test_a_recipe_is_refused_before_it_compiles_or_guesses_n_nodes(monkeypatch):
    import periodic_ocp.solver.recipe as recipe

    def compile_ahead(*args):
        raise AssertionError("the recipe started compiling rings of N nodes before checking their memory")

    monkeypatch.setenv(LIMIT_ENV, "20M")
    monkeypatch.setattr(recipe, "compile_ahead", compile_ahead)
    bad_input(run_cli("solve", "walker", "--N", "400"), "N", "400 nodes", "needs about")


def test_the_shipped_problems_at_their_own_N_need_little_memory():
    from periodic_ocp.solver.pipeline import ring_bytes
    for name in available_problems():
        problem, plan = load(name)
        for backend in ("newton", "ipopt"):
            for noise in ("floor", "exact"):
                options = resolve_options(None, plan, backend=backend, singular_noise=noise)
                need = ring_bytes(problem, problem.N, options)
                assert 0 < need < 256 * 2 ** 20, (name, backend, noise, need)


# ---- the receding horizon --------------------------------------------------------------------
def test_a_horizon_of_more_than_ten_orbits_is_refused(result_file):
    pytest.importorskip("crocoddyl")
    # the ring's N = 150 nodes: ten orbits are 1500 steps
    bad_input(run_cli("simulate", result_file, "--policy", "receding", "--horizon", "2000", "--rollouts", "1",
                      "--steps", "2"), "horizon", "1500")


def test_a_horizon_beyond_the_limit_is_refused(result_file, monkeypatch):
    pytest.importorskip("crocoddyl")
    monkeypatch.setenv(LIMIT_ENV, "2M")
    bad_input(run_cli("simulate", result_file, "--policy", "receding", "--horizon", "300", "--rollouts", "1",
                      "--steps", "2"), "horizon", "needs about")


# ---- result files ------------------------------------------------------------------------------
def _with_member(source, out, name: str, header: dict, data_bytes: int) -> None:
    """Copy the result file ``source`` to ``out`` with the member ``name`` added or replaced: an
    .npy header ``header`` followed by ``data_bytes`` zero bytes, deflated (small on disk), written
    in chunks (never held in memory)."""
    with zipfile.ZipFile(source) as src, zipfile.ZipFile(out, "w", zipfile.ZIP_DEFLATED) as dst:
        for info in src.infolist():
            if info.filename != name:
                dst.writestr(info, src.read(info))
        with dst.open(name, "w", force_zip64=True) as fh:
            np.lib.format.write_array_header_1_0(fh, header)
            chunk = bytes(2 ** 20)
            for start in range(0, data_bytes, len(chunk)):
                fh.write(chunk[:data_bytes - start])


def test_a_file_declaring_more_than_the_limit_is_refused_before_any_array_is_read(result_file, tmp_path,
                                                                                  monkeypatch):
    big = tmp_path / "big.npz"
    shape = (8 * 2 ** 20,)  # 64 MiB of float64, deflated to a few hundred KB
    _with_member(result_file, big, "extra.npy", {"descr": "<f8", "fortran_order": False, "shape": shape},
                 8 * shape[0])
    assert big.stat().st_size < 2 ** 20
    monkeypatch.setenv(LIMIT_ENV, "32M")
    proc, peak = _peak_bytes(lambda: run_cli("simulate", big, "--steps", "2"))
    bad_input(proc, str(big), "needs about", "available")
    assert peak < 16 * 2 ** 20, peak  # nothing of the 64 MiB was read
    with pytest.raises(ResultFileError, match="needs about") as err:
        RingResult.load(big)
    assert err.value.path == str(big)


def test_a_member_whose_header_declares_more_than_it_holds_is_refused(result_file, tmp_path):
    lying = tmp_path / "lying.npz"
    _with_member(result_file, lying, "means.npy", {"descr": "<f8", "fortran_order": False, "shape": (10 ** 7,)}, 80)
    proc, peak = _peak_bytes(lambda: run_cli("simulate", lying, "--steps", "2"))
    bad_input(proc, str(lying), "'means.npy'", "declares", "80000000 bytes", "holds 80")
    assert peak < 16 * 2 ** 20, peak  # the 80 MB it declares were never allocated
