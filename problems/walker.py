"""The paper's 23-dimensional planar walker (section 5.2, Figs. 3-4) as a ring problem.

State (23): the base height z and trunk pitch, the six joint angles (left hip, knee, ankle, right
hip, knee, ankle) -- 8 positions, the horizontal position x dropped since nothing depends on it --
their 9 velocities (x included) and 6 first-order activations c with time constant 0.025 driven
by the 6 controls: ``dc = (u - c) / tau dt``, and the noise enters with the controls, so
``B = [0; I / tau]`` has rank 6. Joint torques are ``gain * c`` plus smooth joint-range torques
and a light viscous damping; the range springs are stiff (400 beyond the range), so the step
treats them linearly implicitly (``limit_implicit``, see :func:`make_problem`). Rigid-body
dynamics come from the pinocchio model of :mod:`problems._walker_model` through
:class:`periodic_ocp.dynamics.RigidBodyDynamics`; ground contact at heel and toe uses the
smoothed stochastic complementarity of :mod:`periodic_ocp.dynamics.contact`, evaluated at the
ring's own step h.

Cost (eq. 11): ``q = (v_x - 2)^2 - 0.1 h_T + 0.01 |c|^2`` with v_x the centre-of-mass horizontal
velocity and h_T the height of the trunk's upper tip -- with one change: the height reward is
saturated smoothly above ``height_cap`` (6.25, a quarter above the standing tip height of 6), so
``h_T`` is replaced by ``h_T - w softplus((h_T - cap) / w)``. Below the cap (every posture with a
foot on the ground) this is eq. 11 to within ``w exp(-(cap - h_T)/w)``; above it the reward is
flat. Without it the ring likelihood is unbounded below (next paragraph).

Ring reading of "a step period of 1": by default one *step* per ring (N = 80, h = 1/80, T = 1),
closed by the mirror map of the general closure: after one step the state is the previous one
with the legs swapped (``x_N = P x_0``, P swaps left and right). This halves the ring (the
paper's Hessian is 1840 x 1840 = 80 nodes x 23) and makes the gait left-right symmetric by
construction; :func:`unfold` gives the two-step stride. ``closure="stride"`` is the other reading:
a full two-step stride per ring (N = 160, T = 2) with the identity closure.

Choices the paper leaves open, ours: ``gain`` (torque per unit activation), ``sigma`` (noise and
control-cost scale), joint ranges, damping and the contact parameters; defaults below. The
default initial guess is the kinematic walking guess (``guess="gait"``): it is the start from
which the staged recipe (:data:`GAIT_RECIPE`, the problem's ``solver_recipe``) is measured to
converge; the ``"standing"`` and ``"neutral"`` starts are kept for experiments.

Found while solving: with a *noise floor* the walker's likelihood is
unbounded below. Hovering at any height violates only the (noiseless) velocity dynamics, by the
same ``h g`` per step whatever the height, while ``-0.1 h_T`` rewards height linearly; so
``l -> -inf`` as the body rises, for every eps > 0, and the floor formulation has local minima at
best (at eps = 1 Newton converged in 1450 iterations to a "skating" pose with the feet sliding
just above the ground, the position dynamics violated cheaply). In the *exact* singular-noise
mode the noiseless dynamics are constraints and the likelihood is bounded by physics; that is
the formulation to use for the walker. Even there an optimiser's *infeasible* iterates can ride
the unbounded direction (Ipopt reached an objective of -1.9e9 with the constraints still
violated), hence the saturated height reward.

Contacts: with decoupled (Jacobi) contacts, heel and toe of one light foot each act as if alone;
the best iterate found that way (from ``guess="gait"``, floor continuation to 1e-6, dynamics
consistent to 1e-5, speed 1.99, trunk at 99% height) had a chattering stance foot 5-20 cm below
the ground. So by default the four contacts' normal impulses are solved coupled, by
``contact_iterations`` Newton steps on the smoothed fixed point with the full Delassus matrix
(``contact_coupling="newton"``). The coupled solve is what stops a flat foot: each contact
alone sees the light foot rotating about a free ankle, and a flat-foot landing at 1 m/s gets a
tenth of the rigid impulse from Jacobi contacts (``tests/test_walker.py``). Its price is a very
stiff likelihood (huge third derivatives; the README's Status has the measurements), which is
why the floor-mode Newton loops alone creep on it and the recipe (:data:`GAIT_RECIPE`) goes
through Ipopt on the exact problem. Friction is solved coupled too (``friction_coupling``, the
default): with Jacobi friction the heel and toe of a flat foot each take the impulse that would
stop the foot alone, and the optimised stance foot crept forward inside the cone (slip 10-13% of
the step; coupled: under 2%).
"""

from __future__ import annotations

import functools

import casadi as ca
import numpy as np

from periodic_ocp.errors import InputError
from periodic_ocp.problem import Problem, problem_from_expressions
from periodic_ocp.validation import finite_float, positive_float

from . import _walker_model as wm

