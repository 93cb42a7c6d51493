"""Measures of a walker cycle: gait metrics (speed, heights, stance, slip, contact loads), the
trunk tip's height, the robustness study's failure test, the simulator's fall test
(:func:`fall_test`, the walker problem's ``fall_test``), and unfolding and comparing gaits."""

from __future__ import annotations

import functools

import casadi as ca
import numpy as np

from ...dynamics import RigidBodyDynamics
from ...errors import InputError
from ...problem import Problem
from . import model as wm
from .problem import CONTACT_FRAMES, JOINT_RANGES, POSITION_NAMES, STATE_NAMES, contact_forces, mirror_matrix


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


def trunk_tip_height(X: np.ndarray) -> np.ndarray:
    """Height of the trunk's upper tip for states X (R, 23): (R,)."""
    return _body_heights(X)[:, 0]


def body_weight() -> float:
    """The walker's total weight (its model's masses times g = 9.81)."""
    return float(sum(inertia.mass for inertia in wm.build_model().inertias) * 9.81)


STANDING_TIP = wm.SEGMENTS["trunk"][1] + wm.SEGMENTS["thigh"][1] + wm.SEGMENTS["shin"][1]


def fallen(X: np.ndarray, fraction: float = 0.5) -> np.ndarray:
    """The robustness study's failure test: the trunk tip below ``fraction`` of its standing
    height (6), or the state non-finite. X (R, 23) -> (R,) bool."""
    return _fell(X, fraction, None)


def _fell(X: np.ndarray, fraction: float, penetration) -> np.ndarray:
    """:func:`fallen` (the trunk tip below ``fraction`` of standing, or X non-finite), and with a
    ``penetration`` also a contact point deeper than that below the ground. X (R, 23) -> (R,)."""
    X = np.atleast_2d(np.asarray(X, dtype=float))
    ok = np.all(np.isfinite(X), axis=1)
    out = ~ok
    if ok.any():  # one CasADi call for the tip and the four points: the simulator calls this every step
        H = _body_heights(X[ok])
        low = H[:, 0] < fraction * STANDING_TIP
        out[ok] = low if penetration is None else low | (H[:, 1:].min(axis=1) < -penetration)
    return out


# How deep a contact point (heel or toe) may be below the ground before the walker counts as
# fallen through it: 5 % of the leg length (thigh + shin = 4), i.e. 0.2. The contact model is a
# smoothed complementarity, so a foot in stance sits slightly below the ground, but a rigid foot
# sinking a twentieth of a leg is a fall through the ground, not a smoothed contact. The converged gait (notebooks/data/walker_kkt_means.npz) penetrates at most 0.0164,
# 0.41 % of the leg length (gait_metrics' max_penetration_over_leg_length 0.0041; docs/walker.md:
# 0.42 %), so the bound is 12 times the gait's own deepest point.
FALL_PENETRATION = 0.05 * (wm.SEGMENTS["thigh"][1] + wm.SEGMENTS["shin"][1])


def contact_point_heights(X: np.ndarray) -> np.ndarray:
    """Heights of the contact points :data:`CONTACT_FRAMES` (the heel and toe of each foot, those
    the contact model uses) for states X (R, 23): (R, 4); negative below the ground."""
    return _body_heights(X)[:, 1:]


def _body_heights(X: np.ndarray) -> np.ndarray:
    """For states X (R, 23) the trunk tip's height and the contact points' (R, 1 + 4)."""
    X = np.atleast_2d(np.asarray(X, dtype=float))
    if len(X) == 0:
        return np.zeros((0, 1 + len(CONTACT_FRAMES)))
    return _mapped_heights(len(X))(X[:, :8].T).full().T


@functools.lru_cache(maxsize=1)
def _heights_function() -> ca.Function:
    """The positions qr (8,) (x dropped) -> the heights of the trunk tip and of the contact
    points (1 + 4,), built once."""
    rb = RigidBodyDynamics(wm.build_model())
    qr = ca.SX.sym("qr", 8)
    q = ca.vertcat(0, qr)
    frames = ("trunk_tip",) + CONTACT_FRAMES
    return ca.Function("body_heights", [qr], [ca.vertcat(*[rb.frame_position(q, f)[2] for f in frames])])


@functools.lru_cache(maxsize=16)
def _mapped_heights(R: int) -> ca.Function:
    """:func:`_heights_function` mapped over R columns, kept per R: building a map costs more
    than evaluating it, and the simulator calls the fall test every step with the same number of
    running rollouts."""
    return _heights_function().map(R)


def fall_test(X: np.ndarray) -> np.ndarray:
    """The walker's fall test, the problem's ``fall_test`` (the simulator stops a rollout it
    flags): :func:`fallen` (the trunk tip below half its standing height, or the state
    non-finite), or a contact point more than :data:`FALL_PENETRATION` below the ground.
    X (R, 23) -> (R,) bool."""
    return _fell(X, 0.5, FALL_PENETRATION)
