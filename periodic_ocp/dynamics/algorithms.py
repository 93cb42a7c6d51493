"""The dynamics algorithms of the rigid-body bridge on a :class:`~.kinematics.KinematicTree` (SX in, SX out).

Algorithm choices, for lean expression graphs (the ring evaluates ``aba`` and its Hessians at every
node):

* :func:`rnea` is the recursive Newton-Euler algorithm in local frames; velocity-product terms use
  ``(liMi^-1 v_parent) x (S qd)`` (the ``S qd x S qd = 0`` part dropped). Gravity enters as a base
  acceleration ``a_0 = -[g; 0]``; external forces ``{joint_id: [f; n]}`` (LOCAL frame) are
  subtracted from the body's inertial force as in ``pinocchio.rnea(model, data, q, v, a, fext)``.
* :func:`crba` is the composite-rigid-body algorithm, with composite inertias stored as the 10
  parameters ``(m, h = m c, I about the frame origin)`` and transformed without divisions. It is
  cheaper than the Jacobian of ``rnea`` w.r.t. ``a`` (which would be exact too, ``rnea`` being
  linear in ``a``, but re-traverses the whole recursion once per column) and it shares the joint
  transforms with ``rnea`` inside ``aba``.
* Forward dynamics ``M(q) a = tau - rnea(q, v, 0, fext)`` is solved by Featherstone's tree-sparse
  ``L^T D L`` factorisation (:func:`ltdl_factor`, :func:`ltdl_apply`; no pivoting needed, ``M``
  is SPD; no fill-in beyond the kinematic tree's ancestor pattern, so the two legs of a walker
  never mix). No symbolic inverse is formed.

``X`` below is the list of local transforms from :meth:`KinematicTree.local_transforms`.
"""

from __future__ import annotations

from typing import Any, List, Mapping

import casadi as ca
import numpy as np

from .kinematics import KinematicTree
from .spatial import act_force, act_inv_motion, cross, is_zero, skew

__all__ = ["apply_inertia", "rnea", "crba", "ltdl_factor", "ltdl_apply", "ltdl_solve"]


def apply_inertia(inertia, lin, ang):
    """Spatial inertia ``(m, h, Ibar, c)`` of one body times the motion ``[lin; ang]`` (3, 1) each."""
    m, h, Ibar, _ = inertia
    hd = ca.DM(h)
    return m * lin - cross(hd, ang), ca.mtimes(ca.DM(Ibar), ang) + cross(hd, lin)


def rnea(tree: KinematicTree, gravity: np.ndarray, X, v, a, fext: Mapping[int, Any],
         with_velocity: bool = True) -> ca.SX:
    """Inverse dynamics tau (nv, 1); v, a (nv, 1) SX, gravity (3,), fext ``{joint_id: (6, 1)}``.

    ``with_velocity=False`` drops every velocity term (for ``v = 0``).
    """
    nj = tree.njoints
    vel: List[Any] = [None] * nj
    f: List[Any] = [None] * nj
    a0 = (ca.DM(-gravity), ca.DM.zeros(3, 1))
    acc: List[Any] = [None] * nj
    for i in range(1, nj):
        J = tree.joints[i]
        R, p = X[i]
        par = tree.parents[i]
        vq = v[J.idx_v:J.idx_v + J.nv]
        aq = a[J.idx_v:J.idx_v + J.nv]
        vJl, vJa = ca.mtimes(J.S_lin, vq), ca.mtimes(J.S_ang, vq)
        al, aa = act_inv_motion(R, p, *(a0 if par == 0 else acc[par]))
        al = al + ca.mtimes(J.S_lin, aq)
        aa = aa + ca.mtimes(J.S_ang, aq)
        if par == 0 or not with_velocity:
            vl, va = vJl, vJa
        else:
            pl, pa = act_inv_motion(R, p, *vel[par])
            # v_i x vJ = (liMi^-1 v_par) x vJ, since vJ x vJ = 0.
            al = al + cross(pa, vJl) + cross(pl, vJa)
            aa = aa + cross(pa, vJa)
            vl, va = pl + vJl, pa + vJa
        vel[i] = (vl, va)
        acc[i] = (al, aa)
        fl, fa = apply_inertia(tree.inertias[i], al, aa)
        if with_velocity:
            hl, ha = apply_inertia(tree.inertias[i], vl, va)
            fl = fl + cross(va, hl)
            fa = fa + cross(va, ha) + cross(vl, hl)
        if i in fext:
            fe = fext[i]
            fl = fl - fe[0:3]
            fa = fa - fe[3:6]
        f[i] = [fl, fa]
    return _project_forces(tree, X, f)