POSITION_NAMES = ("z", "pitch", "left_hip", "left_knee", "left_ankle", "right_hip", "right_knee", "right_ankle")
VELOCITY_NAMES = ("vx", "vz", "pitch_rate", "left_hip_rate", "left_knee_rate", "left_ankle_rate",
                  "right_hip_rate", "right_knee_rate", "right_ankle_rate")
ACTIVATION_NAMES = ("c_left_hip", "c_left_knee", "c_left_ankle", "c_right_hip", "c_right_knee", "c_right_ankle")
STATE_NAMES = POSITION_NAMES + VELOCITY_NAMES + ACTIVATION_NAMES
# joint ranges (rad), our convention (see _walker_model): hip > 0 swings the leg back, knee < 0
# is flexion (no hyperextension beyond a few degrees), ankle bounded both ways
JOINT_RANGES = {"hip": (-1.6, 0.8), "knee": (-2.4, 0.05), "ankle": (-0.7, 0.7)}
CONTACT_FRAMES = ("left_heel", "left_toe", "right_heel", "right_toe")


def mirror_matrix() -> np.ndarray:
    """P (23, 23): swap the left and right legs (angles, rates and activations)."""
    n = len(STATE_NAMES)
    perm = np.arange(n)
    for names in (POSITION_NAMES, VELOCITY_NAMES, ACTIVATION_NAMES):
        for side_a, side_b in (("left", "right"),):
            for i, name in enumerate(names):
                if side_a in name:
                    j = names.index(name.replace(side_a, side_b))
                    a, b = STATE_NAMES.index(name), STATE_NAMES.index(names[j])
                    perm[a], perm[b] = b, a
    P = np.eye(n)[perm]
    return P


def gait_guess(N: int, period: float, speed: float, one_step: bool = True) -> np.ndarray:
    """A kinematic walking guess (N, 23): legs swinging in antiphase, the swing knee bent, the
    stance foot kept flat and on the ground, the trunk upright, velocities by central differences
    around the cycle, activations zero. With ``one_step`` the ring holds one step of period T and
    ends on the mirrored start (left and right swapped); otherwise one stride of period T."""
    L1, L2 = wm.SEGMENTS["thigh"][1], wm.SEGMENTS["shin"][1]
    stride = 2 * period if one_step else period
    t = np.arange(N) * period / N
    phase = 2 * np.pi * t / stride
    step_length = speed * stride / 2
    amp = np.arcsin(min(0.9, step_length / (2 * (L1 + L2))))

    def leg(ph):
        # hip < 0 is forward. Stance (sin(ph) < 0): the foot stays put while the hip moves
        # on at `speed`, so the leg angle follows arcsin of the foot's offset; swing
        # (sin(ph) > 0): from back to front along a cosine, the knee bent.
        ph = np.mod(ph, 2 * np.pi)
        L = L1 + L2
        stance = ph >= np.pi
        s = np.where(stance, (ph - np.pi) / np.pi, 0.0)
        hip_stance = -np.arcsin(np.clip((step_length / 2 - s * step_length) / L, -0.99, 0.99))
        hip_swing = amp * np.cos(ph)
        hip = np.where(stance, hip_stance, hip_swing)
        swing = np.clip(np.sin(ph), 0, None) ** 2
        knee = -0.9 * swing
        return hip, knee

    hl, kl = leg(phase)
    hr, kr = leg(phase + np.pi)
    ext_l = L1 * np.cos(hl) + L2 * np.cos(hl + kl)
    ext_r = L1 * np.cos(hr) + L2 * np.cos(hr + kr)
    z = np.maximum(ext_l, ext_r)
    X = np.zeros((N, len(STATE_NAMES)))
    X[:, 0] = z
    X[:, 2:5] = np.column_stack([hl, kl, -(hl + kl)])  # ankle keeps the foot flat
    X[:, 5:8] = np.column_stack([hr, kr, -(hr + kr)])
    P = mirror_matrix() if one_step else np.eye(len(STATE_NAMES))
    pos = X[:, :8]
    nxt = np.vstack([pos[1:], (P @ np.concatenate([pos[0], np.zeros(15)]))[:8]])
    prv = np.vstack([(np.linalg.inv(P) @ np.concatenate([pos[-1], np.zeros(15)]))[:8], pos[:-1]])
    h = period / N
    X[:, 9:17] = (nxt - prv) / (2 * h)
    X[:, 8] = speed
    return X


# per-component scales of the multi-start perturbations: positions (rad, m), velocities, activations
START_SCALES = np.r_[np.full(8, 0.05), np.full(9, 0.2), np.full(6, 0.1)]


def perturbed_guess(X: np.ndarray, seed, scale: float = 0.3) -> np.ndarray:
    """``X`` (N, 23) plus Gaussian noise of ``scale`` times :data:`START_SCALES` per component,
    independent at every node (seeded): the multi-start guesses of ``benchmarks/bench_walker.py``.
    ``seed``: an int, or a ``numpy.random.Generator`` to draw from."""
    rng = np.random.default_rng(seed)  # a Generator passes through as itself
    return np.asarray(X, dtype=float) + scale * START_SCALES * rng.standard_normal(np.shape(X))


