"""Symbolic (CasADi SX) rigid-body algorithms over a ``pinocchio.Model``.

The PyPI pinocchio wheel has no ``pinocchio.casadi`` module, so the bridge re-implements the
algorithms it needs with its own small spatial algebra (:mod:`.spatial`), reading only the model's
data: ``joints`` (type and, for unaligned joints, axis/pitch; :mod:`.joints`), ``parents``,
``jointPlacements``, ``inertias`` and ``frames`` (:mod:`.kinematics`). Every result is a CasADi
expression, so first and second derivatives are exact. The algorithms themselves (RNEA, CRBA, the
tree-sparse ``L^T D L`` solve) are in :mod:`.algorithms`; this module is the public front end.

Conventions (pinocchio's, checked against its numeric algorithms in ``tests/test_rigid_body.py``):

* A spatial motion is ``[v; w]`` (linear first), a spatial force ``[f; n]`` (force first).
* Joint ``i``'s placement relative to its parent is ``liMi = jointPlacements[i] * M_J(q_i)``, an
  SE3 ``(R, p)`` mapping child coordinates to parent coordinates, ``x_parent = R x_child + p``.
* Joint velocities are expressed in the joint's local frame: ``v_i = liMi^-1 . v_parent + S_i qd_i``
  with a constant motion subspace ``S_i`` (so no joint bias term) for every supported joint type.
  Free-flyer and planar velocities are therefore body (local) velocities, as in pinocchio.
* Gravity enters as a base acceleration ``a_0 = -[g; 0]`` (``g = model.gravity.linear`` by default).
* External forces ``fext`` are ``{joint_id: [f; n]}`` in the joint's LOCAL frame, subtracted from the
  body's inertial force as in ``pinocchio.rnea(model, data, q, v, a, fext)``.
* Configurations with cos/sin pairs or quaternions are used as given, without renormalisation,
  exactly like pinocchio (which assumes them normalised); see :mod:`.joints` for the supported
  joint types (others raise ``NotImplementedError`` naming the type at construction).
* As in pinocchio, the inertia attached to the universe (joint 0) is ignored (it never moves).
* When an input is a ``casadi.MX``, the SX expression is built once on fresh SX symbols, wrapped in
  a cached ``casadi.Function`` and called on the MX arguments (the result is then MX).
"""

from __future__ import annotations

from typing import Any, Dict, Mapping, Sequence, Tuple

import casadi as ca
import numpy as np

from .algorithms import crba, ltdl_apply, ltdl_factor, ltdl_solve, rnea
from .kinematics import KinematicTree
from .spatial import cross

__all__ = ["RigidBodyDynamics"]


