"""Winding coordinates: the laws, the neighbourhood and the simulator take differences with the
ring modulo the turn, and count the turns. The rotor of conftest (a damped, driven rotor turning
once per period, ``closure_c = (2 pi, 0)``, ``winding={"theta": 2 pi}``) is the test bed."""

import numpy as np
import pytest
from conftest import rotor_problem
from conftest import run_cli

from periodic_ocp.simulation.neighbourhood import Neighbourhood
from periodic_ocp.control.law import FeedbackLaw
from periodic_ocp.control.factory import make_policy
from periodic_ocp.simulation.simulate import simulate_result
from periodic_ocp.problem.winding import wrap, wrap_state

TURN = 2 * np.pi


@pytest.fixture(scope="module")
def rotor_pair():
    from periodic_ocp.solver.pipeline import solve
    problem = rotor_problem()
    result = solve(problem, seed=0)
    assert result.converged, result.message
    return problem, result


def test_wrap_takes_the_winding_coordinates_modulo_their_turn():
    turns = np.array([TURN, 0.0, 1.0])
    D = np.array([[TURN + 0.1, 5.0, 2.75], [-TURN - 0.1, -5.0, -0.75], [np.pi, 7 * TURN, 0.5]])
    want = np.array([[0.1, 5.0, -0.25], [-0.1, -5.0, 0.25], [-np.pi, 7 * TURN, -0.5]])
    assert np.allclose(wrap(D, turns), want, rtol=0, atol=1e-12)
    assert np.allclose(wrap_state(D, turns)[:, [0, 2]], [[0.1, 0.75], [TURN - 0.1, 0.25], [np.pi, 0.5]], atol=1e-12)
    assert wrap(D, np.zeros(3)) is not None and np.array_equal(wrap(D, np.zeros(3)), D)


def test_the_law_follows_the_nearest_copy_of_each_node(rotor_pair):
    """targets(x) = next_i + s + K_i (x - m_i - s) with s the whole turns that bring node i's copy
    nearest to x: computed here from the copy, not by wrapping the difference."""
    problem, result = rotor_pair
    law = FeedbackLaw.from_result(result, problem)
    rng = np.random.default_rng(0)
    idx = rng.integers(0, law.N, size=12)
    X = law.means[idx] + rng.normal(scale=0.2, size=(12, 2))
    X[:, 0] += TURN * rng.integers(-3, 4, size=12)  # the same points, some turns away
    shift = TURN * np.round((X[:, 0] - law.means[idx, 0]) / TURN)
    S = np.column_stack([shift, np.zeros(12)])
    want = law.next_means[idx] + S + np.einsum("rij,rj->ri", law.gains[idx], X - law.means[idx] - S)
    assert np.allclose(law.targets(X, idx), want, rtol=0, atol=1e-10)
    # across the seam: the last node's successor is the first node one turn on
    last = np.array([law.means[-1]])
    assert np.allclose(law.targets(last, np.array([law.N - 1])), [law.next_means[-1]], atol=1e-12)
    assert law.next_means[-1, 0] - law.means[0, 0] == pytest.approx(TURN)


@pytest.mark.parametrize("policy", ["nearest", "nearest-mahalanobis", "mixture", "clock"])
def test_every_law_is_the_same_a_whole_turn_away(rotor_pair, policy):
    problem, result = rotor_pair
    pol = make_policy(result, problem, policy)
    rng = np.random.default_rng(1)
    X = result.means[rng.integers(0, result.N, size=10)] + rng.normal(scale=0.3, size=(10, 2))
    for k in (-2, 1, 5):
        moved = X + np.array([k * TURN, 0.0])
        assert np.allclose(pol(moved, 3), pol(X, 3), rtol=1e-9, atol=1e-9)


def test_the_neighbourhood_is_a_turn_periodic():
    theta = np.linspace(0, TURN, 20, endpoint=False)
    means = np.column_stack([theta, 1 + 0.1 * np.sin(theta)])
    spreads = np.full((20, 2), 0.05)
    nb = Neighbourhood(means, spreads, radius=10.0, steps=1, turns=np.array([TURN, 0.0]))
    X = means[[0, 7, 19]] + np.array([0.01, -0.02])
    near = nb.distance(X)
    for k in (-1, 3):
        assert np.allclose(nb.distance(X + np.array([k * TURN, 0.0])), near, rtol=0, atol=1e-9)
    blind = Neighbourhood(means, spreads, radius=10.0, steps=1)  # the same nodes, the angle not winding
    assert np.all(blind.distance(X + np.array([3 * TURN, 0.0])) > 100)
    assert np.all(nb.outside(X + np.array([0.0, 1.0])))  # off the ring in the coordinate that does not wind


