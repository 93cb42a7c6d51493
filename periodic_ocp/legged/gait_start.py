"""The default start of a legged ring: a gait from the spec's contacts, its mirror closure and a
footfall pattern (:class:`.gait.Gait`), with the joints from inverse kinematics.

What it builds, node by node over the ring (:func:`gait_start`):

- the base at its standing height and pitch, moving forward at the target speed (a fixed base
  stays put and the feet walk a treadmill);
- each foot's path relative to the base: in stance it is still on the ground while the base
  moves on, so it slides back by the step ``speed * duty * stride`` centred on its standing
  place; in swing it comes forward on a cosine, lifted on a half sine;
- the joint angles by damped least squares on the contact points' (x, z) positions (Pinocchio's
  kinematics and frame Jacobians), warm-started node to node from the standing pose, so each
  knee keeps the direction it bends standing, and kept inside the joint ranges;
- the velocities by central differences around the ring, through the closure;
- the activations from inverse dynamics: ``rnea(q, v, a) + damping v`` met by the joints'
  torques ``gain c`` and the stance points' forces, the least-norm split (activations, and
  forces in body weights).

A foot whose path is out of the leg's reach is an error naming it and the step: a start that
cannot be drawn would only hand the optimiser a wrong pose.
"""

from __future__ import annotations

import dataclasses
from typing import Optional

import numpy as np

from ..errors import InputError
from ..problem.closure import predecessors, successors
from .drawing import legs
from .gait import DEFAULT_PATTERN, PATTERNS, STAND
from .robot import Robot
from .spec import LeggedSpec

# damping of the least squares (m): well under a step, far over the rounding of a Jacobian
IK_DAMPING = 1e-3
# the largest joint move of one iteration (rad): a Newton step past a joint's range would
# otherwise flip a knee through the straight leg
IK_MAX_STEP = 0.2
# a foot this far (in leg lengths) from its path after the iterations is out of reach
REACH_TOLERANCE = 0.02


@dataclasses.dataclass(frozen=True)
class PlacedLeg:
    """A leg (:func:`periodic_ocp.legged.drawing.legs`: a chain below the base) that carries
    contact points: ``contacts`` indices into the robot's contact frames, ``place`` ("LF", "RF",
    "LH", "RH"; "L", "R"; "A"), ``joint`` the index into ``robot.joint_names`` of its first joint."""

    contacts: tuple
    place: str
    joint: int


def find_legs(robot: Robot, q_standing: np.ndarray) -> list:
    """The robot's legs that carry contact points (:class:`PlacedLeg`; points on the base's own
    body are on none), placed by their points' standing positions relative to the base: front
    and hind by x, left and right by y (ties by the legs' order)."""
    index = {frame: k for k, frame in enumerate(robot.contact_frames)}
    chains = [leg for leg in legs(robot) if leg.contacts]
    points = robot.frame_positions(q_standing, robot.contact_frames)
    centre = [points[[index[c] for c in leg.contacts]].mean(axis=0) for leg in chains]

    def left_first(which):  # larger y first; a stable sort keeps the legs' order on a tie
        return sorted(which, key=lambda i: -round(centre[i][1], 9))

    if len(chains) == 4:
        by_x = sorted(range(4), key=lambda i: -centre[i][0])
        places = dict(zip(left_first(by_x[:2]), ("LF", "RF")))
        places.update(zip(left_first(by_x[2:]), ("LH", "RH")))
    elif len(chains) == 2:
        places = dict(zip(left_first(range(2)), ("L", "R")))
    else:
        places = {i: f"leg{i}" for i in range(len(chains))}
    return [PlacedLeg(tuple(index[c] for c in leg.contacts), places[i], robot.joint_names.index(leg.root))
            for i, leg in enumerate(chains)]


