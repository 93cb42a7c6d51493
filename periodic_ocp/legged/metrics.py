"""Measures of a legged robot's cycle, for any robot the builder makes: speed, heights,
penetration, stance and slip of each contact point, the contact forces' loads, and the loaded
slide (:func:`gait_metrics`).

Positions and velocities come from pinocchio's own kinematics (``framesForwardKinematics`` and
``getFrameVelocity``), not from the CasADi expressions the ring was solved with: an independent
oracle of the physics. The contact forces are the model's own (there is no other).
"""

from __future__ import annotations

from typing import Optional

import numpy as np

from ..errors import InputError
from .drawing import unfold
from ..problem.problem import Problem

# "Loaded" for the loaded slide: a normal force above this share of the cycle's mean total
# normal force (issue 20's definition). The mean total normal force is the weight when the
# robot never leaves the ground, so this is 2 % of the weight for a walk.
LOADED_SHARE = 0.02
# A contact point carrying at least this share of the weight is "loaded" for the stance and duty
# measures (gait_metrics' load_fraction) and the footfall diagram
LOAD_FRACTION = 0.1


def kinematics(legged, X: np.ndarray) -> dict:
    """Pinocchio's kinematics of the states X (K, n): the centre of mass's velocity (K, 3), the
    fall frame's height (K,), and per contact point its height (K, nc) and world horizontal
    velocity (K, nc)."""
    import pinocchio as pin

    robot = legged.robot
    model = robot.model
    data = model.createData()
    X = np.asarray(X, dtype=float)
    K, npos, nv = X.shape[0], robot.npos, model.nv
    frames = [model.getFrameId(f) for f in robot.contact_frames]
    fall = model.getFrameId(legged.fall_frame)
    out = {"com_velocity": np.zeros((K, 3)), "height": np.zeros(K), "z": np.zeros((K, len(frames))),
           "vx": np.zeros((K, len(frames)))}
    for k, x in enumerate(X):
        q, v = robot.configuration(x[:npos]), x[npos:npos + nv]
        pin.forwardKinematics(model, data, q, v)
        pin.updateFramePlacements(model, data)
        pin.centerOfMass(model, data, q, v)
        out["com_velocity"][k] = data.vcom[0]
        out["height"][k] = data.oMf[fall].translation[2]
        for j, fid in enumerate(frames):
            out["z"][k, j] = data.oMf[fid].translation[2]
            out["vx"][k, j] = pin.getFrameVelocity(model, data, fid, pin.LOCAL_WORLD_ALIGNED).linear[0]
    return out


def loaded_slide(Fn: np.ndarray, vx: np.ndarray, h: float, share: float = LOADED_SHARE) -> tuple:
    """Per contact point the distance it slides while loaded: ``sum |vx| h`` over the nodes where
    its normal force exceeds ``share`` of the cycle's mean total normal force. Fn, vx (K, nc).
    Returns (slide (nc,), loaded (K, nc) bool)."""
    threshold = share * float(np.mean(Fn.sum(axis=1)))
    loaded = Fn > threshold
    return np.sum(np.abs(vx) * loaded, axis=0) * h, loaded


def _range_excess(robot, X: np.ndarray) -> float:
    """The largest distance (rad or m) of a joint beyond its range, 0 inside."""
    first = robot.npos - len(robot.joint_names)
    Q = X[:, first:robot.npos]
    lo, hi = robot.ranges[:, 0], robot.ranges[:, 1]
    excess = np.maximum(Q - hi, lo - Q)
    excess = excess[:, np.isfinite(lo) | np.isfinite(hi)]
    return max(float(excess.max()) if excess.size else 0.0, 0.0)


def _over_a_stride(legged, X: np.ndarray, problem: Problem, loaded: np.ndarray, gap: np.ndarray,
                   threshold: float) -> tuple:
    """The ring's ``loaded`` (N, nc) and ``gap`` (N, nc) over a whole stride: a mirror ring is
    half a stride, a foot's stride its own ring then its image's (2N, nc); else the ring's."""
    if not legged.spec.mirror:
        return loaded, gap
    image = unfold(legged, X, 2)[len(X):]
    return (np.vstack([loaded, legged.contact_forces(image, problem)[:, :, 1] >= threshold]),
            np.vstack([gap, kinematics(legged, image)["z"] - legged.spec.ground.height]))