def _softplus_unit(u):
    """log(1 + exp(u)), written so that neither branch overflows."""
    return ca.if_else(u > 0, u + ca.log1p(ca.exp(-u)), ca.log1p(ca.exp(u)), True)


def _soft_range(theta, lo, hi, stiffness, width):
    """A C-infinity joint-range torque: zero inside [lo, hi], growing linearly with slope
    ``stiffness`` beyond, smoothed over ``width`` (softplus)."""
    def softplus(t):
        return width * _softplus_unit(t / width)
    return -stiffness * (softplus(theta - hi) - softplus(lo - theta))


def make_problem(N: int = 80, period: float = 1.0, closure: str = "mirror", speed: float = 2.0,
                 gain: float = 20.0, sigma: float = 3.0, tau: float = 0.025, damping: float = 0.5,
                 limit_stiffness: float = 400.0, limit_width: float = 0.05,
                 contact_s: float = None, friction: float = 1.0, guess: str = "gait",
                 height_cap: float = 6.25, height_width: float = 0.1,
                 contact_coupling: str = "newton", contact_iterations: int = 4,
                 friction_smoothing: float = 0.02, friction_coupling: bool = True,
                 limit_implicit: bool = True, guess_noise: float = 0.0) -> Problem:
    """The walker (see the module docstring). ``closure``: ``"mirror"`` (one step per ring) or
    ``"stride"`` (two steps, identity closure; give N and period for the stride).

    ``speed``, the cost's target speed, and ``contact_s``, the contact smoothing (m/s, > 0), are
    runtime parameters (``runtime_params={"speed": ..., "contact_s": ...}``): every speed and every
    smoothing share the compiled libraries, and ``problem.with_runtime_params(speed=2.1)`` is the
    problem at 2.1 on the same rings (its kinematic guess stays the one built for ``speed``). So
    the recipe's homotopy in ``contact_s`` compiles once, not once per smoothing (minutes each).

    ``guess`` picks the initial guess (``"gait"``, ``"standing"``, ``"neutral"``);
    ``guess_noise`` > 0 adds the seeded noise of :func:`perturbed_guess` at that scale (its
    default scale is 0.3), drawn from the guess's seed: ``make_problem(guess="standing",
    guess_noise=0.3).make_initial_guess(80, 1.0, seed=1)`` is the benchmark's "standing + noise
    (seed 1)" start, and from the command line ``periodic-ocp solve walker --param guess=standing
    --param guess_noise=0.3 --seed 1``. Without noise the seed is unused: the guesses are
    deterministic.

    ``limit_implicit``: treat the joint-range springs linearly implicitly at the ring's step h
    (the default since 2026-12-15). The range torque's local stiffness K (400 beyond the range,
    on the light foot a 110 rad/s spring) enters the step as ``(M + h^2 K) a = tau - nle - h K v``
    (and ``M + h^2 K`` in the contacts' ``M^-1 J^T``): the velocity update of implicit Euler for
    the springs, linearised. Explicit Euler at h (h w = 1.4) amplifies that spring, and the
    optimiser used it: the swing ankle ran 0.11 rad past its range and was flung back at 46 rad/s
    within three steps, a motion no finer integrator reproduces (every RK4 run diverged)."""
    from periodic_ocp.dynamics import RigidBodyDynamics
    from periodic_ocp.dynamics.contact import ContactParams, contact_impulses

    if closure not in ("mirror", "stride"):
        raise InputError("closure", f"must be 'mirror' or 'stride', got {closure!r}")
    if contact_coupling not in ("decoupled", "newton"):
        raise InputError("contact_coupling", f"must be 'decoupled' or 'newton', got {contact_coupling!r}")
    if not isinstance(limit_implicit, bool):
        raise InputError("limit_implicit", f"must be True or False, got {limit_implicit!r}")
    if guess not in ("standing", "neutral", "gait"):
        raise InputError("guess", f"must be 'standing', 'neutral' or 'gait', got {guess!r}")
    guess_noise = finite_float("guess_noise", guess_noise)
    if guess_noise < 0:
        raise InputError("guess_noise", f"must be >= 0 (0: no noise), got {guess_noise!r}")
    speed = finite_float("speed", speed)
    gain, sigma, tau = positive_float("gain", gain), positive_float("sigma", sigma), positive_float("tau", tau)
    damping = finite_float("damping", damping)
    h = positive_float("period", period) / N
    model = wm.build_model()
    rb = RigidBodyDynamics(model)
    x = ca.SX.sym("x", len(STATE_NAMES))
    qr, v, c = x[:8], x[8:17], x[17:23]
    q = ca.vertcat(0, qr)  # x position dropped: nothing depends on it
    joints = qr[2:]
    rates = v[3:]
    tau_joint = gain * c - damping * rates
    stiffness = []  # the range torque's local stiffness -d tau / d theta per joint (>= 0)
    for k, name in enumerate(("hip", "knee", "ankle") * 2):
        lo, hi = JOINT_RANGES[name]
        t_range = _soft_range(joints[k], lo, hi, limit_stiffness, limit_width)
        tau_joint[k] += t_range
        stiffness.append(-ca.jacobian(t_range, joints[k]))
    K = ca.vertcat(0, 0, 0, *stiffness) if limit_implicit else ca.SX.zeros(9)
    tau_gen = ca.vertcat(0, 0, 0, tau_joint) - h * K * v  # the implicit spring's velocity term
    nle = rb.nonlinear_effects(q, v)
    # contact points: position, velocity, Jacobian (x and z rows); one factorisation of M + h^2 K
    # serves the free acceleration and M^-1 J^T
    Js = [rb.frame_jacobian(q, frame)[[0, 2], :] for frame in CONTACT_FRAMES]
    Jall = ca.vertcat(*Js)  # (8, 9): rows x, z of each contact
    sol = rb.mass_solve(q, ca.horzcat(tau_gen - nle, Jall.T), h ** 2 * K if limit_implicit else None)
    a_free, Minv_Jt = sol[:, 0], sol[:, 1:]
    pos, vel, acc = [], [], []
    for frame, J in zip(CONTACT_FRAMES, Js):
        p = rb.frame_position(q, frame)[[0, 2]]
        pdot = ca.mtimes(J, v)
        # d/dt (J v) = J a + (dJ/dt) v, and nothing depends on x, so dJ/dt = (d(J v)/d qr) qr-dot
        Jdot_v = ca.mtimes(ca.jacobian(pdot, qr), v[1:])
        pos.append(p)
        vel.append(pdot)
        acc.append(ca.mtimes(J, a_free) + Jdot_v)
    delassus = ca.mtimes(Jall, Minv_Jt)
    # the ring's edges are explicit Euler steps, so the contact aims at the gap two steps ahead
    contact_s = positive_float("contact_s", 0.3 if contact_s is None else contact_s)
    # the runtime parameters theta = (target speed, contact smoothing s): every speed and every
    # smoothing of the recipe's homotopy share one compiled library (a new value rebinds the ring
    # instead of compiling for minutes; Problem.runtime_params)
    theta = ca.SX.sym("theta", 2)
    params = ContactParams(s=theta[1], mu=friction,
                           eps=positive_float("friction_smoothing", friction_smoothing),
                           integrator="explicit", decoupled=contact_coupling == "decoupled",
                           sweeps=int(contact_iterations), coupled_solver="newton",
                           friction_coupling=bool(friction_coupling) and contact_coupling == "newton")
    z = ca.vertcat(*[p[1] for p in pos])
    vn = ca.vertcat(*[w[1] for w in vel])
    vt = ca.vertcat(*[w[0] for w in vel])
    an = ca.vertcat(*[a[1] for a in acc])
    at = ca.vertcat(*[a[0] for a in acc])
    A_n = ca.vertcat(*[delassus[2 * k + 1, 2 * k + 1] for k in range(4)])
    A_t = ca.vertcat(*[delassus[2 * k, 2 * k] for k in range(4)])
    order = [2 * k + 1 for k in range(4)] + [2 * k for k in range(4)]  # (n_1..n_4, t_1..t_4)
    lam_n, lam_t = contact_impulses(z, vn, vt, an, at, A_n, A_t, h, params,
                                    delassus=None if params.decoupled else delassus[order, order])
    lam = ca.vertcat(*[ca.vertcat(lam_t[k], lam_n[k]) for k in range(4)])  # (8,) x, z per contact
    contact_force = ca.Function("contact_force", [x, theta], [ca.reshape(lam / h, 2, 4).T])  # (4, 2) per state
    vdot = a_free + ca.mtimes(Minv_Jt, lam) / h
    drift = ca.vertcat(v[1:], vdot, -c / tau)
    noise = ca.DM(np.vstack([np.zeros((17, 6)), np.eye(6) / tau]))
    com_v = rb.center_of_mass_velocity(q, v)
    tip = rb.frame_position(q, "trunk_tip")[2]
    # eq. 11's height reward, saturated smoothly above `height_cap` (see the module docstring)
    tip_reward = tip - height_width * _softplus_unit((tip - height_cap) / height_width)
    cost = (com_v[0] - theta[0]) ** 2 - 0.1 * tip_reward + 0.01 * ca.sumsqr(c)

    standing = wm.standing_configuration()

    def initial_guess(N_, period_, rng):
        if guess == "gait":
            X = gait_guess(N_, period_, speed, one_step=closure == "mirror")
        else:
            x0 = np.zeros(len(STATE_NAMES))
            x0[:8] = standing[1:]
            if guess == "standing":
                x0[8] = speed  # moving at the target speed
            X = np.tile(x0, (N_, 1))
        return perturbed_guess(X, rng, guess_noise) if guess_noise > 0 else X

    P = mirror_matrix() if closure == "mirror" else None
    problem = problem_from_expressions(
        "walker", x, drift, noise, cost, theta=theta, runtime_params=dict(speed=speed, contact_s=contact_s),
        runtime_param_bounds=dict(contact_s=(0.0, None)), sigma=sigma,
        state_names=STATE_NAMES, N=N, period=period, initial_guess=initial_guess, closure_P=P,
        # the final stage alone (from a converged neighbour); the whole recipe is the solver_recipe
        # gains: the control-space stationary law; the state-space chain needs a ridge of 86 here,
        # far above the controls' curvature (0.0056), and falls in closed loop (README, Status)
        solver_defaults=dict(compile=True, continuation="none", noise_floor=1e-6, max_iter=200, gains="riccati"),
        solver_recipe=gait_recipe(contact_s), factory=make_problem,
        params=dict(N=N, period=period, closure=closure, speed=speed, gain=gain, sigma=sigma, tau=tau,
                    damping=damping, limit_stiffness=limit_stiffness, limit_width=limit_width,
                    contact_s=contact_s, friction=friction, guess=guess, height_cap=height_cap,
                    limit_implicit=limit_implicit, height_width=height_width, contact_coupling=contact_coupling,
                    contact_iterations=contact_iterations, friction_smoothing=params.eps,
                    friction_coupling=params.friction_coupling, guess_noise=guess_noise),
    )
    _CONTACT_FORCES[_params_key(problem)] = contact_force
    return problem