def _project_forces(tree: KinematicTree, X, f) -> ca.SX:
    """The backward pass of RNEA: joint torques (nv, 1) from the body forces ``f[i] = [fl, fa]``."""
    tau: List[Any] = [None] * tree.nv
    for i in range(tree.njoints - 1, 0, -1):
        J = tree.joints[i]
        fl, fa = f[i]
        ti = ca.mtimes(J.S_lin.T, fl) + ca.mtimes(J.S_ang.T, fa)
        for k in range(J.nv):
            tau[J.idx_v + k] = ti[k]
        par = tree.parents[i]
        if par > 0:
            R, p = X[i]
            gl, ga = act_force(R, p, fl, fa)
            f[par][0] = f[par][0] + gl
            f[par][1] = f[par][1] + ga
    return ca.vertcat(*tau) if tau else ca.SX(0, 1)


def _composite_inertias(tree: KinematicTree, X) -> list:
    """Composite inertias ``[m, h (3, 1), Ibar (3, 3)]`` of every subtree in its joint's local frame."""
    nj = tree.njoints
    comp = [None] * nj
    for i in range(1, nj):
        m, h, Ibar, _ = tree.inertias[i]
        comp[i] = [m, ca.DM(h), ca.DM(Ibar)]
    for i in range(nj - 1, 0, -1):
        par = tree.parents[i]
        if par > 0:
            m, h, Ibar = comp[i]
            R, p = X[i]
            y = ca.mtimes(R, h)
            Ib = ca.mtimes(ca.mtimes(R, Ibar), R.T)
            if not is_zero(p):
                Sp, Sy = skew(p), skew(y)
                Ib = Ib - ca.mtimes(Sy, Sp) - ca.mtimes(Sp, Sy) - m * ca.mtimes(Sp, Sp)
                y = y + m * p
            comp[par][0] = comp[par][0] + m
            comp[par][1] = comp[par][1] + y
            comp[par][2] = comp[par][2] + Ib
    return comp


def crba(tree: KinematicTree, X) -> ca.SX:
    """Joint-space mass matrix M(q) (nv, nv), full and symmetric (composite-rigid-body algorithm)."""
    nj, nv = tree.njoints, tree.nv
    comp = _composite_inertias(tree, X)
    Mrows = [[ca.SX(0)] * nv for _ in range(nv)]
    for i in range(nj - 1, 0, -1):
        J = tree.joints[i]
        m, h, Ibar = comp[i]
        Sl, Sa = J.S_lin, J.S_ang
        Fl = m * Sl - ca.mtimes(skew(h), Sa)
        Fa = ca.mtimes(Ibar, Sa) + ca.mtimes(skew(h), Sl)
        j = i
        while j > 0:
            Jj = tree.joints[j]
            blk = ca.mtimes(Jj.S_lin.T, Fl) + ca.mtimes(Jj.S_ang.T, Fa)
            for r in range(Jj.nv):
                for c in range(J.nv):
                    Mrows[Jj.idx_v + r][J.idx_v + c] = blk[r, c]
                    Mrows[J.idx_v + c][Jj.idx_v + r] = blk[r, c]
            par = tree.parents[j]
            if par > 0:
                Fl, Fa = act_force(*X[j], Fl, Fa)
            j = par
    if nv == 0:
        return ca.SX(0, 0)
    return ca.vertcat(*[ca.horzcat(*row) for row in Mrows])


def ltdl_factor(tree: KinematicTree, M) -> dict:
    """Featherstone's tree-sparse L^T D L factorisation of M (nv, nv) (RBDA sec. 6.5): no fill across
    branches, so the two legs of a walker stay decoupled. Returns ``{(i, j): entry}`` (L and D)."""
    n = tree.nv
    lam = tree.dof_parent
    H = {}
    for k in range(n):
        H[k, k] = M[k, k]
        j = lam[k]
        while j != -1:
            H[k, j] = M[k, j]
            j = lam[j]
    for k in range(n - 1, -1, -1):
        i = lam[k]
        while i != -1:
            a = H[k, i] / H[k, k]
            j = i
            while j != -1:
                H[i, j] = H[i, j] - a * H[k, j]
                j = lam[j]
            H[k, i] = a
            i = lam[i]
    return H


def ltdl_apply(tree: KinematicTree, H: dict, b) -> ca.SX:
    """Solve with a factor from :func:`ltdl_factor` for one right-hand side b (nv, 1); returns (nv, 1)."""
    n = tree.nv
    lam = tree.dof_parent
    x = [b[i] for i in range(n)]
    for i in range(n - 1, -1, -1):  # L^T w = b
        j = lam[i]
        while j != -1:
            x[j] = x[j] - H[i, j] * x[i]
            j = lam[j]
    for i in range(n):
        x[i] = x[i] / H[i, i]
    for i in range(n):  # L x = z
        j = lam[i]
        while j != -1:
            x[i] = x[i] - H[i, j] * x[j]
            j = lam[j]
    return ca.vertcat(*x) if n else ca.SX(0, 1)


def ltdl_solve(tree: KinematicTree, M, b) -> ca.SX:
    """Solve M x = b (tree-sparse L^T D L); M (nv, nv), b (nv, 1)."""
    return ltdl_apply(tree, ltdl_factor(tree, M), b)
