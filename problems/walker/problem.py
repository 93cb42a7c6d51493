"""The paper's 23-dimensional planar walker (section 5.2, Figs. 3-4) as a ring problem.

State (23): the base height z and trunk pitch, the six joint angles (left hip, knee, ankle, right
hip, knee, ankle) -- 8 positions, the horizontal position x dropped since nothing depends on it --
their 9 velocities (x included) and 6 first-order activations c with time constant 0.025 driven
by the 6 controls: ``dc = (u - c) / tau dt``, and the noise enters with the controls, so
``B = [0; I / tau]`` has rank 6. Joint torques are ``gain * c`` plus smooth joint-range torques
and a light viscous damping; the range springs are stiff (400 beyond the range), so the step
treats them linearly implicitly (``limit_implicit``, see :func:`make_problem`). The problem is
data for the legged builder (:func:`walker_spec`, built by :func:`periodic_ocp.legged.build`):
rigid-body dynamics from the pinocchio model of :mod:`.model` through
:class:`periodic_ocp.dynamics.RigidBodyDynamics`, ground contact at heel and toe by the
smoothed stochastic complementarity of :mod:`periodic_ocp.dynamics.contact`, evaluated at the
ring's own step h. With ``contact_compliance=0`` and ``clearance_weight=0`` the builder makes the
graph this module once built by hand, operation for operation (docs/legged.md).

Cost (eq. 11): ``q = (v_x - 2)^2 - 0.1 h_T + 0.01 |c|^2`` with v_x the centre-of-mass horizontal
velocity and h_T the height of the trunk's upper tip -- with one change: the height reward is
saturated smoothly above ``height_cap`` (6.25, a quarter above the standing tip height of 6), so
``h_T`` is replaced by ``h_T - w softplus((h_T - cap) / w)``. Below the cap (every posture with a
foot on the ground) this is eq. 11 to within ``w exp(-(cap - h_T)/w)``; above it the reward is
flat. Without it the ring likelihood is unbounded below (next paragraph). And one addition, the
foot-clearance term of :class:`periodic_ocp.legged.Clearance` (``clearance_weight`` 0.5,
``clearance_height`` 0.03, ``clearance_width`` 0.01): a heel or toe within about 3 cm of the
ground pays 0.5 (v_x)^2. Eq. 11 alone lets the landing heel slide 35 % of the step while loaded
and the swing toe drag along the ground; with the term the worst loaded slide is under 1 %
(docs/walker.md, the landing skid). Friction work (``friction_work``) removes the skid too, but
its cost depends on the contact forces and its Hessian library is 9.7 MB of C.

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
the step; coupled: under 2%). The contacts are slightly compliant (``contact_compliance`` r =
0.05: R = r / m added to each normal inverse mass): with both feet flat under straight legs the
rigid load split is undetermined and the coupled solve's forces jumped between the feet
(docs/legged.md).
"""

from __future__ import annotations

import dataclasses
import functools

import numpy as np

from ...errors import InputError
from ...legged import (Actuation, Clearance, ContactPoint, Cost, Fall, Ground, Height, Legged, LeggedSpec,
                       Ranges, build)
from ...problem.problem import Problem
from . import model as wm
from ...validation import finite_float, positive_float

POSITION_NAMES = ("z", "pitch", "left_hip", "left_knee", "left_ankle", "right_hip", "right_knee", "right_ankle")
VELOCITY_NAMES = ("vx", "vz", "pitch_rate", "left_hip_rate", "left_knee_rate", "left_ankle_rate",
                  "right_hip_rate", "right_knee_rate", "right_ankle_rate")
ACTIVATION_NAMES = ("c_left_hip", "c_left_knee", "c_left_ankle", "c_right_hip", "c_right_knee", "c_right_ankle")
STATE_NAMES = POSITION_NAMES + VELOCITY_NAMES + ACTIVATION_NAMES
# joint ranges (rad), our convention (see .model): hip > 0 swings the leg back, knee < 0
# is flexion (no hyperextension beyond a few degrees), ankle bounded both ways
JOINT_RANGES = {"hip": (-1.6, 0.8), "knee": (-2.4, 0.05), "ankle": (-0.7, 0.7)}
CONTACT_FRAMES = ("left_heel", "left_toe", "right_heel", "right_toe")


# the factory parameters that make the model (the rest pick the guess, or are runtime values)
_SPEC_PARAMS = ("N", "period", "closure", "gain", "sigma", "tau", "damping", "limit_stiffness", "limit_width",
                "friction", "height_cap", "height_width", "contact_coupling", "contact_iterations",
                "friction_smoothing", "friction_coupling", "limit_implicit", "friction_work",
                "contact_compliance", "clearance_weight", "clearance_height", "clearance_width")


