"""The paper's 23-dimensional planar walker (section 5.2, Figs. 3-4) as a ring problem.

State (23): the base height z and trunk pitch, the six joint angles (left hip, knee, ankle, right
hip, knee, ankle) -- 8 positions, the horizontal position x dropped since nothing depends on it --
their 9 velocities (x included) and 6 first-order activations c with time constant 0.025 driven
by the 6 controls: ``dc = (u - c) / tau dt``, and the noise enters with the controls, so
``B = [0; I / tau]`` has rank 6. Joint torques are ``gain * c`` plus smooth joint-range torques
and a light viscous damping; the range springs are stiff (400 beyond the range), so the step
treats them linearly implicitly (``limit_implicit``, see :func:`make_problem`). Rigid-body
dynamics come from the pinocchio model of :mod:`.model` through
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
which the staged recipe (:data:`.plan.GAIT_RECIPE`, the problem's plan) is measured to
converge; the ``"standing"`` and ``"neutral"`` starts are kept for experiments.

With a *noise floor* the walker's likelihood is unbounded below. Hovering at any height violates only the (noiseless) velocity dynamics, by the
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
stiff likelihood (huge third derivatives; the walker's page in docs/ has the measurements), which is
why the floor-mode Newton loops alone creep on it and the recipe (:data:`.plan.GAIT_RECIPE`) goes
through Ipopt on the exact problem. Friction is solved coupled too (``friction_coupling``, the
default): with Jacobi friction the heel and toe of a flat foot each take the impulse that would
stop the foot alone, and the optimised stance foot crept forward inside the cone (slip 10-13% of
the step; coupled: under 2%).
"""

from __future__ import annotations

import dataclasses
import functools
from typing import NamedTuple

import casadi as ca
import numpy as np

from ...dynamics import RigidBodyDynamics
from ...dynamics.contact import ContactParams, contact_impulses
from ...errors import InputError
from ...problem import Problem, problem_from_expressions
from ...validation import finite_float, positive_float
from . import model as wm

POSITION_NAMES = ("z", "pitch", "left_hip", "left_knee", "left_ankle", "right_hip", "right_knee", "right_ankle")
VELOCITY_NAMES = ("vx", "vz", "pitch_rate", "left_hip_rate", "left_knee_rate", "left_ankle_rate",
                  "right_hip_rate", "right_knee_rate", "right_ankle_rate")
ACTIVATION_NAMES = ("c_left_hip", "c_left_knee", "c_left_ankle", "c_right_hip", "c_right_knee", "c_right_ankle")
STATE_NAMES = POSITION_NAMES + VELOCITY_NAMES + ACTIVATION_NAMES
# joint ranges (rad), our convention (see .model): hip > 0 swings the leg back, knee < 0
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



@dataclasses.dataclass(frozen=True)
class ModelParams:
    """The factory parameters the walker's CasADi expressions depend on (the Euler step h, the
    actuation, the joint ranges, the contact model and the height reward); the runtime
    parameters (speed, contact smoothing) are the symbols ``theta`` instead."""

    h: float
    gain: float
    tau: float
    damping: float
    limit_stiffness: float
    limit_width: float
    limit_implicit: bool
    friction: float
    friction_smoothing: float
    contact_coupling: str
    contact_iterations: int
    friction_coupling: bool
    height_cap: float
    height_width: float

    @classmethod
    def of(cls, params) -> "ModelParams":
        """The model parameters of a walker's recorded factory params (``Problem.params``)."""
        names = [f.name for f in dataclasses.fields(cls) if f.name != "h"]
        return cls(h=positive_float("period", params["period"]) / params["N"], **{k: params[k] for k in names})


class WalkerFunctions(NamedTuple):
    """The walker's expressions in the state ``x`` (23,) and the runtime parameters ``theta``
    (2,) = (target speed, contact smoothing): ``drift`` (23,), ``noise`` B (23, 6), ``cost``
    (scalar) and ``contact_force``, a Function of (x, theta) -> (4, 2) forces per contact point."""

    x: ca.SX
    theta: ca.SX
    drift: ca.SX
    noise: ca.DM
    cost: ca.SX
    contact_force: ca.Function


def _joint_torques(mp: ModelParams, x: ca.SX, rb: RigidBodyDynamics):
    """Generalised torques (9,) from the activations, the range springs and the damping, the
    local range stiffness K (9,) and the configuration q (9,) of state x."""
    qr, v, c = x[:8], x[8:17], x[17:23]
    q = ca.vertcat(0, qr)  # x position dropped: nothing depends on it
    joints = qr[2:]
    rates = v[3:]
    tau_joint = mp.gain * c - mp.damping * rates
    stiffness = []  # the range torque's local stiffness -d tau / d theta per joint (>= 0)
    for k, name in enumerate(("hip", "knee", "ankle") * 2):
        lo, hi = JOINT_RANGES[name]
        t_range = _soft_range(joints[k], lo, hi, mp.limit_stiffness, mp.limit_width)
        tau_joint[k] += t_range
        stiffness.append(-ca.jacobian(t_range, joints[k]))
    K = ca.vertcat(0, 0, 0, *stiffness) if mp.limit_implicit else ca.SX.zeros(9)
    tau_gen = ca.vertcat(0, 0, 0, tau_joint) - mp.h * K * v  # the implicit spring's velocity term
    return q, K, tau_gen


