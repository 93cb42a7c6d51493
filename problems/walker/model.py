"""The paper's planar walker (section 5.2) as a ``pinocchio.Model``, built in code.

Two legs and a trunk; each leg thigh, shin and foot. Lengths: foot 1, all others 2. Masses: foot
0.1, shin 0.4, thigh 1, trunk 4. The paper gives no inertias: every segment is a uniform slender
rod, ``m L^2 / 12`` about its centre for rotation in the sagittal plane (a small
``1e-6 m L^2`` on the rod's own axis keeps the 3-D inertia tensor positive definite; it is never
excited in the plane).

Motion is in the x-z plane, rotations about y. Joints (9 degrees of freedom): the base is
prismatic x, prismatic z and revolute y (trunk pitch) at the hip point; then for each leg a hip,
knee and ankle, all revolute y. Angle conventions (pinocchio's RY: +theta turns +z towards +x):
the trunk points up (+z) at pitch 0, a thigh or shin points down (-z) at 0, so a positive hip
angle swings the leg backward and a positive knee angle bends the knee forward
(hyperextension-free knees have knee <= 0 in this convention). The foot points forward (+x) at
ankle 0 with the ankle a quarter of the foot behind its centre: heel 0.25 behind and toe 0.75
in front of the ankle, both a foot-height of 0 below it.

Frames: ``trunk_tip`` (the trunk's upper end, whose height the cost rewards) and
``{left,right}_{heel,toe}`` (contact points).
"""

from __future__ import annotations

import numpy as np

SEGMENTS = {"trunk": (4.0, 2.0), "thigh": (1.0, 2.0), "shin": (0.4, 2.0), "foot": (0.1, 1.0)}
LEGS = ("left", "right")
HEEL_BACK, TOE_FRONT = 0.25, 0.75


def _rod_inertia(pin, mass, length, axis, centre):
    """A slender rod of ``mass`` and ``length`` along unit ``axis`` with its centre at ``centre``."""
    axis = np.asarray(axis, dtype=float)
    I = mass * length ** 2 / 12 * (np.eye(3) - np.outer(axis, axis)) + 1e-6 * mass * length ** 2 * np.outer(axis, axis)
    return pin.Inertia(mass, np.asarray(centre, dtype=float), I)


def build_model():
    """The walker's ``pinocchio.Model`` (nq = nv = 9): base x, z, pitch, then left and right
    hip, knee, ankle."""
    import pinocchio as pin  # an optional extra (periodic_ocp[walker]): importing the package needs none

    model = pin.Model()
    model.name = "planar_walker"
    eye = pin.SE3.Identity()
    jx = model.addJoint(0, pin.JointModelPX(), eye, "base_x")
    jz = model.addJoint(jx, pin.JointModelPZ(), eye, "base_z")
    jp = model.addJoint(jz, pin.JointModelRY(), eye, "base_pitch")
    m, L = SEGMENTS["trunk"]
    model.appendBodyToJoint(jp, _rod_inertia(pin, m, L, (0, 0, 1), (0, 0, L / 2)), eye)
    model.addFrame(pin.Frame("trunk_tip", jp, pin.SE3(np.eye(3), np.array([0, 0, L])), pin.FrameType.OP_FRAME))
    for leg in LEGS:
        parent = jp
        for joint, segment, offset in (("hip", "thigh", 0.0), ("knee", "shin", -SEGMENTS["thigh"][1]),
                                       ("ankle", "foot", -SEGMENTS["shin"][1])):
            placement = pin.SE3(np.eye(3), np.array([0.0, 0.0, offset]))
            j = model.addJoint(parent, pin.JointModelRY(), placement, f"{leg}_{joint}")
            m, L = SEGMENTS[segment]
            if segment == "foot":
                inertia = _rod_inertia(pin, m, L, (1, 0, 0), (TOE_FRONT - L / 2, 0, 0))
            else:
                inertia = _rod_inertia(pin, m, L, (0, 0, 1), (0, 0, -L / 2))
            model.appendBodyToJoint(j, inertia, eye)
            parent = j
        for name, x in (("heel", -HEEL_BACK), ("toe", TOE_FRONT)):
            model.addFrame(pin.Frame(f"{leg}_{name}", parent, pin.SE3(np.eye(3), np.array([x, 0.0, 0.0])),
                                     pin.FrameType.OP_FRAME))
    return model


def standing_configuration(model=None) -> np.ndarray:
    """q (9,) standing straight with the soles on the ground (base height = leg length)."""
    q = np.zeros(9)
    q[1] = SEGMENTS["thigh"][1] + SEGMENTS["shin"][1]
    return q