_CONTACT_FORCES: dict = {}


def _params_key(problem: Problem) -> str:
    """The contact model's key: the factory params less the runtime parameters (the contact
    forces Function takes them as its second input)."""
    import json
    return json.dumps({k: v for k, v in problem.params.items() if k not in problem.runtime_params}, sort_keys=True)


def contact_forces(problem: Problem, X: np.ndarray) -> np.ndarray:
    """The contact model's forces at states X (K, 23): (K, 4, 2), per contact point of
    :data:`CONTACT_FRAMES` its (tangential, normal) force, the impulse over the ring's step / h."""
    key = _params_key(problem)
    if key not in _CONTACT_FORCES:
        make_problem(**problem.params)
    f = _CONTACT_FORCES[key]
    X = np.atleast_2d(np.asarray(X, dtype=float))
    out = np.asarray(f.map(X.shape[0])(X.T, problem.theta))  # (4, 2 K); theta broadcast
    return out.reshape(4, X.shape[0], 2).transpose(1, 0, 2)


def gait_metrics(X: np.ndarray, period: float, contact_height: float = 0.01, problem: Problem = None,
                 load_fraction: float = 0.1) -> dict:
    """Physical measures of a walker cycle X (N, 23) of one step (mirror ring) of ``period``.

    Returns the centre-of-mass speed (mean, min, max), the trunk tip's mean height relative to
    standing straight, for each contact point its lowest height (negative: penetration) and its
    stance fraction (height below ``contact_height``), the slip of the stance foot (horizontal
    distance its contact points travel while in stance, over one step) relative to the step
    length, the swing foot's highest lift, and the centre of mass's fastest descent
    (``com_vertical_speed_min``, the speed a landing has to stop). Two checks that the motion
    is one the Euler step resolves: ``max_angle_step``, the largest change of the pitch or a
    joint angle in one step (rad; ``h`` times the largest angular rate), and
    ``max_range_excess``, how far a joint goes beyond :data:`JOINT_RANGES` (rad). Motions with steps of radians exploit the explicit Euler
    step's error (a body can "levitate" on it) and are not physical whatever their cost.

    With ``problem`` (the walker the cycle was solved for) also the contact model's forces
    (:func:`contact_forces`): per contact point the fraction of the step it carries at least
    ``load_fraction`` of the body weight (``loaded_fraction``), the slip while so loaded
    (``loaded_slip_over_step_length``: the height-based stance also counts a foot skimming the
    ground unloaded), the peak normal force over the body weight (per point, and of all four
    together: the landing's impact), the fraction of the step the feet carry less than
    ``load_fraction`` of the weight together (``airborne_fraction``: a flight phase, running
    rather than walking), and the largest normal force while the point is above
    ``contact_height`` (the smoothing's force at a distance).
    """
    from periodic_ocp.dynamics import RigidBodyDynamics

    X = np.asarray(X, dtype=float)
    N = X.shape[0]
    h = period / N
    rb = RigidBodyDynamics(wm.build_model())
    q, v = ca.SX.sym("q", 9), ca.SX.sym("v", 9)
    com_v = rb.center_of_mass_velocity(q, v)
    outs = [com_v[0], rb.frame_position(q, "trunk_tip")[2]]
    for frame in CONTACT_FRAMES:
        outs += [rb.frame_position(q, frame)[2], rb.frame_velocity(q, v, frame)[0]]
    outs.append(com_v[2])
    f = ca.Function("gait", [q, v], [ca.vertcat(*outs)]).map(N)
    Q = np.column_stack([np.zeros(N), X[:, :8]])
    R = np.asarray(f(Q.T, X[:, 8:17].T)).T  # (N, 2 + 2 * 4 + 1)
    com_vx, tip, com_vz = R[:, 0], R[:, 1], R[:, -1]
    frames = 2 + 2 * len(CONTACT_FRAMES)
    z = R[:, 2:frames:2]
    vx = R[:, 3:frames:2]
    low = z < contact_height
    step_length = float(np.mean(com_vx) * period)
    slip = np.sum(np.abs(vx) * low, axis=0) * h
    extra = {}
    if problem is not None:
        weight = body_weight()
        F = contact_forces(problem, X)  # (N, 4, 2)
        Fn = F[:, :, 1]
        total = Fn.sum(axis=1)  # all four points together, per node
        loaded = Fn >= load_fraction * weight
        extra = {
            "loaded_fraction": dict(zip(CONTACT_FRAMES, loaded.mean(axis=0).tolist())),
            "loaded_slip_over_step_length": dict(zip(CONTACT_FRAMES, (np.sum(np.abs(vx) * loaded, axis=0) * h
                                                                       / max(step_length, 1e-12)).tolist())),
            "peak_normal_force_over_weight": float(Fn.max() / weight),
            "peak_total_normal_force_over_weight": float(total.max() / weight),
            "airborne_fraction": float(np.mean(total < load_fraction * weight)),
            "max_force_at_a_distance_over_weight": float(np.max(np.where(z > contact_height, Fn, 0.0)) / weight),
            "load_fraction": load_fraction,
        }
    return {
        "com_speed_mean": float(com_vx.mean()), "com_speed_min": float(com_vx.min()),
        "com_speed_max": float(com_vx.max()),
        "com_vertical_speed_min": float(com_vz.min()),
        "tip_height_ratio": float(tip.mean() / STANDING_TIP),
        "lowest_height": dict(zip(CONTACT_FRAMES, z.min(axis=0).tolist())),
        "stance_fraction": dict(zip(CONTACT_FRAMES, low.mean(axis=0).tolist())),
        "slip_over_step_length": dict(zip(CONTACT_FRAMES, (slip / max(step_length, 1e-12)).tolist())),
        "max_lift": dict(zip(CONTACT_FRAMES, z.max(axis=0).tolist())),
        "step_length": step_length,
        "max_penetration_over_leg_length": float(max(0.0, -z.min()) / (wm.SEGMENTS["thigh"][1] + wm.SEGMENTS["shin"][1])),
        "max_angle_step": float(h * np.abs(X[:, 10:17]).max()),
        "max_range_excess": _range_excess(X),
        **extra,
    }


