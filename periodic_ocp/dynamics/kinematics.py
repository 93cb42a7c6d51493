"""The kinematic tree of a ``pinocchio.Model`` and its kinematics as CasADi SX expressions.

:class:`KinematicTree` reads the model's data once (``joints``, ``parents``, ``jointPlacements``,
``inertias``, ``frames``) into numeric arrays and builds, for a configuration ``q`` (SX), the
joint placements and, for a velocity ``v``, the local spatial velocities. Joint ``i``'s placement
relative to its parent is ``liMi = jointPlacements[i] * M_J(q_i)``; velocities are in each joint's
local frame, ``v_i = liMi^-1 . v_parent + S_i qd_i``, as in pinocchio.
"""

from __future__ import annotations

from typing import Any, Dict, List, Optional, Tuple

import casadi as ca
import numpy as np

from .joints import Joint
from .spatial import act_inv_motion, is_zero

__all__ = ["KinematicTree"]

Transform = Tuple[Any, Any]  # (R (3, 3), p (3, 1)), SX or DM


class KinematicTree:
    """The numeric data of a pinocchio.Model that the symbolic algorithms read.

    Attributes:
        njoints, nv: joint count (universe included) and velocity dimension.
        joints: ``[None, Joint(1), ...]`` (index 0 is the universe).
        parents: (njoints,) parent joint ids.
        placements: per joint ``(R (3, 3), p (3,))`` of ``jointPlacements``.
        inertias: per joint ``(m, h = m c (3,), Ibar (3, 3), c (3,))``, ``Ibar = I_c - m [c]x [c]x``
            about the joint origin.
        mass: total mass of the moving bodies (the universe's inertia is ignored, as in pinocchio).
        dof_parent: (nv,) parent of every velocity dof (-1: none), the sparsity of ``L^T D L``.
        frame_names: (nframes,) names; frames: per frame ``(parent joint, R (3, 3), p (3,))``.
    """

    def __init__(self, model):
        self.njoints = int(model.njoints)
        self.nv = int(model.nv)
        self.joints: List[Optional[Joint]] = [None]
        for i in range(1, self.njoints):
            self.joints.append(Joint(model.joints[i], i, str(model.names[i])))
        self.parents = [int(p) for p in model.parents]
        self.placements = []
        for i in range(self.njoints):
            M = model.jointPlacements[i]
            self.placements.append((np.asarray(M.rotation, float).copy(), np.asarray(M.translation, float).copy()))
        self.inertias = []
        for i in range(self.njoints):
            Y = model.inertias[i]
            m = float(Y.mass)
            c = np.asarray(Y.lever, float).reshape(3)
            Ic = np.asarray(Y.inertia, float).reshape(3, 3)
            Sc = np.array([[0, -c[2], c[1]], [c[2], 0, -c[0]], [-c[1], c[0], 0]])
            self.inertias.append((m, m * c, Ic - m * Sc @ Sc, c))
        self.mass = sum(self.inertias[i][0] for i in range(1, self.njoints))
        self.dof_parent = self._dof_parents()
        self.frame_names = [str(f.name) for f in model.frames]
        self.frames = []
        for f in model.frames:
            pj = int(f.parentJoint) if hasattr(f, "parentJoint") else int(f.parent)
            self.frames.append((pj, np.asarray(f.placement.rotation, float).copy(),
                                np.asarray(f.placement.translation, float).copy()))

    def _dof_parents(self) -> List[int]:
        """Parent of every velocity dof (-1: none) for the tree-sparse L^T D L factorisation."""
        dof_parent = [-1] * self.nv
        for i in range(1, self.njoints):
            J = self.joints[i]
            par = self.parents[i]
            prev = -1
            while par > 0 and self.joints[par].nv == 0:  # pragma: no cover (no nv=0 joints supported)
                par = self.parents[par]
            if par > 0:
                prev = self.joints[par].idx_v + self.joints[par].nv - 1
            for k in range(J.nv):
                dof_parent[J.idx_v + k] = prev
                prev = J.idx_v + k
        return dof_parent

    def local_transforms(self, q) -> List[Optional[Transform]]:
        """liMi = jointPlacements[i] * M_J(q_i) for every joint (index 0: None); q (nq, 1) SX."""
        X: List[Optional[Transform]] = [None]
        for i in range(1, self.njoints):
            J = self.joints[i]
            Rj, pj = J.transform(q[J.idx_q:J.idx_q + J.nq])
            R0, p0 = self.placements[i]
            R0d, p0d = ca.DM(R0), ca.DM(p0)
            if np.array_equal(R0, np.eye(3)):
                R, p = Rj, (p0d + pj if not is_zero(pj) else p0d)
            else:
                R = ca.mtimes(R0d, Rj)
                p = p0d + ca.mtimes(R0d, pj) if not is_zero(pj) else p0d
            X.append((R, p))
        return X

    def joints_to(self, upto: Optional[int]):
        """Joint ids from the root to ``upto`` in order (all joints when None)."""
        if upto is None:
            return range(1, self.njoints)
        chain = []
        j = upto
        while j > 0:
            chain.append(j)
            j = self.parents[j]
        return reversed(chain)

    def world_transforms(self, X, upto: Optional[int] = None) -> Dict[int, Transform]:
        """oMi for joint ``upto`` and its ancestors (all joints when None); X from :meth:`local_transforms`."""
        needed = self.joints_to(upto)
        oM: Dict[int, Transform] = {0: (ca.DM.eye(3), ca.DM.zeros(3, 1))}
        for i in needed:
            R, p = X[i]
            par = self.parents[i]
            if par == 0:
                oM[i] = (R, p)
            else:
                Rp, pp = oM[par]
                oM[i] = (ca.mtimes(Rp, R), pp + ca.mtimes(Rp, p))
        return oM

    def velocities(self, X, v, upto: Optional[int] = None) -> Dict[int, Tuple[Any, Any]]:
        """Local spatial velocities (lin (3, 1), ang (3, 1)) of joint ``upto`` and its ancestors
        (all when None); v (nv, 1) SX."""
        needed = self.joints_to(upto)
        vel: Dict[int, Tuple[Any, Any]] = {}
        for i in needed:
            J = self.joints[i]
            vq = v[J.idx_v:J.idx_v + J.nv]
            vJl, vJa = ca.mtimes(J.S_lin, vq), ca.mtimes(J.S_ang, vq)
            par = self.parents[i]
            if par == 0:
                vel[i] = (vJl, vJa)
            else:
                R, p = X[i]
                vl, va = act_inv_motion(R, p, *vel[par])
                vel[i] = (vl + vJl, va + vJa)
        return vel