@pytest.mark.parametrize("policy", ["nearest", "mixture", "clock"])
def test_the_rotor_keeps_turning_and_the_turns_are_counted(rotor_pair, policy):
    """Every rollout stays on the ring under the model's noise; the unwrapped angle advances one
    turn per period on average (the cycle's own rate), measured from the recorded states too."""
    problem, result = rotor_pair
    roll = simulate_result(result, problem, policy, steps=3000, rollouts=6, seed=2, keep_states=True, burn_in=100)
    assert list(roll.fate) == ["ok"] * 6 and np.isfinite(roll.closed_loop_rate)
    assert roll.policy == policy and roll.summary()["policy"] == policy  # not a winding coordinate's name
    advance = (roll.states[-1, :, 0] - roll.states[100, :, 0]) / (2900 * result.h)
    assert roll.rotation_rate["theta"] == pytest.approx(advance.mean(), rel=1e-12)
    assert roll.states[-1, :, 0].min() > 60 * TURN  # unwrapped: the turns add up
    # one turn per period on average. The clock law does not lock the rotor's phase under the
    # model's noise: the lag behind the clock's node, averaged over the last period, diffuses
    # (seeds 0-9, 60 rollouts of 3000 steps: up to 0.36 of a turn, 0.42 with the former single
    # noise stream), so its rate scatters more (1 to 3 %) and no bound on the lag is claimed
    assert roll.rotation_rate["theta"] == pytest.approx(TURN / result.period, rel=0.03)


def test_the_cli_simulates_a_winding_result(tmp_path):
    path = tmp_path / "rotor.py"
    path.write_text("import sys\nsys.path.insert(0, %r)\nfrom conftest import rotor_problem as make_problem\n"
                    % str(__import__("pathlib").Path(__file__).parent))
    out = tmp_path / "rotor.npz"
    assert run_cli("solve", path, "--out", out).returncode == 0
    proc = run_cli("simulate", out, "--problem", path, "--steps", "2000", "--rollouts", "4")
    assert proc.returncode == 0, proc.stderr
    assert "theta winds at" in proc.stdout and "(0 diverged)" in proc.stdout


def test_node_selection_sees_the_cycle_across_the_seam(rotor_pair):
    """The selection precision completes each marginal along the cycle's tangent; at node 0 the
    tangent runs from the previous node's copy one turn back (m_{N-1} - turn) to node 1."""
    problem, result = rotor_pair
    law = FeedbackLaw.from_result(result, problem)
    chord = law.means[1] - (law.means[-1] - np.array([TURN, 0.0]))
    s = 0.5 * np.linalg.norm(chord)
    t = chord / (2 * s)
    w, V = np.linalg.eigh(law.cov[0])
    keep = w > w.max() * 1e-12
    want = (V[:, keep] / w[keep]) @ V[:, keep].T + np.outer(t, t) / s ** 2
    assert np.allclose(law.selection_precisions()[0], want, rtol=1e-9, atol=0)


ROTOR_FILE = '''
import casadi as ca
import numpy as np
from periodic_ocp import problem_from_expressions

def make_problem(turn=2 * np.pi, name="theta"):
    x = ca.SX.sym("x", 2)
    winding = {name: turn} if name else {}
    return problem_from_expressions("rot", x, ca.vertcat(x[1], -0.3 * x[1]), ca.DM([[0], [1]]),
                                    (x[1] - 2) ** 2, sigma=0.5, state_names=("theta", "omega"), N=40,
                                    period=np.pi, closure_c=np.array([2 * np.pi, 0.0]), winding=winding)
'''


@pytest.mark.parametrize("params, fragments", [
    (["turn=0"], ["winding:", "finite number > 0"]),
    (["turn=-6.28"], ["winding:", "finite number > 0"]),
    (["turn=inf"], ["winding:", "finite number > 0"]),
    (["name=phi"], ["winding:", "'phi' is not a state name"]),
    (["name="], ["closure_c:", "declare winding={'theta': 6.283185307179586}"]),
    # the closure's 2 pi is 6e300 turns of 1e-300: any angle would be a huge number of turns
    (["turn=1e-300"], ["winding:", "at least 1e-06"]),
    # the same shift as half a turn of 4 pi, or as one and a half of 4 pi / 3
    (["turn=12.566370614359172"], ["closure_c:", "whole number of turns", "0.5 turns"]),
    (["turn=4.1887902047863905"], ["closure_c:", "whole number of turns", "1.5 turns"]),
])
def test_bad_winding_from_a_users_module_exits_2(tmp_path, params, fragments):
    from conftest import bad_input
    path = tmp_path / "rot.py"
    path.write_text(ROTOR_FILE)
    args = ["solve", path, "--out", tmp_path / "o.npz"]
    for p in params:
        args += ["--param", p]
    bad_input(run_cli(*args), *fragments)
    assert not (tmp_path / "o.npz").exists()


def test_plots_show_the_angle_wrapped_and_break_at_the_seam(rotor_pair, tmp_path):
    from periodic_ocp.plotting import plot_cycle, wrapped_path
    from periodic_ocp.results.result import RingResult
    path = wrapped_path(np.array([[6.0, 1.0], [6.2, 1.0], [6.4, 1.1], [6.6, 1.2]]), np.array([TURN, 0.0]))
    assert np.isnan(path[2]).all() and np.allclose(path[3], [6.4 - TURN, 1.1]) and path.shape == (5, 2)
    problem, result = rotor_pair
    assert result.winding == {"theta": TURN}
    result.save(tmp_path / "rotor.npz")
    loaded = RingResult.load(tmp_path / "rotor.npz")
    assert loaded.winding == {"theta": TURN}
    import matplotlib
    matplotlib.use("Agg")
    ax = plot_cycle(loaded)
    x = np.concatenate([line.get_xdata() for line in ax.get_lines()[:1]])
    x = x[np.isfinite(x)]
    assert x.min() >= 0.0 and x.max() < TURN and ax.get_xlim() == (0.0, TURN)