def _range_excess(X: np.ndarray) -> float:
    """The largest distance (rad) of a joint angle of X (N, 23) beyond its JOINT_RANGES, 0 inside."""
    worst = 0.0
    for name in POSITION_NAMES[2:]:
        lo, hi = JOINT_RANGES[name.split("_")[1]]
        theta = X[:, STATE_NAMES.index(name)]
        worst = max(worst, float(np.max(np.maximum(theta - hi, lo - theta))))
    return max(worst, 0.0)


def unfold(X: np.ndarray, steps: int = 2) -> np.ndarray:
    """The mirror ring's one step (N, 23) unfolded into ``steps`` steps (steps N, 23): each next
    step is the previous one with the legs swapped (``P x``)."""
    P = mirror_matrix()
    out = [np.asarray(X, dtype=float)]
    for _ in range(steps - 1):
        out.append(out[-1] @ P.T)
    return np.vstack(out)


def gait_distance(A: np.ndarray, B: np.ndarray) -> tuple[float, int]:
    """How far apart two one-step rings A, B (N, 23) are as gaits, whatever their phase: the
    largest state difference between A's stride and B's stride shifted by k nodes, minimised over
    the 2N shifts (a ring started k nodes later, or on the other leg, is the same gait). Returns
    ``(distance, k)``. The ring's nodes carry no phase of their own (the likelihood is invariant
    under rotating them), so starts reach the same gait at different phases."""
    SA, SB = unfold(A), unfold(B)
    if SA.shape != SB.shape:
        raise InputError("B", f"must have the shape of A {np.shape(A)}, got {np.shape(B)}")
    dist = [float(np.abs(SA - np.roll(SB, -k, axis=0)).max()) for k in range(SA.shape[0])]
    k = int(np.argmin(dist))
    return dist[k], k


