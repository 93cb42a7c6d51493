"""example-robot-data's double pendulum driven to keep its first link turning: two winding angles.

    x  = (q1, q2, v1, v2, c_j...)          (one motor torque c_j per actuated joint j)
    dq = v dt
    dv = M(q)^-1 (S c - D v - C(q, v) v - g(q)) dt
    dc = -c / tau dt + (1 / tau) (u dt + sigma dw)
    q(x) = w (v1 - omega_target)^2

The model is ``example_robot_data.load("double_pendulum")``: two revolute-X joints (``joint1``
at the base, ``joint2`` the elbow), no limits, links of 0.267 and 0.332 kg. ``q = 0`` is
*upright*; hanging is ``q1 = pi, q2 = 0`` (linearised modes there 6.9 and 19.9 rad/s).

Route: the project's Pinocchio-to-CasADi bridge, :class:`periodic_ocp.dynamics.RigidBodyDynamics`
(its ABA, exact SX expressions), used directly. The legged builder (:mod:`periodic_ocp.legged`)
was not used: it is made for robots on the ground (contacts, falls, a height and speed cost of
the centre of mass, which cannot say "turn the first link at this rate"); what this problem
borrows from it is its actuator model, a first-order filter in front of each torque, written
out here in three lines.

Why a motor filter, not the torque itself, takes the noise (measured): with ``B(x) = [0;
M(q)^-1 S]`` (noise straight on the torques) B depends on the state, and the ring carries the
normaliser ``1/2 log det Sigma(x) = -log det M(q2) + const`` per node (method notes, section 1).
det M(q2) is 2.5 times larger at q2 = pi/2 than straight (7.35e-6 against 1.86e-5 kg^2 m^4), a
0.93-nat reward per node, 102 per period against a physical cost of about 23 per period: the
ring converged (42 iterations) with the elbow held at 1.53-1.60 rad, the cycle chosen by the
normaliser, not by the cost. With the filter B is constant, the normaliser is a constant, and
the cost chooses the cycle. The control cost ``|u|^2 / (2 sigma^2)`` is then on the motors'
input, in N m.

Defaults and their reasons (measured on the 2-core AMD EPYC machine; ``python -m
benchmarks.bench_double_pendulum``, ``docs/rotation.md``):

- ``actuated = ("joint1", "joint2")``: a fully actuated double pendulum, noise of rank 2.
  ``("joint2",)`` is the acrobot (the first joint passive and noiseless): at these defaults its
  rings converge (93-248 iterations) on violent cycles (v1 from -49 to 162 rad/s, cost 868-900
  per period, 80 times the fully actuated one's) whose nearest law loses 14 of 20 rollouts
  within 2,000 steps, and slower targets (one turn or half a turn a second) do no better
  (``docs/rotation.md``): it is offered, not tuned.
- ``damping``: the URDF's own joint damping, 0.05 N m s/rad on each joint (``model.damping``):
  turning at the target then takes about 0.6 N m, as much as gravity's largest torque on the
  first joint (0.75 N m), so the law has real work to do, as on the pendulum.
- ``target_rate = 4 pi`` rad/s (two turns a second), 1.8 times the slow mode (the pendulum's
  ratio is 2); ``period = 0.55`` s (one turn, a little under the target's rate, as the
  pendulum's optimum turns under its target) and ``N = 110`` (h = 5 ms, 1/10 of the fast mode's
  1/omega).
- ``tau_motor = 0.02`` s: h / tau = 1/4, the legged builder's ratio (the filter resolved by the
  Euler step).
- ``sigma2 = 0.01``, ``weight = 1``: at sigma2 = 0.04 and weight 0.05 the closed loop (nearest)
  cost 5.3 times the mean cycle's rate (23.5 against 4.4: the noise swamps the cycle); at
  sigma2 = 0.004 with weight 2 or 5, 2.2-2.4 times; at (0.01, 1), 3.5 times, with the least
  absolute noise per step of the three that leave a rate error worth correcting (all 20/20
  rollouts turning over 4,000 steps).
- Solved by its plan (:func:`solve_plan`): Ipopt on the exact singular-noise ring.

Both angles wind (``winding`` declares q1 and q2, turn 2 pi): an elbow that has gone round is
the same state, and the laws compare states modulo the turn. The closure turns the first angle
once per period and the elbow not at all (``closure_c = (2 pi, 0, ...)``). Two cycles are
found from the seeds (the benchmark): the elbow **folded** (q2 in [2.92, 3.36], the second link
laid back along the first; mean-cycle cost 10.2857 per period, the lower; seed 0, the default)
and **straight** (q2 in [-0.38, 0.39], cost 11.1851). The folded one is the cheaper mean cycle
(the centre of mass near the axis, so gravity hardly changes the rate: v1 in [11.35, 11.50]
against [10.24, 13.07]); the straight one is the cheaper closed loop under noise.
"""

