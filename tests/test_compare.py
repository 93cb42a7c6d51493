"""The comparison: its measures on constructed cases, the oscillator's acceptance figures, the
report files and the command's errors."""

from __future__ import annotations

import json

import numpy as np
import pytest

from periodic_ocp.problem.closure import cycle_at
from periodic_ocp.ring.measures import rms_spread as amplitude
from periodic_ocp.studies.compare import DEFAULTS, compare, compare_settings
from periodic_ocp.studies.compare_measures import align_phase, gain_errors, ring_control_gains
from periodic_ocp.errors import InputError
from periodic_ocp.problem.plan import SolvePlan

from conftest import rotor_problem
from conftest import bad_input, one_json, run_cli
from test_cli import PNG_MAGIC

pytest.importorskip("crocoddyl")


def _ellipse(N):
    t = 2 * np.pi * np.arange(N) / N
    return np.column_stack([2 * np.cos(t), np.sin(t)])


def test_align_phase_recovers_a_fractional_shift():
    X = _ellipse(100)
    P, c = np.eye(2), np.zeros(2)
    seg = cycle_at(X, P, c, np.arange(100) + 37.3)
    shift, rms = align_phase(seg, X, P, c)
    assert shift % 100 == pytest.approx(37.3, abs=1e-6)
    assert rms < 1e-9
    # a distorted copy: the distance is the distortion's RMS over the amplitude
    shift, rms = align_phase(1.01 * seg, X, P, c)
    assert rms / amplitude(X) == pytest.approx(0.01, rel=0.05)


def test_align_phase_takes_winding_differences_modulo_the_turn():
    """A rotor's cycle seen five turns on, and with one sample a whole turn off: on a winding
    coordinate both are the cycle itself, at the same phase; the copy taken is the one nearest in
    the unwrapped angle, so the shift counts the turns (500 nodes on: five rings)."""
    N = 100
    th = 2 * np.pi * np.arange(N) / N
    X = np.column_stack([th + 0.3 * np.sin(th), 1 + 0.3 * np.cos(th)])
    P, c, turns = np.eye(2), np.array([2 * np.pi, 0.0]), np.array([2 * np.pi, 0.0])
    seg = cycle_at(X, P, c, np.arange(N) + 512.4)
    shift, rms = align_phase(seg, X, P, c, search=range(-N, 8 * N), turns=turns)
    assert shift == pytest.approx(512.4, abs=1e-6)
    assert rms < 1e-9
    seg[40, 0] -= 2 * np.pi
    shift, rms = align_phase(seg, X, P, c, search=range(-N, 8 * N), turns=turns)
    assert shift % N == pytest.approx(12.4, abs=1e-6)
    assert rms < 1e-9
    # without the turns the stray sample is a whole turn away
    assert align_phase(seg, X, P, c, search=range(-N, 8 * N))[1] > 0.5


def test_compare_unwinds_the_rotating_pendulum(pendulum, pendulum_result):
    """compare's long horizon on pendulum_rotation keeps its angle unwrapped (one turn per middle
    period, counted) and is measured against the ring modulo the turn."""
    cmp = compare(pendulum, ["ddp"], periods=5, warm_start=True, ring=pendulum_result)
    for label in ("ddp-on-cycle", "ddp-far"):
        run, meas = cmp.runs[label], cmp.measures[label]
        assert run.converged
        theta = run.X[:, 0]
        assert theta[-1] - theta[0] > 4.5 * 2 * np.pi  # five turns, the angle never wrapped
        assert meas["middle_period_turns"]["theta"] == pytest.approx((theta[300] - theta[200]) / (2 * np.pi))
        assert 0.95 < meas["middle_period_turns"]["theta"] < 1.15
        # a horizon of five periods is 20-40 % off in distance (the free ends' phase, docs/rotation.md),
        # not a whole turn off
        assert meas["cycle_distance"] < 0.5
        assert meas["gains_vs_riccati"]["relative_frobenius"] < 0.2


def test_cycle_at_continues_through_the_closure():
    X = _ellipse(10)
    P = np.diag([-1.0, 1.0])  # a mirror: the second copy is the reflection
    c = np.zeros(2)
    np.testing.assert_allclose(cycle_at(X, P, c, np.array([13.0])), (X[3] @ P.T)[None])
    np.testing.assert_allclose(cycle_at(X, P, c, np.array([-7.0])), (X[3] @ P.T)[None])
    np.testing.assert_allclose(cycle_at(X, P, c, np.array([23.5])), 0.5 * (X[3] + X[4])[None])
    shift = np.eye(2), np.array([2 * np.pi, 0.0])  # a rotor's turn: copies are translated
    np.testing.assert_allclose(cycle_at(X, *shift, np.array([-8.0])), (X[2] - [2 * np.pi, 0])[None])


