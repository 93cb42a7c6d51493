"""Compile cost of a legged robot (issue 31, item 6): what the C compiler is given.

A robot rebuilt from a URDF carries round-off where exact zeros and ones belong (HyQ's hip
placements: entries of 5e-12), and CasADi simplifies products by exact 0 and 1 only; the
builder rounds them off (:func:`periodic_ocp.legged.robot.resolve`) without moving the dynamics
that pinocchio computes on the model as loaded. The node Hessians of a quadruped are split into
parts that gcc builds in under a minute each at -O1 (Solo-8's first curvature part of two was
739770 instructions, 17.1 MB of C, 419 s of gcc -O1's CPU), and the split ring is the ring.
"""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from periodic_ocp import load_problem
from periodic_ocp.dynamics import RigidBodyDynamics
from periodic_ocp.legged import Base, ContactPoint, LeggedSpec, Ranges, build, robot
from periodic_ocp.legged.robot import resolve
from periodic_ocp.ring import node_derivatives
from periodic_ocp.ring.likelihood import Ring
from periodic_ocp.ring.node_derivatives import NodeFunctions

from test_node_derivatives import assert_same, four_state_problem, states

pin = pytest.importorskip("pinocchio")

LEGS = ("lf", "lh", "rf", "rh")
# a library of this many instructions is about 7 MB of C: 1-2 minutes of gcc -O1 on two cores
LIBRARY_BUDGET = 330_000


def hyq_sagittal_spec() -> LeggedSpec:
    """example-robot-data's HyQ in the sagittal plane: its four abduction joints locked at 0."""
    pytest.importorskip("example_robot_data")
    standing = {}
    for leg in LEGS:
        sign = 1.0 if leg[1] == "f" else -1.0
        standing.update({f"{leg}_hfe_joint": 0.75 * sign, f"{leg}_kfe_joint": -1.5 * sign})
    return LeggedSpec(name="hyq_sagittal", robot="hyq",
                      base=Base("planar", locked={f"{leg}_haa_joint": 0.0 for leg in LEGS}),
                      contacts=tuple(ContactPoint(f"{leg}_foot", f"{leg}_foot") for leg in LEGS),
                      ranges=Ranges(from_model=False), mirror=(("lf_", "rf_"), ("lh_", "rh_")),
                      standing=standing, N=40, period=0.25)


def round_off_entries(model) -> list:
    """The rotation entries of the model's joint and frame placements within 1e-9 of 0 or +-1
    but not exactly there."""
    rotations = [M.rotation for M in model.jointPlacements] + [f.placement.rotation for f in model.frames]
    return [float(r) for R in rotations for r in np.ravel(R)
            if 0 < abs(r) < 1e-9 or 0 < abs(abs(r) - 1) < 1e-9]


def test_a_sagittal_hyq_is_rounded_off_and_keeps_pinocchios_dynamics(monkeypatch):
    """The builder's HyQ has exact zeros and ones in its placements (the model as loaded and
    reduced has entries of 5e-12 there), its drift a fifth fewer instructions, and its symbolic
    dynamics (inverse and forward, the feet's positions) are pinocchio's on the model as loaded
    to 1e-9 at random states."""
    spec = hyq_sagittal_spec()
    clean = resolve(spec).model
    drift = build(spec).problem.parametric("drift").n_instructions()
    monkeypatch.setattr(robot, "ROUND_OFF", 0.0)  # the model as pinocchio loads and reduces it
    raw = resolve(spec).model
    raw_drift = build(spec).problem.parametric("drift").n_instructions()
    assert round_off_entries(raw), "the reference has no round-off: the test would test nothing"
    assert round_off_entries(clean) == []
    assert drift < 0.85 * raw_drift, (drift, raw_drift)

    rb = RigidBodyDynamics(clean)
    q, v, w = ca.SX.sym("q", clean.nq), ca.SX.sym("v", clean.nv), ca.SX.sym("w", clean.nv)
    feet = [f"{leg}_foot" for leg in LEGS]
    f = ca.Function("f", [q, v, w], [rb.rnea(q, v, w), rb.aba(q, v, w),
                                     ca.horzcat(*[rb.frame_position(q, name) for name in feet])])
    data = raw.createData()
    rng = np.random.default_rng(7)
    for _ in range(5):
        qn, vn, wn = rng.uniform(-1, 1, raw.nq), rng.uniform(-2, 2, raw.nv), rng.uniform(-20, 20, raw.nv)
        tau, acc, pos = (np.asarray(o) for o in f(qn, vn, wn))
        want_tau = pin.rnea(raw, data, qn, vn, wn)
        want_acc = pin.aba(raw, data, qn, vn, wn)
        pin.framesForwardKinematics(raw, data, qn)
        want_pos = np.column_stack([data.oMf[raw.getFrameId(name)].translation for name in feet])
        for got, want in ((tau.ravel(), want_tau), (acc.ravel(), want_acc), (pos, want_pos)):
            assert np.abs(got - want).max() <= 1e-9 * max(np.abs(want).max(), 1.0)


def test_a_quadrupeds_node_libraries_each_stay_within_the_budget():
    """Every node Function a Solo-8 ring (either Hessian kind) or its gains compile is at most
    LIBRARY_BUDGET instructions, and the drift and the cost share one graph: the value is
    smaller than the two Functions' instructions together."""
    pytest.importorskip("example_robot_data")
    problem = load_problem("solo8")
    functions = NodeFunctions(problem)
    sizes = {name: functions.function(name).n_instructions() for name in functions.names("gauss-newton")}
    assert all(size <= LIBRARY_BUDGET for size in sizes.values()), sizes
    together = problem.parametric("drift").n_instructions() + problem.parametric("cost").n_instructions()
    assert sizes["node_value"] < 0.75 * together, (sizes["node_value"], together)


@pytest.mark.parametrize("hessian", ["exact", "gauss-newton"])
def test_a_hessian_in_one_part_per_column_is_the_same_ring(monkeypatch, hessian):
    """The curvature and the cost Hessian each split into as many parts as the state has
    entries (a budget of one instruction): the ring of the symbolic edge Functions, in both
    singular-noise modes and both Hessians of a Gauss-Newton ring."""
    monkeypatch.setattr(node_derivatives, "PART_INSTRUCTIONS", 1)
    monkeypatch.setattr(node_derivatives, "SPLIT_MIN_INSTRUCTIONS", 0)
    p = four_state_problem()
    for mode in ("floor", "exact"):
        split = Ring(p, 7, 1.3, hessian=hessian, singular_noise=mode, edge_form="nodes")
        nodes = split.core.nodes
        assert len(nodes.curvature_names) == p.n and len(nodes.cost_hessian_names) == p.n
        sym = Ring(p, 7, 1.3, hessian=hessian, singular_noise=mode)
        lam = np.random.default_rng(5).normal(size=(7, sym.r)) if sym.r else None
        assert_same(sym, split, states(p, 7, 4), lam)