def gait_metrics(legged, X: np.ndarray, problem: Optional[Problem] = None, period: Optional[float] = None,
                 contact_height: float = 0.01, load_fraction: float = LOAD_FRACTION,
                 loaded_share: float = LOADED_SHARE) -> dict:
    """Physical measures of a cycle X (N, n) of ``legged``'s ring (one ring: one step with a
    mirror closure), at the runtime parameters of ``problem`` (default ``legged.problem``) and
    over ``period`` (default the problem's).

    Returns:
        - the centre of mass's forward speed (mean, min, max) and fastest descent
          (``com_vertical_speed_min``, the speed a landing has to stop);
        - ``height_ratio``: the fall frame's mean height over its standing height;
        - per contact point (dicts keyed by contact frame): its lowest height (negative:
          penetration), stance fraction (below ``contact_height``), slip while so low, highest
          lift; ``max_penetration_over_leg_length``;
        - ``step_length``: mean speed times the period;
        - ``max_angle_step``: h times the largest pitch or joint rate; ``max_range_excess``: how
          far a joint goes beyond its range. Steps of radians exploit the Euler step's error;
        - from the contact model's forces: per point the fraction of the cycle it carries at least
          ``load_fraction`` of the weight (``loaded_fraction``; ``duty_factor`` the same over a
          whole stride, the ring and its mirror image; ``swing_clearance`` the highest lift over
          the stride) and its slip while so loaded, peak normal forces over
          the weight (one point, and all together), ``airborne_fraction`` (all together below
          ``load_fraction`` of the weight), the largest force on a point above
          ``contact_height`` (the smoothing's force at a distance);
        - **the loaded slide**: per point ``sum |vx| h`` over the nodes whose normal force exceeds
          ``loaded_share`` of the cycle's mean total normal force, over the step length
          (``loaded_slide_over_step``), and the worst point's (``worst_loaded_slide_over_step``).
    """
    problem = legged.problem if problem is None else problem
    period = problem.period if period is None else float(period)
    X = np.asarray(X, dtype=float)
    robot = legged.robot
    names = robot.contact_frames
    N = X.shape[0]
    h = period / N
    kin = kinematics(legged, X)
    com_vx, com_vz, z, vx = kin["com_velocity"][:, 0], kin["com_velocity"][:, 2], kin["z"], kin["vx"]
    ground = legged.spec.ground.height
    gap = z - ground
    low = gap < contact_height
    step_length = float(np.mean(com_vx) * period)
    denominator = max(abs(step_length), 1e-12)
    weight = legged.weight
    F = legged.contact_forces(X, problem)  # (N, nc, 2)
    Fn = F[:, :, 1]
    total = Fn.sum(axis=1)
    loaded = Fn >= load_fraction * weight
    slide, _ = loaded_slide(Fn, vx, h, loaded_share)
    stride_loaded, stride_gap = _over_a_stride(legged, X, problem, loaded, gap, load_fraction * weight)
    rates = X[:, robot.npos + (2 if robot.nb == 3 else 0):robot.npos + robot.model.nv]

    def per_point(values):
        return dict(zip(names, np.asarray(values, dtype=float).tolist()))

    return {
        "com_speed_mean": float(com_vx.mean()), "com_speed_min": float(com_vx.min()),
        "com_speed_max": float(com_vx.max()), "com_vertical_speed_min": float(com_vz.min()),
        "height_ratio": float(kin["height"].mean() / legged.standing_height),
        "lowest_height": per_point(gap.min(axis=0)),
        "stance_fraction": per_point(low.mean(axis=0)),
        "slip_over_step_length": per_point(np.sum(np.abs(vx) * low, axis=0) * h / denominator),
        "max_lift": per_point(gap.max(axis=0)),
        "step_length": step_length,
        "max_penetration_over_leg_length": float(max(0.0, -gap.min()) / legged.leg_length),
        "max_angle_step": float(h * np.abs(rates).max()) if rates.size else 0.0,
        "max_range_excess": _range_excess(robot, X),
        "loaded_fraction": per_point(loaded.mean(axis=0)),
        "duty_factor": per_point(stride_loaded.mean(axis=0)),
        "swing_clearance": per_point(stride_gap.max(axis=0)),
        "loaded_slip_over_step_length": per_point(np.sum(np.abs(vx) * loaded, axis=0) * h / denominator),
        "peak_normal_force_over_weight": float(Fn.max() / weight),
        "peak_total_normal_force_over_weight": float(total.max() / weight),
        "airborne_fraction": float(np.mean(total < load_fraction * weight)),
        "max_force_at_a_distance_over_weight": float(np.max(np.where(gap > contact_height, Fn, 0.0)) / weight),
        "load_fraction": load_fraction,
        "loaded_slide_over_step": per_point(slide / denominator),
        "worst_loaded_slide_over_step": float(slide.max() / denominator),
        "loaded_share": loaded_share,
    }


def gait_distance(legged, A: np.ndarray, B: np.ndarray) -> tuple:
    """How far apart two rings A, B (N, n) are as gaits, whatever their phase: the largest state
    difference between A and B shifted by k nodes, minimised over the shifts (with a mirror
    closure over the two-ring unfolding: a ring started on the other leg is the same gait).
    Returns ``(distance, k)``."""
    cycles = 2 if legged.spec.mirror else 1
    SA, SB = unfold(legged, A, cycles), unfold(legged, B, cycles)
    if SA.shape != SB.shape:
        raise InputError("B", f"must have the shape of A {np.shape(A)}, got {np.shape(B)}")
    dist = [float(np.abs(SA - np.roll(SB, -k, axis=0)).max()) for k in range(SA.shape[0])]
    k = int(np.argmin(dist))
    return dist[k], k