def test_gain_errors_split_along_and_across():
    t = np.tile([[1.0, 0.0]], (5, 1))
    L_ref = np.tile([[[1.0, 2.0]]], (5, 1, 1))
    L = L_ref.copy()
    L[:, 0, 0] += 0.5  # wrong only along the tangent
    e = gain_errors(L, L_ref, t)
    assert e["along_cycle"] == pytest.approx(0.5)
    assert e["across_cycle"] == pytest.approx(0.0, abs=1e-15)
    assert e["relative_frobenius"] == pytest.approx(0.5 / np.sqrt(5))


def test_ring_control_gains_are_the_law_derivative(oscillator, oscillator_result):
    r = oscillator_result
    X = np.asarray(r.means)
    Xn = np.roll(X, -1, axis=0)
    K = np.asarray(r.gains_chain)
    h = r.period / r.N
    L = ring_control_gains(oscillator, X, Xn, K, h)
    from periodic_ocp.ring.controls import control_from_target
    i, eps = 17, 1e-6
    cols = []
    for j in range(2):
        e = np.zeros(2)
        e[j] = eps
        up = control_from_target(oscillator, (X[i] + e)[None], (Xn[i] + K[i] @ e)[None], h)[0]
        um = control_from_target(oscillator, (X[i] - e)[None], (Xn[i] - K[i] @ e)[None], h)[0]
        cols.append((up - um) / (2 * eps))
    np.testing.assert_allclose(L[i], np.column_stack(cols), rtol=1e-6, atol=1e-8)


@pytest.fixture(scope="module")
def oscillator_comparison(oscillator, oscillator_result):
    return compare(oscillator, periods=5, ring=oscillator_result)


def test_oscillator_acceptance_figures(oscillator_comparison):
    """The issue's acceptance on the oscillator, measured in one run (timings are in benchmarks/)."""
    cmp = oscillator_comparison
    assert all(run.converged for run in cmp.runs.values()), {k: r.message for k, r in cmp.runs.items()}
    m = cmp.measures
    # 1. the long horizon's middle period is the ring's cycle within 2 % (from both starts)
    assert m["ddp-on-cycle"]["cycle_distance"] < 0.02
    assert m["ddp-far"]["cycle_distance"] < 0.02
    assert m["ddp-far"]["own_period"] == pytest.approx(7.5, rel=0.01)
    # periodic transcription is the exact-mode ring: the floor-mode ring within its floor
    assert m["transcription"]["cycle_distance"] < 1e-3
    assert m["transcription"]["cost_rate"] == pytest.approx(cmp.ring.mean_cycle_rate, rel=1e-4)
    # 3. gains: within 10 % of the stationary law computed in control space (riccati); the
    # state-space chain only across the cycle (its phase-direction gains differ, README)
    for label in ("ddp-on-cycle", "ddp-far"):
        assert m[label]["gains_vs_riccati"]["relative_frobenius"] < 0.10
        assert m[label]["gains_vs_chain"]["across_cycle"] < 0.10
    # 4. attaching the ends off the cycle: a control jump far above any step of the ring, and
    # the state jump of the final-cost version; attached on the cycle by the constraint: none
    ring_u = cmp.ring_measures["max_control_step"]
    assert m["attached-constraint"]["state_jump"] < 1e-6
    assert m["attached-constraint"]["control_jump"] > 5 * ring_u
    assert m["attached-final-cost-w1"]["state_jump"] > cmp.ring_measures["max_state_step"]
    assert m["attached-constraint-on-cycle"]["control_jump"] < ring_u
    assert m["attached-constraint-on-cycle"]["cycle_distance"] < 1e-3


def test_report_files(oscillator_comparison, tmp_path):
    from periodic_ocp.studies.compare_report import write_report
    files = write_report(oscillator_comparison, tmp_path / "out")
    text = open(files["report"]).read()
    for fragment in ("| ddp-far |", "## Attachment asymmetry", "## Definitions", "across the cycle", "cycles.png"):
        assert fragment in text
    summary = json.loads(open(files["summary"]).read())
    assert set(summary["methods"]) == set(oscillator_comparison.runs)
    assert summary["methods"]["ddp-far"]["status"] == "converged"
    for f in files["figures"]:
        assert open(f, "rb").read(8) == PNG_MAGIC
    assert not list((tmp_path / "out").glob("*.tmp*"))