def _contact_points(mp: ModelParams, x: ca.SX, rb: RigidBodyDynamics, q, K, tau_gen):
    """Free acceleration (9,), ``M^-1 J^T`` (9, 8), the Delassus matrix (8, 8) and per contact
    point its position, velocity and free acceleration (x and z rows, (2,) each)."""
    qr, v = x[:8], x[8:17]
    h = mp.h
    nle = rb.nonlinear_effects(q, v)
    # contact points: position, velocity, Jacobian (x and z rows); one factorisation of M + h^2 K
    # serves the free acceleration and M^-1 J^T
    Js = [rb.frame_jacobian(q, frame)[[0, 2], :] for frame in CONTACT_FRAMES]
    Jall = ca.vertcat(*Js)  # (8, 9): rows x, z of each contact
    sol = rb.mass_solve(q, ca.horzcat(tau_gen - nle, Jall.T), h ** 2 * K if mp.limit_implicit else None)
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
    return a_free, Minv_Jt, delassus, pos, vel, acc


def walker_functions(mp: ModelParams) -> WalkerFunctions:
    """The walker's expressions for model parameters ``mp`` (a pure function: about 0.2 s)."""
    h = mp.h
    rb = RigidBodyDynamics(wm.build_model())
    x = ca.SX.sym("x", len(STATE_NAMES))
    v, c = x[8:17], x[17:23]
    q, K, tau_gen = _joint_torques(mp, x, rb)
    a_free, Minv_Jt, delassus, pos, vel, acc = _contact_points(mp, x, rb, q, K, tau_gen)
    # the runtime parameters theta = (target speed, contact smoothing s): every speed and every
    # smoothing of the recipe's homotopy share one compiled library (a new value rebinds the ring
    # instead of compiling for minutes; Problem.runtime_params)
    theta = ca.SX.sym("theta", 2)
    # the ring's edges are explicit Euler steps, so the contact aims at the gap two steps ahead
    params = ContactParams(s=theta[1], mu=mp.friction, eps=mp.friction_smoothing,
                           integrator="explicit", decoupled=mp.contact_coupling == "decoupled",
                           sweeps=int(mp.contact_iterations), coupled_solver="newton",
                           friction_coupling=mp.friction_coupling)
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
    drift = ca.vertcat(v[1:], vdot, -c / mp.tau)
    noise = ca.DM(np.vstack([np.zeros((17, 6)), np.eye(6) / mp.tau]))
    com_v = rb.center_of_mass_velocity(q, v)
    tip = rb.frame_position(q, "trunk_tip")[2]
    # eq. 11's height reward, saturated smoothly above `height_cap` (see the module docstring)
    tip_reward = tip - mp.height_width * _softplus_unit((tip - mp.height_cap) / mp.height_width)
    cost = (com_v[0] - theta[0]) ** 2 - 0.1 * tip_reward + 0.01 * ca.sumsqr(c)
    return WalkerFunctions(x, theta, drift, noise, cost, contact_force)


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
    (the default). The range torque's local stiffness K (400 beyond the range, on the light foot
    a 110 rad/s spring) enters the step as ``(M + h^2 K) a = tau - nle - h K v`` (and
    ``M + h^2 K`` in the contacts' ``M^-1 J^T``): the velocity update of implicit Euler for the
    springs, linearised. Explicit Euler at h (h w = 1.4) amplifies that spring, and the optimiser
    uses it: with explicit springs the swing ankle ran 0.11 rad past its range and was flung back
    at 46 rad/s within three steps, a motion no finer integrator reproduces (every RK4 run
    diverged).

    The problem's ``fall_test`` is :func:`.metrics.fall_test`: the trunk tip below half its
    standing height, or a heel or toe more than :data:`.metrics.FALL_PENETRATION` (5 % of the
    leg) below the ground. The simulator stops a rollout there as ``"fallen"``
    (:class:`periodic_ocp.simulate.Rollouts`), before the sinking body becomes a numerical
    blow-up."""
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
    contact_s = positive_float("contact_s", 0.3 if contact_s is None else contact_s)
    params = dict(N=N, period=period, closure=closure, speed=speed, gain=gain, sigma=sigma, tau=tau,
                  damping=damping, limit_stiffness=limit_stiffness, limit_width=limit_width,
                  contact_s=contact_s, friction=friction, guess=guess, height_cap=height_cap,
                  limit_implicit=limit_implicit, height_width=height_width, contact_coupling=contact_coupling,
                  contact_iterations=contact_iterations,
                  friction_smoothing=positive_float("friction_smoothing", friction_smoothing),
                  friction_coupling=bool(friction_coupling) and contact_coupling == "newton",
                  guess_noise=guess_noise)
    fns = walker_functions(ModelParams.of(params))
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
    from .metrics import fall_test  # here: metrics imports this module
    return problem_from_expressions(
        "walker", fns.x, fns.drift, fns.noise, fns.cost, theta=fns.theta,
        runtime_params=dict(speed=speed, contact_s=contact_s),
        runtime_param_bounds=dict(contact_s=(0.0, None)), sigma=sigma,
        state_names=STATE_NAMES, N=N, period=period, initial_guess=initial_guess, closure_P=P,
        params=params, fall_test=fall_test,
    )


def contact_forces(problem: Problem, X: np.ndarray) -> np.ndarray:
    """The contact model's forces at states X (K, 23): (K, 4, 2), per contact point of
    :data:`CONTACT_FRAMES` its (tangential, normal) force, the impulse over the ring's step / h,
    at the problem's runtime parameters' values."""
    f = _contact_force(ModelParams.of(problem.params))
    X = np.atleast_2d(np.asarray(X, dtype=float))
    out = np.asarray(f.map(X.shape[0])(X.T, problem.theta))  # (4, 2 K); theta broadcast
    return out.reshape(4, X.shape[0], 2).transpose(1, 0, 2)


@functools.lru_cache(maxsize=8)
def _contact_force(mp: ModelParams) -> ca.Function:
    """The contact forces Function of :func:`walker_functions`, built once per model: metrics and
    drawings call :func:`contact_forces` many times on one walker."""
    return walker_functions(mp).contact_force
