"""The walker problem: model data, the mirror closure, and its full drift (rigid-body dynamics,
joint torques, contacts) against an independent numeric evaluation with pinocchio."""

import numpy as np
import pytest

pin = pytest.importorskip("pinocchio")

from periodic_ocp.dynamics.contact import ContactParams, contact_impulses  # noqa: E402
from periodic_ocp.errors import InputError  # noqa: E402
from periodic_ocp.problems import walker  # noqa: E402
from periodic_ocp.problems.walker import model as walker_model  # noqa: E402


@pytest.fixture(scope="module")
def problem(walker_problem):
    return walker_problem


def test_model_matches_the_paper():
    model = walker_model.build_model()
    assert (model.nq, model.nv) == (9, 9)
    masses = sorted(round(i.mass, 6) for i in model.inertias[1:] if i.mass > 0)
    assert masses == [0.1, 0.1, 0.4, 0.4, 1.0, 1.0, 4.0]
    data = model.createData()
    q = walker_model.standing_configuration()
    pin.forwardKinematics(model, data, q)
    pin.updateFramePlacements(model, data)
    tip = data.oMf[model.getFrameId("trunk_tip")].translation
    assert np.allclose(tip, [0, 0, 6])  # legs 2 + 2, trunk 2
    for side in ("left", "right"):
        heel = data.oMf[model.getFrameId(f"{side}_heel")].translation
        toe = data.oMf[model.getFrameId(f"{side}_toe")].translation
        assert heel[2] == pytest.approx(0) and toe[2] == pytest.approx(0)
        assert toe[0] - heel[0] == pytest.approx(1.0)  # foot length 1


def test_problem_shapes_and_singular_noise(problem):
    assert (problem.n, problem.m) == (23, 6)
    B = problem.eval_noise(np.zeros((1, 23)))[0]
    assert np.linalg.matrix_rank(B) == 6
    assert np.allclose(B[17:], np.eye(6) / 0.025) and not B[:17].any()


def test_mirror_closure_swaps_legs(problem):
    P = problem.closure_P
    assert np.allclose(P @ P, np.eye(23))
    names = walker.STATE_NAMES
    x = np.arange(23.0)
    y = P @ x
    for i, name in enumerate(names):
        other = name.replace("left", "@").replace("right", "left").replace("@", "right")
        assert y[i] == x[names.index(other)]


def test_problem_factory_is_pure():
    a, b = walker.make_problem(), walker.make_problem()
    X = np.random.default_rng(0).normal(size=(5, 23))
    assert np.array_equal(a.eval_drift(X), b.eval_drift(X))
    assert np.array_equal(a.eval_cost(X), b.eval_cost(X))