from __future__ import annotations

import functools

import casadi as ca
import numpy as np

from ..dynamics import RigidBodyDynamics
from ..errors import InputError
from ..problem.plan import SolvePlan
from ..problem.problem import Problem, problem_from_expressions
from ..validation import finite_float, integer, positive_float

TURN = 2 * np.pi
JOINTS = ("joint1", "joint2")
STATE_NAMES = ("q1", "q2", "v1", "v2")
HANGING = np.array([np.pi, 0.0])  # q = 0 is upright in this URDF


@functools.lru_cache(maxsize=1)
def pinocchio_model():
    """example-robot-data's double pendulum model (a ``pinocchio.Model``; loaded once)."""
    import example_robot_data
    return example_robot_data.load("double_pendulum").model


def urdf_damping() -> np.ndarray:
    """The URDF's joint damping (2,) in N m s/rad."""
    return np.array(pinocchio_model().damping, dtype=float)


def _actuated(actuated) -> tuple:
    if isinstance(actuated, str) or not hasattr(actuated, "__iter__"):
        raise InputError("actuated", f"must be a tuple of joint names from {list(JOINTS)}, e.g. "
                                     f"('joint1', 'joint2') or ('joint2',) (the acrobot), got {actuated!r}")
    names = tuple(actuated)
    if not names:
        raise InputError("actuated", "must name at least one joint: the noise and the control enter there")
    for name in names:
        if name not in JOINTS:
            raise InputError("actuated", f"{name!r} is not a joint of the double pendulum; its joints are "
                                         f"{list(JOINTS)}")
    if len(set(names)) != len(names):
        raise InputError("actuated", f"names a joint twice: {names!r}")
    return tuple(j for j in JOINTS if j in names)  # the model's order


def _damping(damping) -> np.ndarray:
    if damping is None:
        return urdf_damping()
    arr = np.asarray(damping, dtype=float).reshape(-1) if not isinstance(damping, str) else np.array([np.nan])
    if arr.size == 1:
        arr = np.repeat(arr, 2)
    if arr.size != 2 or not np.all(np.isfinite(arr)) or np.any(arr < 0):
        raise InputError("damping", f"must be None (the URDF's {urdf_damping().tolist()}), a number >= 0 "
                                    f"or two numbers >= 0 (N m s/rad per joint), got {damping!r}")
    return arr


def dynamics_expressions(x: ca.SX, actuated: tuple, damping: np.ndarray, tau_motor: float, gravity=None):
    """The drift a(x) (n, 1) and the constant noise B (n, m) of the double pendulum in the symbol
    x (n, 1) = (q1, q2, v1, v2, one motor torque per actuated joint), through
    :class:`periodic_ocp.dynamics.RigidBodyDynamics` (``gravity`` (3,): default the model's)."""
    rb = RigidBodyDynamics(pinocchio_model(), gravity=gravity)
    m = len(actuated)
    q, v, c = x[0:2], x[2:4], x[4:4 + m]
    S = ca.DM(np.eye(2)[:, [JOINTS.index(j) for j in actuated]])
    tau = ca.mtimes(S, c) - ca.DM(damping) * v
    acc = rb.aba(q, v, tau)
    drift = ca.vertcat(v, acc, -c / tau_motor)
    noise = ca.DM(np.vstack([np.zeros((4, m)), np.eye(m) / tau_motor]))
    return drift, noise


