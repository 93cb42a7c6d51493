"""A legged robot's CasADi expressions: drift, noise, cost and contact forces, from a resolved
:class:`.robot.Robot` and its :class:`.spec.LeggedSpec`.

State x (n,) = positions (the planar base's z and pitch, then the joints; the forward position x
dropped), velocities (all nv, x's included) and the activations c (m,). Runtime parameters theta
(2,) = (target speed, contact smoothing s). Every operation is the hand-built walker's, in its
order, so the paper's walker built from its spec is the same CasADi graph.
"""

from __future__ import annotations

from typing import NamedTuple

import casadi as ca
import numpy as np

from ..dynamics import RigidBodyDynamics
from ..dynamics.contact import ContactParams, contact_impulses
from ..errors import InputError
from .robot import Robot
from .spec import LeggedSpec

RUNTIME_PARAMS = ("speed", "contact_s")


class LeggedFunctions(NamedTuple):
    """The expressions in ``x`` (n,) and ``theta`` (2,): ``drift`` (n,), ``noise`` B (n, m),
    ``cost`` (scalar), and ``contact_force``, a Function (x, theta) -> (K, 2): per contact point
    its (tangential, normal) force, the impulse over the step / h."""

    x: ca.SX
    theta: ca.SX
    drift: ca.SX
    noise: ca.DM
    cost: ca.SX
    contact_force: ca.Function


class Terms(NamedTuple):
    """What an extra cost term (``Cost.extra``) may use: the state's parts, the configuration q
    (nq,; the dropped x is 0), the centre-of-mass velocity (3,), ``frame_position(name)`` (3,),
    the contact forces (2K,: tangential, normal per point), the contact points' velocities
    before the step (2K,: x, z per point) and after it (``contact_velocities_after``, 2K,)."""

    x: ca.SX
    theta: ca.SX
    q: ca.SX
    v: ca.SX
    c: ca.SX
    com_velocity: ca.SX
    frame_position: object
    contact_forces: ca.SX
    contact_velocities: ca.SX
    contact_velocities_after: ca.SX


def softplus_unit(u):
    """log(1 + exp(u)), written so that neither branch overflows."""
    return ca.if_else(u > 0, u + ca.log1p(ca.exp(-u)), ca.log1p(ca.exp(u)), True)


def soft_range(theta, lo, hi, stiffness, width):
    """A C-infinity joint-range torque: zero inside [lo, hi], growing linearly with slope
    ``stiffness`` beyond, smoothed over ``width`` (softplus). An infinite side has no spring."""
    def softplus(t):
        return width * softplus_unit(t / width)
    upper = softplus(theta - hi) if np.isfinite(hi) else 0
    lower = softplus(lo - theta) if np.isfinite(lo) else 0
    return -stiffness * (upper - lower)


def _uniform(values: np.ndarray):
    """One float when every entry is the same (so the graph multiplies by a scalar), else a DM."""
    return float(values[0]) if np.all(values == values[0]) else ca.DM(values)


def _joint_torques(robot: Robot, spec: LeggedSpec, h: float, qr, v, c):
    """Generalised torques (nv,) from the activations, the range springs and the damping, the
    local range stiffness K (nv,) and the configuration q (nq,)."""
    nb, nj = robot.nb, len(robot.joint_names)
    rs = spec.ranges
    q = ca.vertcat(0, qr) if nb == 3 else qr  # x position dropped: nothing depends on it
    joints = qr[nb - 1:] if nb == 3 else qr
    rates = v[nb:]
    gain = _uniform(robot.gains)
    if robot.actuated == tuple(range(nj)):
        drive = gain * c
    else:
        drive = ca.SX.zeros(nj)
        for k, j in enumerate(robot.actuated):
            drive[j] = (gain if isinstance(gain, float) else robot.gains[k]) * c[k]
    tau_joint = drive - spec.actuation.damping * rates
    stiffness = []  # the range torque's local stiffness -d tau / d theta per joint (>= 0)
    for k in range(nj):
        lo, hi = robot.ranges[k]
        if not (np.isfinite(lo) or np.isfinite(hi)):
            stiffness.append(ca.SX(0))
            continue
        t_range = soft_range(joints[k], lo, hi, rs.stiffness, rs.width)
        tau_joint[k] += t_range
        stiffness.append(-ca.jacobian(t_range, joints[k]))
    K = ca.vertcat(*([0] * nb), *stiffness) if rs.implicit else ca.SX.zeros(robot.model.nv)
    base = [ca.vertcat(*([0] * nb))] if nb else []
    tau_gen = ca.vertcat(*base, tau_joint) - h * K * v  # the implicit spring's velocity term
    return q, K, tau_gen