def contact_phases(robot: Robot, spec: LeggedSpec, placed: list) -> tuple:
    """(phases (K,) per contact point, duty): the gait's phase of each contact point (NaN for a
    point on the base) and the stance share. Errors name the field: a pattern for another number
    of legs, a contact without a phase, a mirror closure the phases break."""
    gait = spec.gait
    names = [c.name for c in spec.contacts]
    unknown = sorted(set(gait.phases) - set(names))
    if unknown:
        raise InputError("gait.phases", f"names no contact point: {unknown}; the contacts: {names}")
    table = PATTERNS.get(len(placed), {})
    pattern = gait.pattern or (None if gait.phases else DEFAULT_PATTERN.get(len(placed)))
    if pattern is not None and pattern not in table:
        raise InputError("gait.pattern", f"{pattern!r} is not a gait of {len(placed)} legs (the chains below "
                                         f"the base that carry contact points); patterns for it: {sorted(table) or 'none'}; "
                                         "give gait.phases per contact instead")
    by_place, duty = table[pattern] if pattern is not None else ({}, 0.5)
    phases = np.full(len(names), np.nan)
    for leg in placed:
        given = [gait.phases[names[k]] for k in leg.contacts if names[k] in gait.phases]
        for k in leg.contacts:
            phase = gait.phases.get(names[k], given[0] if given else by_place.get(leg.place))
            if phase is None:
                raise InputError("gait.phases", f"gives no phase for contact {names[k]!r} (nor for another "
                                                f"point of its leg); give one for every leg")
            phases[k] = phase
    if spec.mirror:
        _check_mirror(robot, placed, phases, names, pattern)
    return phases, gait.duty if gait.duty is not None else duty


def _check_mirror(robot: Robot, placed: list, phases: np.ndarray, names: list, pattern) -> None:
    """A ring with a mirror closure is half a stride: each leg's mirror image must be half a
    stride behind it."""
    by_joint = {leg.joint: leg for leg in placed}
    for leg in placed:
        image = by_joint.get(robot.mirror[leg.joint])
        gap = None if image is None else (phases[image.contacts[0]] - phases[leg.contacts[0]]) % 1.0
        if gap is None or abs(gap - 0.5) > 1e-9:
            what = f"the pattern {pattern!r}" if pattern else "gait.phases"
            raise InputError("gait", f"{what} does not fit the mirror closure: the ring is half a stride, so the "
                                     f"mirror image of contact {names[leg.contacts[0]]!r} must be half a stride "
                                     f"behind it; use mirror=() (a ring of one stride) for this gait")


def foot_paths(base_points: np.ndarray, phases: np.ndarray, duty: float, step: float, lift: float,
               times: np.ndarray, stride: float) -> np.ndarray:
    """(N, K, 2) each contact point's (x, z) at ``times`` (N,) relative to a base at x = 0, from
    its standing place ``base_points`` (K, 2): in stance from ``+step/2`` back to ``-step/2``, in
    swing forward on a cosine, ``lift`` up on a half sine. A point of NaN phase stays put."""
    out = np.repeat(base_points[None], len(times), axis=0)
    for k, phase in enumerate(phases):
        if np.isnan(phase):
            continue
        ph = np.mod(times / stride - phase, 1.0)
        stance = ph < duty
        s = np.where(stance, ph / duty, (ph - duty) / (1.0 - duty))
        out[:, k, 0] += np.where(stance, step / 2 - s * step, -step / 2 + step * (1 - np.cos(np.pi * s)) / 2)
        out[:, k, 1] += np.where(stance, 0.0, lift * np.sin(np.pi * s))
    return out


def stance_mask(phases: np.ndarray, duty: float, times: np.ndarray, stride: float) -> np.ndarray:
    """(N, K) True where a contact point is in stance (a point of NaN phase never is)."""
    ph = np.mod(times[:, None] / stride - np.nan_to_num(phases, nan=0.0)[None], 1.0)
    return (ph < duty) & ~np.isnan(phases)[None]


def inverse_kinematics(robot: Robot, q: np.ndarray, targets: np.ndarray, active: np.ndarray,
                       iterations: int = 60) -> tuple:
    """The configuration (nq,) nearest ``q`` putting the contact points ``active`` (indices) at
    ``targets`` (len(active), 2) in world (x, z), moving only the joints after the base, inside
    their ranges; and the largest residual (m). Damped least squares on Pinocchio's frame
    Jacobians (LOCAL_WORLD_ALIGNED rows x and z)."""
    import pinocchio as pin
    model, data = robot.model, robot.model.createData()
    frames = [model.getFrameId(robot.contact_frames[k]) for k in active]
    cols = np.arange(robot.nb, model.nv)
    lo, hi = robot.ranges[:, 0], robot.ranges[:, 1]
    q = q.copy()

    def residual():
        pin.framesForwardKinematics(model, data, q)
        return np.concatenate([t - data.oMf[f].translation[[0, 2]] for f, t in zip(frames, targets)])

    for _ in range(iterations):
        err = residual()
        if np.abs(err).max() < 1e-9:
            break
        J = np.vstack([pin.computeFrameJacobian(model, data, q, f, pin.LOCAL_WORLD_ALIGNED)[[0, 2]][:, cols]
                       for f in frames])
        dq = J.T @ np.linalg.solve(J @ J.T + IK_DAMPING ** 2 * np.eye(len(err)), err)
        dq *= min(1.0, IK_MAX_STEP / max(np.abs(dq).max(), 1e-300))
        q[cols] = np.clip(q[cols] + dq, lo, hi)
    return q, float(np.abs(residual()).max())