class RigidBodyDynamics:
    """Symbolic (CasADi SX) rigid-body algorithms over a pinocchio.Model's joints, placements, inertias.

    Args:
        model: a ``pinocchio.Model`` (read once, at construction; later edits are not seen).
        gravity: (3,) gravity vector; default ``model.gravity.linear``.

    Attributes:
        nq, nv: configuration and velocity dimensions; njoints: joints including the universe;
        model: the pinocchio model; gravity: (3,).

    All methods take q (nq,), v, a, tau (nv,) as CasADi SX/MX or array-likes and return SX
    (MX if any input is MX); see the module docstring for conventions.
    """

    def __init__(self, model, gravity=None):
        self.model = model
        self.nq = int(model.nq)
        self.nv = int(model.nv)
        self.njoints = int(model.njoints)
        if gravity is None:
            gravity = model.gravity.linear
        elif hasattr(gravity, "linear"):
            gravity = gravity.linear
        self.gravity = np.asarray(gravity, dtype=float).reshape(3)
        self._tree = KinematicTree(model)
        self._mx_cache: Dict[Any, ca.Function] = {}

    # ------------------------------------------------------------------ input handling

    def _col(self, x, n: int, what: str):
        """x as an (n, 1) column: SX/MX as given (a (1, n) row transposed), numbers as DM."""
        if isinstance(x, (ca.SX, ca.MX)):
            if x.shape == (1, n) and n != 1:
                x = x.T
            if x.shape != (n, 1):
                raise ValueError(f"{what} must have {n} entries, got shape {x.shape}")
            return x
        arr = np.asarray(x, dtype=float).reshape(-1)
        if arr.size != n:
            raise ValueError(f"{what} must have {n} entries, got {arr.size}")
        return ca.DM(arr)

    def _parse_fext(self, fext) -> Dict[int, Any]:
        """``{joint_id: (6,) force}`` from a mapping or a length-njoints sequence (universe dropped)."""
        if fext is None:
            return {}
        if isinstance(fext, Mapping):
            items = list(fext.items())
        else:
            items = list(enumerate(fext))
        out = {}
        for jid, f in items:
            jid = int(jid)
            if not 0 <= jid < self.njoints:
                raise KeyError(f"fext: joint id {jid} is not in the model (njoints = {self.njoints})")
            if hasattr(f, "vector"):
                f = f.vector
            if jid == 0:
                continue  # a force on the universe does nothing (pinocchio ignores it too)
            out[jid] = f
        return out

    def _dispatch(self, name: str, impl, args: Sequence, spec: Sequence[Tuple[str, int]], fext=None):
        """Evaluate ``impl(*columns, fext_dict)`` on SX columns; through a cached Function for MX inputs.

        spec: (label, size) of each positional argument, for shape checks and error messages.
        """
        sizes = [n for _, n in spec]
        fx = self._parse_fext(fext)
        keys = tuple(sorted(fx))
        vals = list(args) + [fx[k] for k in keys]
        allsizes = list(sizes) + [6] * len(keys)
        what = [f"{name}: {label}" for label, _ in spec] + [f"{name}: fext[{k}]" for k in keys]
        cols = [self._col(x, n, w) for x, n, w in zip(vals, allsizes, what)]
        if any(isinstance(x, ca.MX) for x in cols):
            if any(isinstance(x, ca.SX) for x in cols):
                raise TypeError(f"{name}: cannot mix casadi.SX and casadi.MX inputs")
            ckey = (name, keys)
            fun = self._mx_cache.get(ckey)
            if fun is None:
                syms = [ca.SX.sym(f"in{i}", n) for i, n in enumerate(allsizes)]
                out = ca.densify(impl(*syms[:len(args)], dict(zip(keys, syms[len(args):]))))
                fun = ca.Function(name, syms, [out])
                self._mx_cache[ckey] = fun
            return fun(*cols)
        cols = [x if isinstance(x, ca.SX) else ca.SX(x) for x in cols]
        return ca.densify(impl(*cols[:len(args)], dict(zip(keys, cols[len(args):]))))

    def _frame_id(self, frame) -> int:
        """The id of a frame given by name or id; KeyError if not in the model."""
        if isinstance(frame, str):
            try:
                return self._tree.frame_names.index(frame)
            except ValueError:
                raise KeyError(f"frame {frame!r} is not in the model; frames: {self._tree.frame_names}") from None
        if isinstance(frame, (int, np.integer)) and not isinstance(frame, bool):
            if 0 <= int(frame) < len(self._tree.frames):
                return int(frame)
            raise KeyError(f"frame id {int(frame)} is not in the model ({len(self._tree.frames)} frames)")
        raise TypeError(f"frame must be a name or an integer id, got {type(frame).__name__}")

    # ------------------------------------------------------------------ public API

    def rnea(self, q, v, a, fext=None) -> ca.SX:
        """Inverse dynamics tau (nv,) = M(q) a + C(q, v) v + g(q) - sum_i J_i^T fext_i.

        fext: optional ``{joint_id: (6,) [f; n]}`` (or a length-njoints sequence, pinocchio-style),
        spatial forces in each joint's LOCAL frame.
        """
        def impl(q, v, a, fx):
            return rnea(self._tree, self.gravity, self._tree.local_transforms(q), v, a, fx)
        return self._dispatch("rnea", impl, (q, v, a), (("q", self.nq), ("v", self.nv), ("a", self.nv)), fext)

    def crba(self, q) -> ca.SX:
        """Joint-space mass matrix M(q) (nv, nv), full and symmetric (composite-rigid-body algorithm)."""
        def impl(q, fx):
            return crba(self._tree, self._tree.local_transforms(q))
        return self._dispatch("crba", impl, (q,), (("q", self.nq),))

    def nonlinear_effects(self, q, v) -> ca.SX:
        """Coriolis, centrifugal and gravity terms (nv,) = rnea(q, v, 0)."""
        def impl(q, v, fx):
            X = self._tree.local_transforms(q)
            return rnea(self._tree, self.gravity, X, v, ca.SX.zeros(self.nv, 1), {})
        return self._dispatch("nle", impl, (q, v), (("q", self.nq), ("v", self.nv)))

    def gravity_torques(self, q) -> ca.SX:
        """Generalised gravity g(q) (nv,) = rnea(q, 0, 0)."""
        def impl(q, fx):
            z = ca.SX.zeros(self.nv, 1)
            X = self._tree.local_transforms(q)
            return rnea(self._tree, self.gravity, X, z, z, {}, with_velocity=False)
        return self._dispatch("gravity", impl, (q,), (("q", self.nq),))

    def aba(self, q, v, tau, fext=None) -> ca.SX:
        """Forward dynamics a (nv,): M(q) a = tau - rnea(q, v, 0, fext), by a tree-sparse L^T D L solve."""
        def impl(q, v, tau, fx):
            X = self._tree.local_transforms(q)
            rhs = tau - rnea(self._tree, self.gravity, X, v, ca.SX.zeros(self.nv, 1), fx)
            return ltdl_solve(self._tree, crba(self._tree, X), rhs)
        return self._dispatch("aba", impl, (q, v, tau), (("q", self.nq), ("v", self.nv), ("tau", self.nv)), fext)

    def mass_solve(self, q, rhs, diagonal=None) -> ca.SX:
        """``(M(q) + diag(diagonal))^-1 rhs`` for rhs (nv, k), SX: one tree-sparse factorisation
        shared by the columns (contact models need ``M^-1 J^T``). ``diagonal`` (nv,), default
        zero, keeps the tree sparsity; it is how a linearly implicit step treats stiff joint
        springs (``M + h^2 K``)."""
        rhs = ca.SX(rhs) if not isinstance(rhs, (ca.SX, ca.MX)) else rhs
        if isinstance(rhs, ca.MX) or isinstance(q, ca.MX):
            raise TypeError("mass_solve: give SX (or numeric) q and rhs")
        if rhs.size1() != self.nv:
            raise ValueError(f"mass_solve: rhs must have {self.nv} rows, got {rhs.size1()}")
        qs = self._col(q, self.nq, "q")
        M = crba(self._tree, self._tree.local_transforms(qs))
        if diagonal is not None:
            M = M + ca.diag(self._col(diagonal, self.nv, "diagonal"))
        H = ltdl_factor(self._tree, M)
        return ca.horzcat(*[ltdl_apply(self._tree, H, rhs[:, k]) for k in range(rhs.size2())])

    def frame_placement(self, q, frame) -> Tuple[ca.SX, ca.SX]:
        """World placement (R (3, 3), p (3,)) of a frame (name or id)."""
        fid = self._frame_id(frame)

        def impl(q, fx):
            pj, Rf, pf = self._tree.frames[fid]
            Rj, pj_ = self._tree.world_transforms(self._tree.local_transforms(q), upto=pj)[pj]
            return ca.vertcat(ca.mtimes(Rj, ca.DM(Rf)), (pj_ + ca.mtimes(Rj, ca.DM(pf))).T)
        out = self._dispatch(f"frame_placement_{fid}", impl, (q,), (("q", self.nq),))
        return out[0:3, :], out[3, :].T

    def frame_position(self, q, frame) -> ca.SX:
        """World position (3,) of a frame's origin (name or id) -- e.g. a contact point."""
        fid = self._frame_id(frame)

        def impl(q, fx):
            pj, _, pf = self._tree.frames[fid]
            Rj, pj_ = self._tree.world_transforms(self._tree.local_transforms(q), upto=pj)[pj]
            return pj_ + ca.mtimes(Rj, ca.DM(pf))
        return self._dispatch(f"frame_position_{fid}", impl, (q,), (("q", self.nq),))

    def frame_rotation(self, q, frame) -> ca.SX:
        """World orientation (3, 3) of a frame (name or id)."""
        fid = self._frame_id(frame)

        def impl(q, fx):
            pj, Rf, _ = self._tree.frames[fid]
            Rj, _ = self._tree.world_transforms(self._tree.local_transforms(q), upto=pj)[pj]
            return ca.mtimes(Rj, ca.DM(Rf))
        return self._dispatch(f"frame_rotation_{fid}", impl, (q,), (("q", self.nq),))

    def frame_velocity(self, q, v, frame) -> ca.SX:
        """World-frame linear velocity (3,) of a frame's origin (pinocchio's LOCAL_WORLD_ALIGNED linear part)."""
        fid = self._frame_id(frame)

        def impl(q, v, fx):
            pj, _, pf = self._tree.frames[fid]
            if pj == 0:
                return ca.SX.zeros(3, 1)
            X = self._tree.local_transforms(q)
            Rj, _ = self._tree.world_transforms(X, upto=pj)[pj]
            vl, va = self._tree.velocities(X, v, upto=pj)[pj]
            return ca.mtimes(Rj, vl - cross(ca.DM(pf), va))  # v + w x r
        return self._dispatch(f"frame_velocity_{fid}", impl, (q, v), (("q", self.nq), ("v", self.nv)))

    def frame_jacobian(self, q, frame) -> ca.SX:
        """World-aligned translational Jacobian (3, nv) of a frame's origin: frame_velocity = J v."""
        fid = self._frame_id(frame)

        def impl(q, fx):
            pj, _, pf = self._tree.frames[fid]
            X = self._tree.local_transforms(q)
            oM = self._tree.world_transforms(X, upto=pj)
            Rj, pjw = oM[pj]
            pfw = pjw + ca.mtimes(Rj, ca.DM(pf))
            cols = [ca.SX.zeros(3, 1) for _ in range(self.nv)]
            j = pj
            while j > 0:
                J = self._tree.joints[j]
                R, p = oM[j]
                lin = ca.mtimes(R, J.S_lin)
                ang = ca.mtimes(R, J.S_ang)
                blk = lin - cross(pfw - p, ang)  # (R s_w) x (p_f - p_j) = -(p_f - p_j) x (R s_w)
                for k in range(J.nv):
                    cols[J.idx_v + k] = blk[:, k]
                j = self._tree.parents[j]
            return ca.horzcat(*cols) if cols else ca.SX(3, 0)
        return self._dispatch(f"frame_jacobian_{fid}", impl, (q,), (("q", self.nq),))

    def _check_mass(self):
        if not self._tree.mass > 0:
            raise ValueError(f"the model's moving bodies have total mass {self._tree.mass:g}, not a positive "
                             "one; the centre of mass is undefined")

    def _mass_average(self, terms) -> ca.SX:
        """``sum_i sum(terms(i, m_i, h_i)) / M`` over the moving bodies of mass m_i > 0 (h_i: the
        body's first moment of mass in its frame, M the total mass), each term added in turn."""
        acc = ca.DM.zeros(3, 1)
        for i in range(1, self.njoints):
            m, h, _, _ = self._tree.inertias[i]
            if m != 0:
                for term in terms(i, m, ca.DM(h)):
                    acc = acc + term
        return acc / self._tree.mass

    def center_of_mass(self, q) -> ca.SX:
        """World position (3,) of the centre of mass of all moving bodies."""
        self._check_mass()

        def impl(q, fx):
            oM = self._tree.world_transforms(self._tree.local_transforms(q))
            return self._mass_average(lambda i, m, h: (m * oM[i][1], ca.mtimes(oM[i][0], h)))
        return self._dispatch("com", impl, (q,), (("q", self.nq),))

    def center_of_mass_velocity(self, q, v) -> ca.SX:
        """World-frame velocity (3,) of the centre of mass."""
        self._check_mass()

        def impl(q, v, fx):
            X = self._tree.local_transforms(q)
            oM = self._tree.world_transforms(X)
            vel = self._tree.velocities(X, v)
            return self._mass_average(lambda i, m, h: (ca.mtimes(oM[i][0], m * vel[i][0] + cross(vel[i][1], h)),))
        return self._dispatch("com_velocity", impl, (q, v), (("q", self.nq), ("v", self.nv)))

    def functions(self) -> Dict[str, ca.Function]:
        """CasADi Functions with named inputs/outputs:

        ``rnea(q, v, a) -> tau``, ``crba(q) -> M``, ``aba(q, v, tau) -> a``, ``nle(q, v) -> nle``,
        ``com(q) -> com``, ``com_velocity(q, v) -> vcom``.
        """
        q = ca.SX.sym("q", self.nq)
        v = ca.SX.sym("v", self.nv)
        a = ca.SX.sym("a", self.nv)
        tau = ca.SX.sym("tau", self.nv)
        out = {
            "rnea": ca.Function("rnea", [q, v, a], [self.rnea(q, v, a)], ["q", "v", "a"], ["tau"]),
            "crba": ca.Function("crba", [q], [self.crba(q)], ["q"], ["M"]),
            "aba": ca.Function("aba", [q, v, tau], [self.aba(q, v, tau)], ["q", "v", "tau"], ["a"]),
            "nle": ca.Function("nle", [q, v], [self.nonlinear_effects(q, v)], ["q", "v"], ["nle"]),
        }
        if self._tree.mass > 0:
            out["com"] = ca.Function("com", [q], [self.center_of_mass(q)], ["q"], ["com"])
            out["com_velocity"] = ca.Function("com_velocity", [q, v], [self.center_of_mass_velocity(q, v)],
                                              ["q", "v"], ["vcom"])
        return out