def test_compare_on_a_rotor_follows_the_closure():
    """A ring closed by a full turn (c = (2 pi, 0)): the long horizon winds on, and the alignment
    follows it through the closure's copies. The rotor's phase is free: DDP spins at its own
    period, which the measure must report as the time DDP takes for one turn."""
    problem = rotor_problem()
    # from zero controls DDP falls into the pendulum's well and stays there (another local optimum)
    cmp = compare(problem, ["ddp", "transcription"], periods=3, warm_start=True)
    run = cmp.runs["ddp-on-cycle"]
    assert run.converged
    assert run.X[-1, 0] > 5 * np.pi  # three turns
    N, h = cmp.ring.N, cmp.ring.period / cmp.ring.N
    theta = run.X[:, 0]
    t_a = np.interp(theta[N] + 2 * np.pi, theta, np.arange(theta.size))  # theta increases
    assert cmp.measures["ddp-on-cycle"]["own_period"] == pytest.approx(h * (t_a - N), rel=0.02)
    assert cmp.measures["transcription"]["cycle_distance"] < 0.01


@pytest.mark.parametrize("kwargs, field", [
    (dict(methods="ring,shooting"), "methods"), (dict(methods=""), "methods"),
    (dict(periods=0), "periods"), (dict(periods=2.5), "periods"),
    (dict(final_cost_weights=(0.0,)), "final_cost_weights"), (dict(far_scale=float("nan")), "far_scale")])
def test_compare_bad_input(kwargs, field, oscillator):
    with pytest.raises(InputError) as info:
        compare(oscillator, **kwargs)
    assert info.value.field == field


def test_cli_compare_writes_the_report(tmp_path):
    proc = run_cli("compare", "oscillator", "--methods", "ring,ddp,transcription", "--periods", "3",
                   "--N", "100", "--out", tmp_path / "rep", "--json", cwd=tmp_path, timeout=300)
    assert proc.returncode == 0, proc.stderr
    payload = one_json(proc)
    assert payload["not_converged"] == []
    assert set(payload["methods"]) == {"ddp-on-cycle", "ddp-far", "transcription"}
    assert (tmp_path / "rep" / "report.md").is_file()
    assert "ddp-far" in proc.stderr  # progress, one line per run


def test_cli_compare_of_the_rotating_pendulum_starts_ddp_on_the_cycle(tmp_path):
    """pendulum_rotation's plan asks compare for a warm start (cold, DDP swings and never turns)
    over 25 periods: from the command line the long horizon turns once per middle period."""
    proc = run_cli("compare", "pendulum_rotation", "--methods", "ring,ddp", "--out", tmp_path / "rep", "--json",
                   cwd=tmp_path, timeout=300)
    assert proc.returncode == 0, proc.stderr
    payload = one_json(proc)
    assert payload["settings"]["warm_start"] is True and payload["settings"]["periods"] == 25
    for label in ("ddp-on-cycle", "ddp-far"):
        run = payload["methods"][label]
        assert 0.98 < run["middle_period_turns"]["theta"] < 1.05
        assert run["cycle_distance"] < 0.1  # 4.6 % and 9.2 % at K = 25 (docs/rotation.md)


@pytest.mark.parametrize("args, fragments", [
    (("--methods", "ring,dp"), ("methods", "unknown method 'dp'")),
    (("--periods", "0"), ("periods", ">= 1")),
])
def test_cli_compare_bad_input(args, fragments, tmp_path):
    bad_input(run_cli("compare", "oscillator", *args, "--out", tmp_path / "r", cwd=tmp_path), *fragments)
    assert not (tmp_path / "r").exists()