def stick_points(X: np.ndarray, period: float) -> dict:
    """World (x, z) of the walker's joints and contact points for each node of X (K, 23), with
    the horizontal position integrated from v_x (``x_0 = 0``). Returns arrays (K, 2) keyed by
    ``hip``, ``trunk_tip``, ``{left,right}_{knee,ankle,heel,toe}``."""
    import pinocchio as pin

    X = np.asarray(X, dtype=float)
    model = wm.build_model()
    data = model.createData()
    h = period / (X.shape[0] if X.shape[0] else 1)
    x_base = np.concatenate([[0.0], np.cumsum(X[:-1, 8]) * h])
    names = {"hip": ("joint", "left_hip"), "trunk_tip": ("frame", "trunk_tip")}
    for leg in wm.LEGS:
        names[f"{leg}_knee"] = ("joint", f"{leg}_knee")
        names[f"{leg}_ankle"] = ("joint", f"{leg}_ankle")
        names[f"{leg}_heel"] = ("frame", f"{leg}_heel")
        names[f"{leg}_toe"] = ("frame", f"{leg}_toe")
    pts = {k: np.zeros((X.shape[0], 2)) for k in names}
    for i, x in enumerate(X):
        q = np.concatenate([[x_base[i]], x[:8]])
        pin.forwardKinematics(model, data, q)
        pin.updateFramePlacements(model, data)
        for key, (kind, name) in names.items():
            if kind == "joint":
                p = data.oMi[model.getJointId(name)].translation
            else:
                p = data.oMf[model.getFrameId(name)].translation
            pts[key][i] = p[[0, 2]]
    return pts