def _reference_drift(x, h, gain=20.0, tau_c=0.025, damping=0.5, stiffness=400.0, width=0.05, s=0.3, mu=1.0,
                     coupling="newton", friction_coupling=True, implicit=True, compliance=0.05):
    """The walker's drift recomputed with pinocchio's numeric algorithms and the numpy contact model;
    ``implicit``: the range springs' linearly implicit step, ``(M + h^2 K) a = tau - nle - h K v``."""
    model = walker_model.build_model()
    data = model.createData()
    q = np.concatenate([[0.0], x[:8]])
    v = x[8:17]
    c = x[17:23]
    joints, rates = q[3:], v[3:]

    def softplus(t):
        return width * np.logaddexp(0.0, t / width)

    def logistic(t):
        return 0.5 * (1 + np.tanh(t / (2 * width)))

    tau_j = gain * c - damping * rates
    K = np.zeros(9)
    for k, name in enumerate(("hip", "knee", "ankle") * 2):
        lo, hi = walker.JOINT_RANGES[name]
        tau_j[k] += -stiffness * (softplus(joints[k] - hi) - softplus(lo - joints[k]))
        K[3 + k] = stiffness * (logistic(joints[k] - hi) + logistic(lo - joints[k])) if implicit else 0.0
    tau = np.concatenate([np.zeros(3), tau_j]) - h * K * v
    M = pin.crba(model, data, q)
    M = np.triu(M) + np.triu(M, 1).T + h ** 2 * np.diag(K)
    nle = pin.rnea(model, data, q, v, np.zeros(9))
    a_free = np.linalg.solve(M, tau - nle)
    pin.forwardKinematics(model, data, q, v, np.zeros(9))
    pin.updateFramePlacements(model, data)
    rows, z, vn, vt, an, at = [], [], [], [], [], []
    for frame in walker.CONTACT_FRAMES:
        fid = model.getFrameId(frame)
        J = pin.computeFrameJacobian(model, data, q, fid, pin.LOCAL_WORLD_ALIGNED)[[0, 2]]
        drift_acc = pin.getFrameClassicalAcceleration(model, data, fid, pin.LOCAL_WORLD_ALIGNED).linear[[0, 2]]
        p = data.oMf[fid].translation[[0, 2]]
        pv = J @ v
        pa = J @ a_free + drift_acc
        rows.append(J)
        z.append(p[1]); vn.append(pv[1]); vt.append(pv[0]); an.append(pa[1]); at.append(pa[0])
    Jall = np.vstack(rows)
    W = Jall @ np.linalg.solve(M, Jall.T)
    params = ContactParams(s=s, mu=mu, eps=0.02, integrator="explicit", decoupled=coupling == "decoupled",
                           sweeps=4, coupled_solver="newton",
                           friction_coupling=friction_coupling and coupling == "newton",
                           normal_compliance=compliance / 7.0)  # r / (the walker's 7 kg)
    order = [1, 3, 5, 7, 0, 2, 4, 6]
    A_n, A_t = np.diag(W)[1::2], np.diag(W)[0::2]
    lam_n, lam_t = contact_impulses(np.array(z), np.array(vn), np.array(vt), np.array(an), np.array(at),
                                    A_n, A_t, h, params,
                                    delassus=None if coupling == "decoupled" else W[np.ix_(order, order)])
    lam = np.empty(8)
    lam[0::2], lam[1::2] = lam_t, lam_n
    vdot = a_free + np.linalg.solve(M, Jall.T @ lam) / h
    return np.concatenate([v[1:], vdot, -c / tau_c])


def test_implicit_range_limit_does_not_amplify_under_the_ring_step():
    """The left foot swung into its ankle range (-0.7) at 7 rad/s, in the air, the rest of the
    walker held, stepped by the ring's explicit Euler at h: a lossless bounce would send it back
    at no more than 7 rad/s. With the range spring explicit (h w = 1.4) it comes back at about
    19 rad/s, energy from the discretisation; the linearly implicit step returns it slower."""
    stand = walker_model.standing_configuration()
    rebound = {}
    for implicit in (True, False):
        problem = walker.make_problem(limit_implicit=implicit)
        h = problem.period / problem.N
        x = np.zeros(23)
        x[:8] = stand[1:]
        x[0] += 1.0  # in the air: no contact
        x[4], x[13] = -0.6, -7.0
        rates = []
        for _ in range(12):
            x = x + h * problem.eval_drift(x[None])[0]
            x[8:13], x[14:17] = 0.0, 0.0  # hold everything but the left ankle
            x[:2], x[2:4], x[5:8] = stand[1:3] + [1.0, 0.0], stand[3:5], stand[6:9]
            rates.append(x[13])
        assert np.all(np.isfinite(rates))
        rebound[implicit] = max(rates)
    assert rebound[False] > 10.0  # the explicit spring's energy gain, which the optimiser used
    assert 0.0 < rebound[True] < 7.0


def test_joint_range_torques_are_finite_far_outside_the_range(problem):
    """The soft joint range must not overflow (exp of a large argument) far from the range."""
    x = np.zeros(23)
    x[:8] = walker_model.standing_configuration()[1:]
    for angle in (-60.0, 60.0):
        x[2:8] = angle
        assert np.all(np.isfinite(problem.eval_drift(x[None])))
    import casadi as ca
    xs = ca.SX.sym("x", 23)
    J = ca.Function("J", [xs], [ca.jacobian(problem.drift(xs), xs)])
    assert np.all(np.isfinite(np.asarray(J(x))))