def test_cli_compare_without_crocoddyl(tmp_path):
    """Crocoddyl hidden from the interpreter: exit 2 and the install command."""
    (tmp_path / "sitecustomize.py").write_text("import sys\nsys.modules['crocoddyl'] = None\n")
    import os
    import subprocess
    import sys
    env = dict(os.environ, PYTHONPATH=str(tmp_path) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    proc = subprocess.run([sys.executable, "-m", "periodic_ocp.cli", "compare", "oscillator", "--out",
                           str(tmp_path / "r")], capture_output=True, text=True, env=env, cwd=tmp_path, timeout=120)
    bad_input(proc, "crocoddyl", "pip install 'periodic_ocp[ddp]'")
    # the transcription alone needs no Crocoddyl
    proc = subprocess.run([sys.executable, "-m", "periodic_ocp.cli", "compare", "oscillator", "--methods",
                           "transcription", "--N", "100", "--out", str(tmp_path / "t")], capture_output=True,
                          text=True, env=env, cwd=tmp_path, timeout=120)
    assert proc.returncode == 0, proc.stderr


def test_cli_compare_ring_not_converged_exits_1(tmp_path):
    proc = run_cli("compare", "oscillator", "--methods", "transcription", "--N", "60", "--out", tmp_path / "r",
                   cwd=tmp_path)
    assert proc.returncode == 1, proc.stderr
    assert "did not converge" in proc.stderr and "Traceback" not in proc.stderr
    assert not (tmp_path / "r").exists()


def test_cli_compare_problem_without_derivatives(tmp_path):
    (tmp_path / "opaque.py").write_text('''
import casadi as ca
from periodic_ocp.problem.problem import Problem

class Opaque(ca.Callback):
    def __init__(self):
        ca.Callback.__init__(self)
        self.construct("opaque", {})
    def get_n_in(self): return 1
    def get_n_out(self): return 1
    def get_sparsity_in(self, i): return ca.Sparsity.dense(2, 1)
    def get_sparsity_out(self, i): return ca.Sparsity.dense(2, 1)
    def eval(self, arg): return [ca.vertcat(arg[0][1], -arg[0][0])]

_F = Opaque()

def make_problem():
    x = ca.SX.sym("x", 2)
    return Problem(name="opaque", drift=_F, noise=ca.Function("B", [x], [ca.DM([[0], [1]])]),
                   cost=ca.Function("q", [x], [ca.sumsqr(x)]), sigma=1.0, state_names=("a", "b"), N=20)
''')
    bad_input(run_cli("compare", tmp_path / "opaque.py", "--out", tmp_path / "r", cwd=tmp_path),
              "drift", "cannot differentiate")


def test_a_staged_recipe_counts_all_its_stages(oscillator):
    """A plan with a staged recipe: the ring's iterations and time in the comparison are the
    whole recipe's, not its last stage's."""
    # (a first stage without continuation from the random start collapses onto the fixed point,
    # and the second, warm-started there, stays on it: the comparison then has no cycle)
    plan = SolvePlan(recipe=(("long period", dict(continuation="period", noise_floor=1e-3)),
                             ("final", dict(continuation="none", noise_floor=1e-6))))
    lines = []
    cmp = compare(oscillator, ["transcription"], plan=plan, progress=lines.append)
    recipe = cmp.ring_measures["recipe"]
    assert [st["stage"] for st in recipe] == ["long period", "final"]
    assert cmp.ring_measures["iterations"] == sum(st["iterations"] for st in recipe) > cmp.ring.iterations
    assert cmp.ring_measures["seconds"] >= sum(st["solve_s"] for st in recipe)
    assert any(line.startswith("stage 1/2") for line in lines)


def test_settings_given_win_over_the_plan_which_wins_over_the_defaults():
    plan = SolvePlan(compare=dict(warm_start=True, ddp_hessian="gauss-newton", periods=7))
    s = compare_settings(plan, dict(periods=3))
    assert s["periods"] == 3                      # given
    assert s["warm_start"] is True                # the plan's
    assert s["ddp_hessian"] == "gauss-newton"
    assert s["ddp_max_iter"] == DEFAULTS["ddp_max_iter"] == 2000  # the built-in default
    assert compare_settings(None, {}) == DEFAULTS
    with pytest.raises(TypeError, match="unexpected keyword argument 'peroids'"):
        compare_settings(None, dict(peroids=3))
    with pytest.raises(InputError) as info:
        compare_settings(SolvePlan(compare=dict(warmstart=True)), {})
    assert info.value.field == "compare"


def test_compare_uses_the_plans_settings(oscillator, oscillator_result):
    plan = SolvePlan(compare=dict(periods=3, ddp_max_iter=7))
    cmp = compare(oscillator, ["transcription"], plan=plan, ring=oscillator_result, ddp_max_iter=9)
    assert cmp.settings["periods"] == 3 and cmp.settings["ddp_max_iter"] == 9