def draw_gait(X: np.ndarray, period: float, png=None, gif=None, frames: int = 8, steps: int = 2,
              problem: Problem = None, force_scale: float = None):
    """Fig. 3: stick-figure frames of the unfolded gait as a PNG strip and an animated GIF.

    X: (N, 23) one step of the mirror ring. With ``problem`` the contact forces of its contact
    model are drawn as arrows at the contact points (green; length ``force / force_scale``,
    default: the body weight per unit length). Returns the paths written."""
    import matplotlib
    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt
    from matplotlib import animation

    Xs = unfold(X, steps)
    pts = stick_points(Xs, period * steps)
    K = Xs.shape[0]
    forces = None
    if problem is not None:
        forces = contact_forces(problem, Xs)  # (K, 4, 2)
        if force_scale is None:
            force_scale = body_weight()

    def draw(ax, k, alpha=1.0):
        for leg, color in (("left", "tab:blue"), ("right", "tab:red")):
            chain = [pts["hip"][k], pts[f"{leg}_knee"][k], pts[f"{leg}_ankle"][k]]
            xs, zs = zip(*chain)
            ax.plot(xs, zs, "-", color=color, lw=2, alpha=alpha)
            foot = np.array([pts[f"{leg}_heel"][k], pts[f"{leg}_toe"][k]])
            ax.plot(foot[:, 0], foot[:, 1], "-", color=color, lw=3, alpha=alpha)
            ax.plot([pts[f"{leg}_ankle"][k][0], foot[0, 0]], [pts[f"{leg}_ankle"][k][1], foot[0, 1]], "-",
                    color=color, lw=1, alpha=alpha)
        trunk = np.array([pts["hip"][k], pts["trunk_tip"][k]])
        ax.plot(trunk[:, 0], trunk[:, 1], "k-", lw=3, alpha=alpha)
        if forces is not None:
            for j, frame in enumerate(CONTACT_FRAMES):
                f = forces[k, j] / force_scale
                if np.hypot(*f) > 0.02:
                    p = pts[frame][k]
                    ax.annotate("", xy=(p[0] + f[0], p[1] + f[1]), xytext=(p[0], p[1]),
                                arrowprops=dict(arrowstyle="->", color="tab:green", lw=1.2, alpha=alpha))

    written = []
    x_lo = min(p[:, 0].min() for p in pts.values()) - 1
    x_hi = max(p[:, 0].max() for p in pts.values()) + 1
    if png is not None:
        fig, ax = plt.subplots(figsize=(12, 3.5))
        for j, k in enumerate(np.linspace(0, K - 1, frames).astype(int)):
            draw(ax, k, alpha=0.35 + 0.65 * j / max(frames - 1, 1))
        ax.axhline(0, color="0.3", lw=1)
        ax.set_xlim(x_lo, x_hi)
        ax.set_aspect("equal")
        ax.set_title(f"walker gait: {frames} frames over {steps} steps (blue left, red right"
                     + (", green: contact forces, body weight = 1)" if forces is not None else ")"))
        fig.tight_layout()
        fig.savefig(png, dpi=100)
        plt.close(fig)
        written.append(str(png))
    if gif is not None:
        fig, ax = plt.subplots(figsize=(6, 4))

        def update(k):
            ax.clear()
            draw(ax, k)
            ax.axhline(0, color="0.3", lw=1)
            cx = pts["hip"][k][0]
            ax.set_xlim(cx - 4, cx + 4)
            ax.set_ylim(-0.5, 7)
            ax.set_aspect("equal")
            ax.set_title(f"t = {k * period / X.shape[0]:.3f}")
        anim = animation.FuncAnimation(fig, update, frames=range(0, K, 2))
        anim.save(gif, writer=animation.PillowWriter(fps=20))
        plt.close(fig)
        written.append(str(gif))
    return written


# The contact smoothings of the recipe's homotopy, above the problem's own (default 0.3).
CONTACT_HOMOTOPY = (6.0, 3.0, 1.73, 1.0, 0.55)
_IPOPT_STAGE = dict(backend="ipopt", singular_noise="exact", continuation="none", max_iter=500,
                    ipopt={"print_level": 0})