def _state_near_the_ground(rng, spread=0.3, lift=(-0.3, 0.3)):
    """A random walker state (23,): posture within ``spread`` of standing, the base height
    offset by a uniform draw in ``lift`` (feet near the ground, some in contact)."""
    stand = walker_model.standing_configuration()
    x = np.zeros(23)
    x[:8] = stand[1:] + rng.normal(scale=spread, size=8)
    x[0] = stand[1] + rng.uniform(*lift)
    x[8:17] = rng.normal(size=9)
    x[17:] = rng.normal(size=6)
    return x


@pytest.mark.parametrize("coupling, implicit", [("newton", True), ("decoupled", True), ("newton", False)])
def test_drift_matches_pinocchio_numerics(coupling, implicit):
    problem = walker.make_problem(contact_coupling=coupling, limit_implicit=implicit)
    rng = np.random.default_rng(3)
    h = problem.period / problem.N
    for _ in range(20):
        x = _state_near_the_ground(rng)
        ref = _reference_drift(x, h, coupling=coupling, implicit=implicit)
        got = problem.eval_drift(x[None])[0]
        assert np.abs(got - ref).max() <= 1e-8 * max(1.0, np.abs(ref).max())


def test_contact_smoothing_is_a_runtime_parameter():
    """Every smoothing of the recipe's homotopy is one compiled library: the factory's problems at
    two smoothings have the same provenance, and the problem rebound to s = 1 is the contact model
    at s = 1 (against the NumPy reference)."""
    from periodic_ocp.compiled.keys import provenance
    from periodic_ocp.options import Options
    from periodic_ocp.ring.build import ring_key
    base, at_one = walker.make_problem(), walker.make_problem(contact_s=1.0)
    assert base.runtime_params == {"speed": 2.0, "contact_s": 0.3}
    assert provenance(*base.compiled_from()) == provenance(*at_one.compiled_from())
    opts = Options.from_mapping(dict(walker.solve_plan().options))
    assert ring_key(base, base.N, base.period, opts) == ring_key(at_one, at_one.N, at_one.period, opts)
    rebound = base.with_runtime_params(contact_s=1.0)
    assert rebound.params["contact_s"] == 1.0
    rng = np.random.default_rng(5)
    h = base.period / base.N
    stand = walker_model.standing_configuration()
    for _ in range(5):
        x = _state_near_the_ground(rng, spread=0.2, lift=(-0.2, 0.1))
        for p, s in ((base, 0.3), (rebound, 1.0), (at_one, 1.0)):
            ref = _reference_drift(x, h, s=s)
            assert np.abs(p.eval_drift(x[None])[0] - ref).max() <= 1e-8 * max(1.0, np.abs(ref).max())
        # the contact forces follow the problem's own smoothing too
        np.testing.assert_allclose(walker.contact_forces(rebound, x[None]), walker.contact_forces(at_one, x[None]),
                                   rtol=1e-12, atol=1e-9)
    # ... and differ between smoothings (feet approaching at 0.5 m/s, 2 cm above the ground: the
    # wider band of s = 1 pushes already)
    x = np.zeros(23)
    x[:8] = stand[1:]
    x[0] += 0.02
    x[9] = -0.5
    F_base, F_one = walker.contact_forces(base, x[None]), walker.contact_forces(rebound, x[None])
    assert np.abs(F_base - F_one).max() > 1e-3 * np.abs(F_base).max()
    # the recipe's homotopy stages are runtime-parameter stages: no factory call, no new library
    assert all(set(st.params) <= set(base.runtime_params) for st in walker.solve_plan().recipe)
    for bad in (0.0, -0.5):
        with pytest.raises(InputError) as e:
            base.with_runtime_params(contact_s=bad)
        assert e.value.field == "runtime_params['contact_s']"
    with pytest.raises(InputError, match="contact_s"):
        walker.make_problem(contact_s=0.0)