def walker_spec(N: int = 80, period: float = 1.0, closure: str = "mirror", gain: float = 20.0, sigma: float = 3.0,
                tau: float = 0.025, damping: float = 0.5, limit_stiffness: float = 400.0, limit_width: float = 0.05,
                friction: float = 1.0, height_cap: float = 6.25, height_width: float = 0.1,
                contact_coupling: str = "newton", contact_iterations: int = 4, friction_smoothing: float = 0.02,
                friction_coupling: bool = True, limit_implicit: bool = True, friction_work: float = 0.0,
                contact_compliance: float = 0.05, clearance_weight: float = 0.5, clearance_height: float = 0.03,
                clearance_width: float = 0.01, speed: float = 2.0, contact_s: float = 0.3) -> LeggedSpec:
    """The walker as data for the legged builder (:mod:`periodic_ocp.legged`): the model of
    :mod:`.model`, heel and toe contacts on both feet, all six joints actuated, the ranges of
    :data:`JOINT_RANGES`, eq. 11's cost with the saturated height reward, and the mirror closure
    (``closure="mirror"``) or none (``"stride"``). The parameters are :func:`make_problem`'s."""
    return LeggedSpec(
        name="walker", robot=wm.build_model(),
        contacts=tuple(ContactPoint(f, f) for f in CONTACT_FRAMES),
        actuation=Actuation(gain=gain, tau=tau, damping=damping, sigma=sigma),
        ground=Ground(friction=friction, smoothing=contact_s, friction_smoothing=friction_smoothing,
                      coupling=contact_coupling, iterations=contact_iterations,
                      friction_coupling=bool(friction_coupling) and contact_coupling == "newton",
                      compliance=contact_compliance),
        ranges=Ranges(limits={f"{leg}_{joint}": JOINT_RANGES[joint] for leg in wm.LEGS for joint in JOINT_RANGES},
                      from_model=False, stiffness=limit_stiffness, width=limit_width, implicit=limit_implicit),
        cost=Cost(speed=speed, height=Height("trunk_tip", 0.1, cap=height_cap, width=height_width), effort=0.01,
                  friction_work=friction_work,
                  clearance=Clearance(clearance_weight, clearance_height, clearance_width) if clearance_weight else None),
        fall=Fall(frame="trunk_tip", height_fraction=0.5, penetration=0.05),
        mirror=(("left_", "right_"),) if closure == "mirror" else (), N=N, period=period)


def mirror_matrix() -> np.ndarray:
    """P (23, 23): swap the left and right legs (angles, rates and activations)."""
    return legged_of().robot.mirror_matrix()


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


def make_problem(N: int = 80, period: float = 1.0, closure: str = "mirror", speed: float = 2.0,
                 gain: float = 20.0, sigma: float = 3.0, tau: float = 0.025, damping: float = 0.5,
                 limit_stiffness: float = 400.0, limit_width: float = 0.05,
                 contact_s: float = None, friction: float = 1.0, guess: str = "gait",
                 height_cap: float = 6.25, height_width: float = 0.1,
                 contact_coupling: str = "newton", contact_iterations: int = 4,
                 friction_smoothing: float = 0.02, friction_coupling: bool = True,
                 limit_implicit: bool = True, guess_noise: float = 0.0, friction_work: float = 0.0,
                 contact_compliance: float = 0.05, clearance_weight: float = 0.5, clearance_height: float = 0.03,
                 clearance_width: float = 0.01) -> Problem:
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
    (:class:`periodic_ocp.simulation.simulate.Rollouts`), before the sinking body becomes a numerical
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
    contact_compliance = finite_float("contact_compliance", contact_compliance)
    if not 0.0 <= contact_compliance <= 1.0:
        raise InputError("contact_compliance", f"must be in [0, 1] (0: rigid), got {contact_compliance!r}")
    params = dict(N=N, period=period, closure=closure, speed=speed, gain=gain, sigma=sigma, tau=tau,
                  damping=damping, limit_stiffness=limit_stiffness, limit_width=limit_width,
                  contact_s=contact_s, friction=friction, guess=guess, height_cap=height_cap,
                  limit_implicit=limit_implicit, height_width=height_width, contact_coupling=contact_coupling,
                  contact_iterations=contact_iterations,
                  friction_smoothing=positive_float("friction_smoothing", friction_smoothing),
                  friction_coupling=bool(friction_coupling) and contact_coupling == "newton",
                  guess_noise=guess_noise, friction_work=finite_float("friction_work", friction_work),
                  contact_compliance=contact_compliance,
                  clearance_weight=finite_float("clearance_weight", clearance_weight),
                  clearance_height=positive_float("clearance_height", clearance_height),
                  clearance_width=positive_float("clearance_width", clearance_width))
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

    spec = dataclasses.replace(walker_spec(**{k: v for k, v in params.items() if k in _SPEC_PARAMS}),
                               guess=initial_guess)
    return build(spec, params=params, speed=speed, contact_s=contact_s).problem


def contact_forces(problem: Problem, X: np.ndarray) -> np.ndarray:
    """The contact model's forces at states X (K, 23): (K, 4, 2), per contact point of
    :data:`CONTACT_FRAMES` its (tangential, normal) force, the impulse over the ring's step / h,
    at the problem's runtime parameters' values."""
    return legged_of(problem).contact_forces(X, problem)


def legged_of(problem: Problem = None) -> Legged:
    """The builder's :class:`periodic_ocp.legged.Legged` of a walker problem (default: the
    default walker), built once per model: metrics and drawings call this many times."""
    params = {} if problem is None else problem.params
    model = {k: params[k] for k in _SPEC_PARAMS if k in params}
    return _legged(tuple(sorted(model.items())))


@functools.lru_cache(maxsize=8)
def _legged(model_params: tuple) -> Legged:
    return build(walker_spec(**dict(model_params)))
