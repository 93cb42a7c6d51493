"""Measures of a walker cycle: gait metrics (speed, heights, stance, slip, contact loads), the
trunk tip's height, the robustness study's failure test, the simulator's fall test
(:func:`fall_test`, the walker problem's ``fall_test``), and unfolding and comparing gaits."""

from __future__ import annotations

import numpy as np

from ...legged import metrics as generic
from ...legged.drawing import unfold as unfold_cycles
from ...problem.problem import Problem
from . import model as wm
from .problem import legged_of


def gait_metrics(X: np.ndarray, period: float, contact_height: float = 0.01, problem: Problem = None,
                 load_fraction: float = 0.1) -> dict:
    """Physical measures of a walker cycle X (N, 23) of one step (mirror ring) of ``period``:
    :func:`periodic_ocp.legged.metrics.gait_metrics` on the walker (``problem``, default the
    default walker: its contact forces at the problem's runtime parameters), with the fall
    frame's height ratio also under its walker name, ``tip_height_ratio`` (the trunk tip's mean
    height over standing).

    The measures: the centre-of-mass speed and fastest descent, per contact point its lowest
    height, stance fraction, slip and lift, the penetration over the leg length, the Euler
    step's resolution checks (``max_angle_step``, ``max_range_excess``), the contact loads and
    the airborne fraction, and the loaded slide (``worst_loaded_slide_over_step``: per point
    the distance it slides while its normal force exceeds 2 % of the cycle's mean total normal
    force, over the step length).
    """
    out = generic.gait_metrics(legged_of(problem), X, problem=problem, period=period,
                               contact_height=contact_height, load_fraction=load_fraction)
    out["tip_height_ratio"] = out["height_ratio"]
    return out


def unfold(X: np.ndarray, steps: int = 2) -> np.ndarray:
    """The mirror ring's one step (N, 23) unfolded into ``steps`` steps (steps N, 23): each next
    step is the previous one with the legs swapped (``P x``)."""
    return unfold_cycles(legged_of(), X, steps)


def gait_distance(A: np.ndarray, B: np.ndarray) -> tuple[float, int]:
    """How far apart two one-step rings A, B (N, 23) are as gaits, whatever their phase: the
    largest state difference between A's stride and B's stride shifted by k nodes, minimised over
    the 2N shifts (a ring started k nodes later, or on the other leg, is the same gait). Returns
    ``(distance, k)``. The ring's nodes carry no phase of their own (the likelihood is invariant
    under rotating them), so starts reach the same gait at different phases."""
    return generic.gait_distance(legged_of(), A, B)


def trunk_tip_height(X: np.ndarray) -> np.ndarray:
    """Height of the trunk's upper tip for states X (R, 23): (R,)."""
    return _body_heights(X)[:, 0]


def body_weight() -> float:
    """The walker's total weight (its model's masses times g = 9.81)."""
    return legged_of().weight


STANDING_TIP = wm.SEGMENTS["trunk"][1] + wm.SEGMENTS["thigh"][1] + wm.SEGMENTS["shin"][1]


def fallen(X: np.ndarray, fraction: float = 0.5) -> np.ndarray:
    """The robustness study's failure test: the trunk tip below ``fraction`` of its standing
    height (6), or the state non-finite. X (R, 23) -> (R,) bool."""
    return legged_of().problem.fall_test.test(X, fraction * STANDING_TIP, None)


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
    """For states X (R, 23) the trunk tip's height and the contact points' (R, 1 + 4): the
    builder's fall test's heights."""
    return legged_of().problem.fall_test.heights(X)


def fall_test(X: np.ndarray) -> np.ndarray:
    """The walker's fall test, the problem's ``fall_test`` (the simulator stops a rollout it
    flags): :func:`fallen` (the trunk tip below half its standing height, or the state
    non-finite), or a contact point more than :data:`FALL_PENETRATION` below the ground.
    X (R, 23) -> (R,) bool. The builder's fall test of the walker's spec, at these bounds."""
    return legged_of().problem.fall_test(X)