def test_height_reward_is_eq11_below_the_cap_and_flat_above():
    # without the clearance term, which the feet sliding on the ground at 2 m/s would pay
    problem = walker.make_problem(clearance_weight=0.0)
    x = np.zeros(23)
    x[:8] = walker_model.standing_configuration()[1:]  # tip at 6
    x[8] = 2.0  # v_x = 2: the speed term vanishes
    assert problem.eval_cost(x[None])[0] == pytest.approx(-0.1 * 6.0, abs=1e-3)
    high = x.copy()
    high[0] += 50.0  # hovering 50 above: no more reward than at the cap
    assert problem.eval_cost(high[None])[0] == pytest.approx(-0.1 * 6.25, abs=1e-6)


def test_gait_metrics_on_the_kinematic_guess():
    """The kinematic guess walks at the set speed with the trunk upright, the right foot in
    stance (the ring is the left leg's swing) and the left foot lifted."""
    p = walker.make_problem(guess="gait")
    X = p.make_initial_guess(80, 1.0, 0)
    m = walker.gait_metrics(X, 1.0)
    assert m["com_speed_mean"] == pytest.approx(2.0, abs=0.02)
    assert m["tip_height_ratio"] > 0.97
    assert m["stance_fraction"]["right_heel"] > 0.9 and m["stance_fraction"]["left_toe"] < 0.5
    assert m["max_lift"]["left_toe"] > 0.3
    assert m["max_penetration_over_leg_length"] < 1e-6