def ring_rates(Z: np.ndarray, P: Optional[np.ndarray], h: float) -> np.ndarray:
    """Central differences (N, n) of the ring Z (N, n) through the closure ``x_N = P x_0``."""
    P, c = (np.eye(Z.shape[1]) if P is None else P), np.zeros(Z.shape[1])
    return (successors(Z, P, c) - predecessors(Z, P, c)) / (2 * h)


def activations(robot: Robot, spec: LeggedSpec, Q: np.ndarray, V: np.ndarray, A: np.ndarray,
                stance: np.ndarray) -> np.ndarray:
    """(N, m) activations from inverse dynamics: per node ``rnea(q, v, a) + damping v`` (the
    joints' rows) equals ``S^T gain c`` plus the stance points' (x, z) forces through their
    Jacobians, the least-norm solution in (c, forces in body weights)."""
    import pinocchio as pin
    model, data = robot.model, robot.model.createData()
    nv, nb = model.nv, robot.nb
    S = np.zeros((nv, len(robot.actuated)))
    S[nb + np.asarray(robot.actuated), np.arange(len(robot.actuated))] = robot.gains
    frames = [model.getFrameId(f) for f in robot.contact_frames]
    out = np.zeros((len(Q), len(robot.actuated)))
    for k, (q, v, a) in enumerate(zip(Q, V, A)):
        rhs = pin.rnea(model, data, q, v, a).copy()
        rhs[nb:] += spec.actuation.damping * v[nb:]
        pin.computeJointJacobians(model, data, q)
        pin.updateFramePlacements(model, data)
        J = [pin.getFrameJacobian(model, data, frames[i], pin.LOCAL_WORLD_ALIGNED)[[0, 2]].T * robot.weight
             for i in np.flatnonzero(stance[k])]
        y = np.linalg.lstsq(np.hstack([S] + J), rhs, rcond=None)[0]
        out[k] = y[:S.shape[1]]
    return out


def gait_start(robot: Robot, spec: LeggedSpec, standing: np.ndarray, leg_length: float,
               N: int, period: float, speed: float, P: Optional[np.ndarray]) -> np.ndarray:
    """The start (N, n) of the ring (the module docstring has what it is)."""
    gait, npos, nv = spec.gait, robot.npos, robot.model.nv
    if gait.pattern == STAND:
        x0 = standing.copy()
        if robot.nb == 3:
            x0[npos] = speed
        return np.tile(x0, (N, 1))
    q_stand = robot.configuration(standing[:npos])
    phases, duty = contact_phases(robot, spec, find_legs(robot, q_stand))
    stride = period * (2 if spec.mirror else 1)
    step = speed * duty * stride
    lift = gait.lift if gait.lift is not None else 0.15 * leg_length
    times = np.arange(N) * period / N
    base_points = robot.frame_positions(q_stand, robot.contact_frames)[:, [0, 2]]
    paths = foot_paths(base_points, phases, duty, step, lift, times, stride)
    active = np.flatnonzero(~np.isnan(phases))
    Q = np.zeros((N, robot.model.nq))
    q = q_stand
    for k in range(N):
        q, residual = inverse_kinematics(robot, q, paths[k, active], active)
        if residual > REACH_TOLERANCE * leg_length:
            raise InputError("gait", f"the start's foot paths are out of the legs' reach: {residual:.3g} m off at "
                                     f"node {k} (a step of {step:.3g} m, a lift of {lift:.3g} m, the leg "
                                     f"{leg_length:.3g} m); lower the target speed or the period, give "
                                     "gait.duty, gait.lift, or a guess")
        Q[k] = q
    X = np.zeros((N, len(robot.state_names)))
    X[:, :npos] = Q[:, 1:] if robot.nb == 3 else Q
    rates = ring_rates(X, P, period / N)[:, :npos]  # the positions' (a planar base's x is not one)
    X[:, npos:npos + nv] = rates if robot.nb == 0 else np.column_stack([np.full(N, speed), rates])
    V = X[:, npos:npos + nv]
    A = ring_rates(X, P, period / N)[:, npos:npos + nv]
    X[:, npos + nv:] = activations(robot, spec, Q, V, A, stance_mask(phases, duty, times, stride))
    return X