def make_problem(actuated=("joint1", "joint2"), target_rate: float = 4 * np.pi, weight: float = 1.0,
                 sigma2: float = 0.01, damping=None, tau_motor: float = 0.02, N: int = 110,
                 period: float = 0.55) -> Problem:
    """The double pendulum kept turning. State (q1, q2, v1, v2, c...): the angles, their rates
    and one motor torque c_j (N m) per actuated joint; one control and noise channel per motor.

    Args:
        actuated: the joints with a motor and noise, a tuple from ``("joint1", "joint2")``;
            ``("joint2",)`` is the acrobot.
        target_rate: the first link's rate the cost asks for, rad/s, != 0 (its sign: the direction).
        weight: the rate error's cost weight w, > 0 (per (rad/s)^2 per second).
        sigma2: the motors' input noise variance sigma^2, > 0 ((N m)^2 s).
        damping: viscous joint damping, N m s/rad: None (the URDF's, 0.05 on each joint), one
            number >= 0 for both joints, or two.
        tau_motor: the motors' time constant, s, > 0.
        N, period: ring size and period (one turn of the first link; h = period / N).
    """
    actuated = _actuated(actuated)
    target_rate = finite_float("target_rate", target_rate)
    if target_rate == 0:
        raise InputError("target_rate", "must not be 0: the cost asks the first link to turn (its sign is "
                                        "the direction)")
    weight = positive_float("weight", weight)
    sigma2 = positive_float("sigma2", sigma2)
    damp = _damping(damping)
    tau_motor = positive_float("tau_motor", tau_motor)
    N = integer("N", N, 3)
    period = positive_float("period", period)
    m = len(actuated)
    x = ca.SX.sym("x", 4 + m)
    drift, noise = dynamics_expressions(x, actuated, damp, tau_motor)
    cost = weight * (x[2] - target_rate) ** 2
    direction = 1.0 if target_rate > 0 else -1.0
    names = STATE_NAMES + tuple(f"c{JOINTS.index(j) + 1}" for j in actuated)

    def initial_guess(N, period, rng):
        """The first link turning at one turn per period from hanging, the elbow straight, the
        motors off; with the rng, a random smooth once-per-period wobble of both angles
        (amplitudes up to 0.5 rad on the first, 1 rad on the elbow) and its velocities."""
        s = TURN * np.arange(N) / N
        a1, a2 = rng.uniform(-0.5, 0.5), rng.uniform(-1.0, 1.0)
        p1, p2 = rng.uniform(0, TURN, size=2)
        w = TURN / period
        q1 = HANGING[0] + direction * s + a1 * (np.sin(s + p1) - np.sin(p1))
        q2 = a2 * np.sin(s + p2)
        v1 = direction * w + a1 * w * np.cos(s + p1)
        v2 = a2 * w * np.cos(s + p2)
        return np.column_stack([q1, q2, v1, v2] + [np.zeros(N)] * m)

    return problem_from_expressions(
        "double_pendulum", x, drift, noise, cost,
        sigma=float(np.sqrt(sigma2)), state_names=names, N=N, period=period,
        initial_guess=initial_guess, closure_c=np.r_[direction * TURN, np.zeros(3 + m)],
        winding={"q1": TURN, "q2": TURN},
        params=dict(actuated=list(actuated), target_rate=target_rate, weight=weight, sigma2=sigma2,
                    damping=None if damping is None else damp.tolist(), tau_motor=tau_motor, N=N,
                    period=period),
    )


def solve_plan(actuated=("joint1", "joint2"), target_rate: float = 4 * np.pi, weight: float = 1.0,
               sigma2: float = 0.01, damping=None, tau_motor: float = 0.02, N: int = 110,
               period: float = 0.55) -> SolvePlan:
    """Ipopt on the exact singular-noise ring (the residuals outside the motors' noise are
    equality constraints). Why: under the default noise floor (1e-6) the damped Newton loop did
    not converge from the default seed in 600 iterations (three continuation stages, the
    inertia correction at 50-100 throughout, the cost still creeping down at 4.94); Ipopt on the
    exact ring converges in 29 iterations (0.4 s) and its posterior gives the laws."""
    return SolvePlan(options={"singular_noise": "exact", "backend": "ipopt"})