def test_unfold_and_draw_gait(tmp_path):
    p = walker.make_problem(guess="gait")
    X = p.make_initial_guess(80, 1.0, 0)
    S = walker.unfold(X, 2)
    assert S.shape == (160, 23)
    assert np.allclose(S[80:], X @ walker.mirror_matrix().T)
    pts = walker.stick_points(S, 2.0)
    # the stance toe of step 1 (right) stays near one place on the ground
    assert np.ptp(pts["right_toe"][:60, 0]) < 0.5 and np.abs(pts["right_toe"][:60, 1]).max() < 0.05
    paths = walker.draw_gait(X, 1.0, png=tmp_path / "gait.png", gif=tmp_path / "gait.gif", frames=6)
    assert (tmp_path / "gait.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert (tmp_path / "gait.gif").read_bytes()[:6] in (b"GIF89a", b"GIF87a")
    assert len(paths) == 2


def test_coupled_contacts_stop_a_flat_foot_landing_and_jacobi_does_not(problem):
    """The whole body falling at 1 m/s onto flat feet at ground level. Rigid contact with the
    explicit-Euler look-ahead must end the *next* step on the ground, so the vertical velocity
    jumps from -1 to +1 in one step: vz_dot = 2 / h = 160. The coupled (Newton) solve gets it; the
    decoupled (Jacobi) impulses do not, because each contact alone sees the light foot rotating
    about a free ankle -- why the coupled solve is the default. The default normal compliance
    R = r / m (r = 0.05) keeps about r / (K + r) of the approach velocity on K = 4 points."""
    x = np.zeros(23)
    x[:8] = walker_model.standing_configuration()[1:]
    x[9] = -1.0
    coupled = walker.make_problem(contact_coupling="newton", contact_compliance=0.0)
    h = coupled.period / coupled.N
    vz_dot = coupled.eval_drift(x[None])[0][9]
    assert abs(vz_dot - 2.0 / h) <= 1e-6 * (2.0 / h)
    jacobi = walker.make_problem(contact_coupling="decoupled", contact_compliance=0.0).eval_drift(x[None])[0][9]
    assert jacobi < 0.1 * (2.0 / h)
    compliant = problem.eval_drift(x[None])[0][9]
    assert compliant * h / 2 == pytest.approx(1 / (1 + 0.05 / 4), rel=1e-2)


def test_fallen_is_the_trunk_below_half_its_standing_height():
    x = np.zeros(23)
    x[:8] = walker_model.standing_configuration()[1:]
    assert walker.trunk_tip_height(x[None])[0] == pytest.approx(walker.STANDING_TIP, abs=1e-9)
    lying = x.copy()
    lying[1] = np.pi / 2  # trunk pitched flat
    lying[0] = 0.3
    bad = x.copy()
    bad[3] = np.nan
    assert walker.fallen(np.vstack([x, lying, bad])).tolist() == [False, True, True]


@pytest.mark.slow
def test_gait_recipe_converges_to_a_walking_gait():
    """The full recipe (minutes, compiled C): a converged posterior and the gait bars that hold."""
    from periodic_ocp.solver.recipe import solve_recipe
    problem = walker.make_problem(guess="gait")
    result, stages = solve_recipe(problem, walker.solve_plan(guess="gait"))
    assert result.converged, result.message
    assert len(stages) == len(walker.GAIT_RECIPE)
    m = walker.gait_metrics(result.means, problem.period)
    assert abs(m["com_speed_mean"] - 2.0) <= 0.1
    assert m["tip_height_ratio"] >= 0.9
    assert m["max_penetration_over_leg_length"] < 0.02


def test_contact_forces_carry_the_weight_standing_and_stop_a_landing(walker_problem):
    """Rigid contact (no compliance) carries the weight exactly at ground level and stops a
    landing in one step; the default compliant contact carries it about h^2 r g / K deep."""
    from scipy.optimize import brentq
    problem = walker.make_problem(contact_compliance=0.0)
    x = np.zeros(23)
    x[:8] = walker_model.standing_configuration()[1:]
    falling = x.copy()
    falling[9] = -1.0
    F = walker.contact_forces(problem, np.vstack([x, falling]))
    assert F.shape == (2, 4, 2)
    weight = 7.0 * 9.81
    h = problem.period / problem.N
    assert F[0, :, 1].sum() == pytest.approx(weight, rel=1e-6)  # at rest on the ground
    assert F[1, :, 1].sum() == pytest.approx(weight + 7.0 * 2.0 / h, rel=1e-6)  # -1 -> +1 m/s in one step
    assert np.all(F[:, :, 1] >= 0)
    assert np.all(np.abs(F[:, :, 0]) <= F[:, :, 1] + 1e-9)  # inside the friction cone (mu = 1)
    compliant = walker_problem

    def excess(sink):
        return walker.contact_forces(compliant, (x - sink * np.eye(23)[0])[None])[0, :, 1].sum() - weight
    sink = brentq(excess, 0.0, 1e-3, xtol=1e-12)
    predicted = h ** 2 * 0.05 * 9.81 / 4
    assert 0.5 * predicted < sink < 2 * predicted, (sink, predicted)


def test_gait_metrics_with_forces_on_the_kinematic_guess(problem):
    X = walker.gait_guess(problem.N, problem.period, 2.0)
    m = walker.gait_metrics(X, problem.period, problem=problem)
    for key in ("loaded_fraction", "loaded_slip_over_step_length"):
        assert set(m[key]) == set(walker.CONTACT_FRAMES)
        assert all(v >= 0 for v in m[key].values())
    assert m["peak_normal_force_over_weight"] > 0
    assert max(m["loaded_fraction"].values()) > 0.3  # the guess keeps a flat stance foot on the ground


def test_gait_metrics_tell_flight_and_landing_apart():
    """Standing still carries the weight on the feet (one body weight in all, never airborne);
    the same posture a metre up and falling at 1 m/s carries nothing (airborne) and its centre
    of mass descends at 1 m/s (rigid contact, which carries the weight at ground level)."""
    problem = walker.make_problem(contact_compliance=0.0)
    x = np.zeros(23)
    x[:8] = walker_model.standing_configuration()[1:]
    flying = x.copy()
    flying[0] += 1.0
    flying[9] = -1.0
    m = walker.gait_metrics(np.vstack([x, x, x, flying]), 1.0, problem=problem)
    assert m["airborne_fraction"] == 0.25
    assert m["peak_total_normal_force_over_weight"] == pytest.approx(1.0, rel=1e-6)
    assert m["com_vertical_speed_min"] == pytest.approx(-1.0, rel=1e-12)
    assert walker.gait_metrics(np.vstack([x, x]), 1.0, problem=problem)["airborne_fraction"] == 0.0


def test_symmetric_starts_cannot_leave_the_symmetric_subspace():
    """Why a standing or neutral start alone cannot reach a walking gait: the ring is invariant
    under swapping the legs at every node (``S: x_i -> P x_i`` commutes with the closure x_N = P x_0),
    so at a symmetric X (both legs alike, like standing) the gradient, the constraints and the
    Lagrangian's Hessian (with symmetric multipliers) are all symmetric, and in exact arithmetic
    every Newton or Ipopt step stays in the subspace of motions with the legs in phase (hopping,
    never alternating legs). Only rounding errors leave it, so where a symmetric start ends is
    decided by rounding (from standing, bench_walker's recipe ends on a lopsided motion that does
    not walk). The benchmark's standing and neutral starts therefore also get a seeded
    perturbation to break the symmetry. A non-symmetric X shows that the check can fail."""
    from periodic_ocp.ring.likelihood import Ring
    N = 10
    ring = Ring(walker.make_problem(N=N), N, 1.0, singular_noise="exact")
    P = walker.mirror_matrix()
    rng = np.random.default_rng(0)
    X = walker.make_problem(guess="standing", N=N).make_initial_guess(N, 1.0, None) + 0.05 * rng.standard_normal((N, 23))
    lam = rng.standard_normal((N, 17))
    # the constraints are N_perp^T d_i in the ring's own basis of the noiseless directions
    # (dc_i / dx_{i+1} = -N_perp^T), on which the swap acts as Q = N_perp^T P N_perp
    Nperp = -ring.first_derivatives(X).jac_next[0].T
    P17 = Nperp.T @ P @ Nperp
    assert np.allclose(P17 @ P17.T, np.eye(17), atol=1e-12)

    def asymmetry(Y, mult):
        d = ring.derivatives(Y, lam=mult, exact_hessian=True)
        scale = max(np.abs(d.grad).max(), 1e-300)
        return max(np.abs(d.grad @ P.T - d.grad).max() / scale,
                   np.abs(d.constraints @ P17.T - d.constraints).max() / np.abs(d.constraints).max(),
                   max(np.abs(P @ B @ P.T - B).max() / np.abs(B).max() for B in (d.diag, d.sub)))

    sym = asymmetry(0.5 * (X + X @ P.T), 0.5 * (lam + lam @ P17.T))
    assert sym < 1e-10  # rounding only (the contact solve), against order 1 below
    assert asymmetry(X, lam) > 1e-4
    # the perturbed starts the benchmark uses are not symmetric
    start = walker.perturbed_guess(X, seed=1)
    assert np.abs(start @ P.T - start).max() > 1e-3


def test_gait_distance_ignores_the_phase_and_the_leg():
    X = walker.gait_guess(80, 1.0, 2.0)
    stride = walker.unfold(X)
    for k in (0, 7, 80, 113):  # 80 and 113: the same gait started on the other leg
        later = np.roll(stride, -k, axis=0)[:80]
        dist, shift = walker.gait_distance(X, later)
        assert dist < 1e-12 and shift == (160 - k) % 160
    other = walker.gait_guess(80, 1.0, 1.5)
    assert walker.gait_distance(X, other)[0] > 0.1
    with pytest.raises(Exception, match="shape"):
        walker.gait_distance(X, X[:40])


def test_gait_recipe_without_the_homotopy_and_its_checks():
    full = walker.gait_recipe()
    assert [st.params["contact_s"] for st in full[:-2]] == [12.0] + list(walker.CONTACT_HOMOTOPY)
    warm = walker.gait_recipe(homotopy=False)
    assert [st.label for st in warm] == [st.label for st in full[-2:]] and all(not st.params for st in warm)
    # every Ipopt stage runs without second-order corrections (they make the filter cycle)
    assert all(st.options["ipopt"] == {"print_level": 0, "max_soc": 0} for st in full[:-1] + warm[:1])
    # a problem smoother than the homotopy's last step keeps only the steps above it
    assert [st.params["contact_s"] for st in walker.gait_recipe(1.2)[:-2]] == [12.0, 6.0, 3.0, 1.73]
    # the first smoothing: the cheaper recipe from s = 3, or any other value ahead of the rest
    assert [st.params["contact_s"] for st in walker.gait_recipe(first_s=3.0)[:-2]] == [3.0, 1.73, 1.0, 0.55]
    assert [st.params["contact_s"] for st in walker.gait_recipe(first_s=2.0)[:-2]] == [2.0, 1.73, 1.0, 0.55]
    assert walker.gait_recipe(first_s=0.2)[:-2] == ()
    with pytest.raises(Exception, match="homotopy"):
        walker.gait_recipe(homotopy="no")
    with pytest.raises(InputError) as e:
        walker.gait_recipe(first_s=-1.0)
    assert e.value.field == "first_s"


def test_guess_noise_reproduces_the_benchmarks_perturbed_starts():
    """``guess_noise`` with the guess's seed gives perturbed_guess's draws, so a benchmark start
    is one command line; without noise the seed is unused."""
    standing = walker.make_problem(guess="standing")
    noisy = walker.make_problem(guess="standing", guess_noise=0.3)
    base = standing.make_initial_guess(80, 1.0, seed=1)
    np.testing.assert_array_equal(standing.make_initial_guess(80, 1.0, seed=2), base)
    np.testing.assert_array_equal(noisy.make_initial_guess(80, 1.0, seed=1), walker.perturbed_guess(base, 1))
    assert np.abs(noisy.make_initial_guess(80, 1.0, seed=2) - base).max() > 0.05
    assert noisy.params["guess_noise"] == 0.3 and walker.make_problem(**noisy.params).params == noisy.params
    for bad in (-0.1, float("nan")):
        with pytest.raises(InputError) as e:
            walker.make_problem(guess_noise=bad)
        assert e.value.field == "guess_noise"


def test_gait_metrics_flag_motions_the_euler_step_does_not_resolve():
    """max_angle_step is h times the largest angular rate, max_range_excess the furthest a joint
    goes past its range (0 once the kinematic guess's angles are clipped into their ranges)."""
    X = walker.gait_guess(80, 1.0, 2.0)
    for name in walker.POSITION_NAMES[2:]:
        j = walker.STATE_NAMES.index(name)
        X[:, j] = np.clip(X[:, j], *walker.JOINT_RANGES[name.split("_")[1]])
    m = walker.gait_metrics(X, 1.0)
    assert m["max_angle_step"] == pytest.approx(np.abs(X[:, 10:17]).max() / 80)
    assert m["max_range_excess"] == 0.0
    Y = X.copy()
    Y[5, walker.STATE_NAMES.index("right_ankle_rate")] = 200.0
    Y[7, walker.STATE_NAMES.index("left_knee")] = 0.55  # the knee range ends at 0.05
    m = walker.gait_metrics(Y, 1.0)
    assert m["max_angle_step"] == pytest.approx(200.0 / 80)
    assert m["max_range_excess"] == pytest.approx(0.5)


def test_solve_plan_is_the_walkers_defaults_recipe_and_compare_settings():
    """The plan loaded by name: the solver defaults, the gait recipe at the problem's smoothing
    (the last stage the problem itself), the benchmark's comparison settings and the factory."""
    from periodic_ocp import load_plan
    plan = load_plan("walker", contact_s=0.5)
    assert plan.options == walker.SOLVER_DEFAULTS and plan.compare == {"warm_start": True, "ddp_hessian": "exact"}
    assert plan.recipe == walker.gait_recipe(0.5) and not plan.recipe[-1].params
    assert plan.factory is walker.make_problem
    plan.check_for(walker.make_problem(contact_s=0.5))
    with pytest.raises(InputError, match="param"):
        walker.solve_plan(no_such_param=1)


def test_factory_keeps_no_module_state():
    """The factory writes nothing at module level: its problems' contact forces come from the
    model parameters they record."""
    import periodic_ocp.problems.walker.problem as module
    before = {k: v for k, v in vars(module).items() if isinstance(v, (dict, list, set))}
    p = walker.make_problem(gain=19.0)
    after = {k: v for k, v in vars(module).items() if isinstance(v, (dict, list, set))}
    assert before == after
    x = p.make_initial_guess(p.N, p.period)[:3]
    assert walker.contact_forces(p, x).shape == (3, 4, 2)