def gait_recipe(contact_s: float = 0.3, homotopy: bool = True, first_s: float = 12.0) -> tuple:
    """The walker's staged solve (its ``solver_recipe``) for a problem with contact smoothing
    ``contact_s``: Ipopt on the exact singular-noise problem along a homotopy in the contact
    smoothing (``first_s``, then each :data:`CONTACT_HOMOTOPY` value below it and above
    ``contact_s``, then the problem itself), then a floor-mode Newton at eps = 1e-6 for the
    posterior. ``homotopy=False`` drops the homotopy: for a start that is already a gait of a
    neighbouring problem (a step of a sweep in speed, say), where Ipopt on the problem itself
    starts inside the gait's basin; its Ipopt stage runs without second-order corrections
    (``max_soc=0``, see the comment below).

    Why (the README's Status has the measurements): the coupled heel-toe contact makes the
    likelihood very stiff and multimodal at s = 0.3. Started there, Ipopt reached a different gait
    from each of five perturbed guesses (costs -0.5538 to -0.5818, with the explicit range springs
    of the time), and the floor-mode Newton loops only creep. A smoother contact (forces act
    through a wider band, so the impulse is a gentle function of the state) has fewer minima:
    of the kinematic guess and five perturbed ones, four distinct gaits came out of a first stage
    at s = 3, and two at s = 6, where five of the six starts meet. Geometric steps of about 1.8 in
    s then keep each stage on that gait's branch (a direct jump from s = 3 to 1 let the branches
    cross), so those five end on one gait. ``first_s=3`` is the cheaper recipe of before (169
    iterations from the kinematic guess against 247 with ``first_s=6``) at the price of more
    minima. ``first_s=12`` (the default since 2026-12-17, when the smoothing became a runtime
    parameter and a new first stage stopped costing a compile): with ``first_s=6`` and the
    smoothing as an input, rounding sent the perturbed standing start that had reached the
    guess's gait elsewhere, and no standing or neutral start of 18 reached it; from s = 12 the
    guess takes 229 iterations in all (251 from s = 6) to the lowest-cost gait found from it
    (-0.5746346 against -0.5729289), and six of the 18 starts meet there, two neutral ones among
    them. The exact mode's block LDL is unreliable at this conditioning, so the posterior is
    taken in the floor mode at eps = 1e-6 (an SPD factorisation), from the KKT point in a few
    steps. Warm-start stages find the mean only (no posterior).
    """
    def ipopt_stage(**ipopt):  # each stage its own options, nested Ipopt dict included
        return dict(_IPOPT_STAGE, ipopt=dict(_IPOPT_STAGE["ipopt"], **ipopt))

    if not isinstance(homotopy, bool):
        raise InputError("homotopy", f"must be True or False, got {homotopy!r}")
    first_s = positive_float("first_s", first_s)
    smoothings = [first_s] + [s for s in CONTACT_HOMOTOPY if s < first_s * (1 - 1e-9)]
    stages = [(f"contact s = {s:g}, Ipopt", ipopt_stage(), dict(contact_s=s))
              for s in smoothings if homotopy and s > contact_s * (1 + 1e-9)]
    # from a neighbouring gait (no homotopy) Ipopt's second-order corrections made it cycle: at
    # speed 2.05 from the speed-2 gait, a 4-periodic cycle of full steps for 500 iterations
    # (dual infeasibility stuck at 1.2e-3); without them 19 iterations, and at 1.8-2.2 the same
    # or fewer (2.15: 19 against 50; README, Warm re-solves)
    stages.append((f"contact s = {contact_s:g}, Ipopt", ipopt_stage() if homotopy else ipopt_stage(max_soc=0)))
    stages.append(("noise floor 1e-6, Newton", dict(continuation="none", noise_floor=1e-6, max_iter=200, compile=True)))
    return tuple(stages)


GAIT_RECIPE = gait_recipe()


def trunk_tip_height(X: np.ndarray) -> np.ndarray:
    """Height of the trunk's upper tip for states X (R, 23): (R,)."""
    X = np.atleast_2d(np.asarray(X, dtype=float))
    Q = np.column_stack([np.zeros(len(X)), X[:, :8]]).T
    return np.asarray(_tip_function().map(Q.shape[1])(Q)).reshape(-1)


@functools.lru_cache(maxsize=1)
def _tip_function() -> ca.Function:
    """q (9,) -> trunk tip height, built once."""
    from periodic_ocp.dynamics import RigidBodyDynamics
    rb = RigidBodyDynamics(wm.build_model())
    q = ca.SX.sym("q", 9)
    return ca.Function("tip", [q], [rb.frame_position(q, "trunk_tip")[2]])


def body_weight() -> float:
    """The walker's total weight (its model's masses times g = 9.81)."""
    return float(sum(inertia.mass for inertia in wm.build_model().inertias) * 9.81)


STANDING_TIP = wm.SEGMENTS["trunk"][1] + wm.SEGMENTS["thigh"][1] + wm.SEGMENTS["shin"][1]


def fallen(X: np.ndarray, fraction: float = 0.5) -> np.ndarray:
    """The robustness study's failure test: the trunk tip below ``fraction`` of its standing
    height (6), or the state non-finite. X (R, 23) -> (R,) bool."""
    X = np.atleast_2d(np.asarray(X, dtype=float))
    ok = np.all(np.isfinite(X), axis=1)
    out = ~ok
    if ok.any():
        out[ok] = trunk_tip_height(X[ok]) < fraction * STANDING_TIP
    return out