def _contact_kinematics(robot: Robot, spec: LeggedSpec, h: float, rb, qr, v, q, K, tau_gen):
    """Free acceleration (nv,), ``M^-1 J^T`` (nv, 2K), the Delassus matrix (2K, 2K), per
    contact point its position, velocity and free acceleration (x and z rows, (2,) each), and
    the points' Jacobian J (2K, nv)."""
    nb = robot.nb
    implicit = spec.ranges.implicit
    nle = rb.nonlinear_effects(q, v)
    # one factorisation of M + h^2 K serves the free acceleration and M^-1 J^T
    Js = [rb.frame_jacobian(q, frame)[[0, 2], :] for frame in robot.contact_frames]
    Jall = ca.vertcat(*Js)  # (2K, nv): rows x, z of each contact
    sol = rb.mass_solve(q, ca.horzcat(tau_gen - nle, Jall.T), h ** 2 * K if implicit else None)
    a_free, Minv_Jt = sol[:, 0], sol[:, 1:]
    qdot = v[1:] if nb == 3 else v
    pos, vel, acc = [], [], []
    for frame, J in zip(robot.contact_frames, Js):
        p = rb.frame_position(q, frame)[[0, 2]]
        pdot = ca.mtimes(J, v)
        # d/dt (J v) = J a + (dJ/dt) v, and nothing depends on x, so dJ/dt = (d(J v)/d qr) qr-dot
        Jdot_v = ca.mtimes(ca.jacobian(pdot, qr), qdot)
        pos.append(p)
        vel.append(pdot)
        acc.append(ca.mtimes(J, a_free) + Jdot_v)
    delassus = ca.mtimes(Jall, Minv_Jt)
    return a_free, Minv_Jt, delassus, pos, vel, acc, Jall


def _contact_impulses(robot: Robot, spec: LeggedSpec, h: float, theta, kin):
    """The contact points' impulses (2K,), (x, z) per point, over one step h."""
    a_free, Minv_Jt, delassus, pos, vel, acc = kin[:6]
    g = spec.ground
    nc = len(robot.contact_frames)
    # the ring's edges are explicit Euler steps, so the contact aims at the gap two steps ahead
    params = ContactParams(s=theta[1], mu=g.friction, eps=g.friction_smoothing, integrator="explicit",
                           decoupled=g.coupling == "decoupled", sweeps=int(g.iterations), coupled_solver="newton",
                           friction_coupling=g.friction_coupling and g.coupling == "newton",
                           normal_compliance=g.compliance / sum(i.mass for i in robot.model.inertias))
    z = ca.vertcat(*[p[1] for p in pos])
    if g.height != 0:
        z = z - g.height
    vn = ca.vertcat(*[w[1] for w in vel])
    vt = ca.vertcat(*[w[0] for w in vel])
    an = ca.vertcat(*[a[1] for a in acc])
    at = ca.vertcat(*[a[0] for a in acc])
    A_n = ca.vertcat(*[delassus[2 * k + 1, 2 * k + 1] for k in range(nc)])
    A_t = ca.vertcat(*[delassus[2 * k, 2 * k] for k in range(nc)])
    order = [2 * k + 1 for k in range(nc)] + [2 * k for k in range(nc)]  # (n_1..n_K, t_1..t_K)
    lam_n, lam_t = contact_impulses(z, vn, vt, an, at, A_n, A_t, h, params,
                                    delassus=None if params.decoupled else delassus[order, order])
    return ca.vertcat(*[ca.vertcat(lam_t[k], lam_n[k]) for k in range(nc)])


def _cost(robot: Robot, spec: LeggedSpec, rb, x, theta, q, v, c, lam, h, point_velocities):
    """The state cost q(x) of :class:`.spec.Cost`, its terms summed in the documented order."""
    cs = spec.cost
    com_v = rb.center_of_mass_velocity(q, v)
    cost = 0
    if cs.speed_weight:
        term = (com_v[0] - theta[0]) ** 2
        cost = term if cs.speed_weight == 1 else cs.speed_weight * term
    if cs.height is not None and cs.height.weight:
        H = cs.height
        height = rb.frame_position(q, robot.frame(spec, H.frame))[2]
        if H.target is not None:
            cost = cost + H.weight * (height - H.target) ** 2
        else:
            # eq. 11's height reward, saturated smoothly above the cap (see Height)
            reward = height if H.cap is None else height - H.width * softplus_unit((height - H.cap) / H.width)
            cost = cost - H.weight * reward
    if cs.posture and cs.posture_weight:
        names = robot.position_names
        err = ca.vertcat(*[x[names.index(j)] - a for j, a in cs.posture.items()])
        cost = cost + cs.posture_weight * ca.sumsqr(err)
    if cs.effort:
        cost = cost + cs.effort * ca.sumsqr(c)
    before, after = point_velocities
    if cs.friction_work:
        # Coulomb's sliding power mu F_n |vbar| at the mid-step slip velocity, smoothed at eps and
        # zero at rest (see Cost.friction_work); rows 2k are tangential, 2k + 1 normal
        mu, eps = spec.ground.friction, spec.ground.friction_smoothing
        power = 0
        for k in range(len(robot.contact_frames)):
            slip = (before[2 * k] + after[2 * k]) / 2
            power = power + mu * (lam[2 * k + 1] / h) * (ca.sqrt(slip ** 2 + eps ** 2) - eps)
        cost = cost + cs.friction_work * power
    if cs.clearance is not None and cs.clearance.weight:
        cl = cs.clearance  # rows 2k of the velocities are horizontal, 2k + 1 vertical
        clear = 0
        for k, frame in enumerate(robot.contact_frames):
            gap = rb.frame_position(q, frame)[2] - spec.ground.height
            near = 1 / (1 + ca.exp((gap - cl.height) / cl.width))
            speed2 = before[2 * k] ** 2 + (cl.vertical * before[2 * k + 1] ** 2 if cl.vertical else 0)
            clear = clear + near * speed2
        cost = cost + cl.weight * clear
    if cs.extra:
        terms = Terms(x, theta, q, v, c, com_v, lambda frame: rb.frame_position(q, frame), lam / h, before, after)
        for name, fn in cs.extra.items():
            term = fn(terms)
            if not isinstance(term, (ca.SX, float, int)) or (isinstance(term, ca.SX) and term.shape != (1, 1)):
                raise InputError(f"cost.extra[{name!r}]", "must return a scalar casadi.SX expression")
            cost = cost + term
    return ca.SX(cost) if not isinstance(cost, ca.SX) else cost


def legged_functions(robot: Robot, spec: LeggedSpec, h: float) -> LeggedFunctions:
    """The robot's expressions at the Euler step h (a pure function of its inputs)."""
    rb = RigidBodyDynamics(robot.model)
    npos, nv, m = robot.npos, robot.model.nv, len(robot.actuated)
    x = ca.SX.sym("x", npos + nv + m)
    qr, v, c = x[:npos], x[npos:npos + nv], x[npos + nv:]
    q, K, tau_gen = _joint_torques(robot, spec, h, qr, v, c)
    kin = _contact_kinematics(robot, spec, h, rb, qr, v, q, K, tau_gen)
    # the runtime parameters: every speed and every smoothing of a recipe's homotopy share one
    # compiled library (a new value rebinds the ring instead of compiling for minutes)
    theta = ca.SX.sym("theta", len(RUNTIME_PARAMS))
    lam = _contact_impulses(robot, spec, h, theta, kin)
    nc = len(robot.contact_frames)
    contact_force = ca.Function("contact_force", [x, theta], [ca.reshape(lam / h, 2, nc).T])  # (K, 2) per state
    a_free, Minv_Jt = kin[0], kin[1]
    vdot = a_free + ca.mtimes(Minv_Jt, lam) / h
    tau = _uniform(robot.taus)
    qdot = v[1:] if robot.nb == 3 else v
    drift = ca.vertcat(qdot, vdot, -c / tau)
    noise = ca.DM(np.vstack([np.zeros((npos + nv, m)), np.diag(1.0 / robot.taus) if not isinstance(tau, float)
                             else np.eye(m) / tau]))
    # the contact points' (x, z) velocities before the step and after it (v + h vdot)
    before = ca.vertcat(*kin[4])
    velocities = (before, before + h * ca.mtimes(kin[6], vdot)) \
        if (spec.cost.friction_work or spec.cost.extra or spec.cost.clearance is not None) else (None, None)
    cost = _cost(robot, spec, rb, x, theta, q, v, c, lam, h, velocities)
    return LeggedFunctions(x, theta, drift, noise, cost, contact_force)
