"""Symbolic (CasADi SX) rigid-body algorithms over a ``pinocchio.Model``.

The PyPI pinocchio wheel has no ``pinocchio.casadi`` module, so this module re-implements the
algorithms it needs with its own small spatial algebra, reading only the model's data: ``joints``
(type and, for unaligned joints, axis/pitch), ``parents``, ``jointPlacements``, ``inertias`` and
``frames``. Every result is a CasADi expression, so first and second derivatives are exact.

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
* Configurations with cos/sin pairs (``RUBX/Y/Z``, ``Planar``) or quaternions (``Spherical``,
  ``FreeFlyer``: ``[x, y, z, qx, qy, qz, qw]``) are used as given, without renormalisation,
  exactly like pinocchio (which assumes them normalised).
* As in pinocchio, the inertia attached to the universe (joint 0) is ignored (it never moves).

Supported joints: ``JointModelRX/RY/RZ``, ``RevoluteUnaligned``, ``RUBX/RUBY/RUBZ`` (unbounded
revolute), ``PX/PY/PZ``, ``PrismaticUnaligned``, ``HX/HY/HZ``, ``HelicalUnaligned``, ``Translation``,
``Planar``, ``Spherical`` and ``FreeFlyer``. Others (``SphericalZYX``, ``Universal``, ``Ellipsoid``,
``Mimic``, ``Composite``, ``RevoluteUnboundedUnaligned`` ...) raise ``NotImplementedError`` naming
the type at construction.

Algorithm choices, for lean expression graphs (the ring evaluates ``aba`` and its Hessians at every
node):

* ``rnea`` is the recursive Newton-Euler algorithm in local frames; velocity-product terms use
  ``(liMi^-1 v_parent) x (S qd)`` (the ``S qd x S qd = 0`` part dropped).
* ``crba`` is the composite-rigid-body algorithm, with composite inertias stored as the 10
  parameters ``(m, h = m c, I about the frame origin)`` and transformed without divisions. It is
  cheaper than the Jacobian of ``rnea`` w.r.t. ``a`` (which would be exact too, ``rnea`` being
  linear in ``a``, but re-traverses the whole recursion once per column) and it shares the joint
  transforms with ``rnea`` inside ``aba``.
* ``aba`` is ``M(q) a = tau - rnea(q, v, 0, fext)`` solved by Featherstone's tree-sparse
  ``L^T D L`` factorisation (no pivoting needed, ``M`` is SPD; no fill-in beyond the kinematic
  tree's ancestor pattern, so the two legs of a walker never mix). No symbolic inverse is formed.
* When an input is a ``casadi.MX``, the SX expression is built once on fresh SX symbols, wrapped in
  a cached ``casadi.Function`` and called on the MX arguments (the result is then MX).
"""

from __future__ import annotations

from typing import Any, Dict, List, Mapping, Optional, Sequence, Tuple

import casadi as ca
import numpy as np

__all__ = ["RigidBodyDynamics"]

_REVOLUTE = {"JointModelRX": 0, "JointModelRY": 1, "JointModelRZ": 2}
_REVOLUTE_UNBOUNDED = {"JointModelRUBX": 0, "JointModelRUBY": 1, "JointModelRUBZ": 2}
_PRISMATIC = {"JointModelPX": 0, "JointModelPY": 1, "JointModelPZ": 2}
_HELICAL = {"JointModelHX": 0, "JointModelHY": 1, "JointModelHZ": 2}
_OTHER = {"JointModelRevoluteUnaligned", "JointModelPrismaticUnaligned", "JointModelHelicalUnaligned",
          "JointModelTranslation", "JointModelPlanar", "JointModelSpherical", "JointModelFreeFlyer"}

# ----------------------------------------------------------------------------- small SX algebra


def _skew(p) -> ca.SX:
    """[p]x as a 3x3 matrix (p: 3x1 SX or DM)."""
    return ca.vertcat(ca.horzcat(0, -p[2], p[1]), ca.horzcat(p[2], 0, -p[0]), ca.horzcat(-p[1], p[0], 0))


def _cross(a, b):
    """a x b for 3x1 a and 3xk b (column-wise)."""
    return ca.mtimes(_skew(a), b)


def _rot_axis(axis: np.ndarray, c, s) -> ca.SX:
    """Rodrigues' rotation about the unit axis with cos/sin of the angle given (SX scalars)."""
    ax, ay, az = (float(a) for a in axis)
    # Exact elementary rotations for the principal axes keep the structural zeros and ones.
    if (ax, ay, az) == (1.0, 0.0, 0.0):
        return ca.vertcat(ca.horzcat(1, 0, 0), ca.horzcat(0, c, -s), ca.horzcat(0, s, c))
    if (ax, ay, az) == (0.0, 1.0, 0.0):
        return ca.vertcat(ca.horzcat(c, 0, s), ca.horzcat(0, 1, 0), ca.horzcat(-s, 0, c))
    if (ax, ay, az) == (0.0, 0.0, 1.0):
        return ca.vertcat(ca.horzcat(c, -s, 0), ca.horzcat(s, c, 0), ca.horzcat(0, 0, 1))
    t = 1 - c
    return ca.vertcat(
        ca.horzcat(c + t * ax * ax, t * ax * ay - s * az, t * ax * az + s * ay),
        ca.horzcat(t * ax * ay + s * az, c + t * ay * ay, t * ay * az - s * ax),
        ca.horzcat(t * ax * az - s * ay, t * ay * az + s * ax, c + t * az * az))


def _quat_rot(x, y, z, w) -> ca.SX:
    """Eigen's ``Quaternion::toRotationMatrix`` (assumes a unit quaternion, as pinocchio does)."""
    tx, ty, tz = 2 * x, 2 * y, 2 * z
    twx, twy, twz = tx * w, ty * w, tz * w
    txx, txy, txz = tx * x, ty * x, tz * x
    tyy, tyz, tzz = ty * y, tz * y, tz * z
    return ca.vertcat(ca.horzcat(1 - (tyy + tzz), txy - twz, txz + twy),
                      ca.horzcat(txy + twz, 1 - (txx + tzz), tyz - twx),
                      ca.horzcat(txz - twy, tyz + twx, 1 - (txx + tyy)))


def _unit(i: int) -> np.ndarray:
    e = np.zeros(3)
    e[i] = 1.0
    return e


class _Joint:
    """One parsed joint: index ranges, constant motion subspace S (6 x nv) and its transform M_J(q)."""

    def __init__(self, jmodel, jid: int, name: str):
        kind = jmodel.shortname()
        self.kind, self.id, self.name = kind, jid, name
        self.idx_q, self.idx_v, self.nq, self.nv = int(jmodel.idx_q), int(jmodel.idx_v), int(jmodel.nq), int(jmodel.nv)
        self.axis: Optional[np.ndarray] = None
        self.pitch = 0.0
        if kind in _REVOLUTE:
            self.axis, self.kind_class = _unit(_REVOLUTE[kind]), "revolute"
        elif kind in _REVOLUTE_UNBOUNDED:
            self.axis, self.kind_class = _unit(_REVOLUTE_UNBOUNDED[kind]), "revolute_unbounded"
        elif kind in _PRISMATIC:
            self.axis, self.kind_class = _unit(_PRISMATIC[kind]), "prismatic"
        elif kind in _HELICAL:
            self.axis, self.kind_class = _unit(_HELICAL[kind]), "helical"
            self.pitch = float(jmodel.extract().pitch)
        elif kind == "JointModelRevoluteUnaligned":
            self.axis, self.kind_class = np.asarray(jmodel.extract().axis, float).ravel(), "revolute"
        elif kind == "JointModelPrismaticUnaligned":
            self.axis, self.kind_class = np.asarray(jmodel.extract().axis, float).ravel(), "prismatic"
        elif kind == "JointModelHelicalUnaligned":
            ext = jmodel.extract()
            self.axis, self.kind_class = np.asarray(ext.axis, float).ravel(), "helical"
            self.pitch = float(ext.pitch)
        elif kind in _OTHER:
            self.kind_class = kind[len("JointModel"):].lower()
        else:
            raise NotImplementedError(
                f"RigidBodyDynamics: joint {jid} ({name!r}) has unsupported type {kind}; supported: "
                "JointModelRX/RY/RZ, RevoluteUnaligned, RUBX/RUBY/RUBZ, PX/PY/PZ, PrismaticUnaligned, "
                "HX/HY/HZ, HelicalUnaligned, Translation, Planar, Spherical, FreeFlyer")
        S = np.zeros((6, self.nv))
        k = self.kind_class
        if k in ("revolute", "revolute_unbounded"):
            S[3:, 0] = self.axis
        elif k == "prismatic":
            S[:3, 0] = self.axis
        elif k == "helical":
            S[:3, 0] = self.pitch * self.axis
            S[3:, 0] = self.axis
        elif k == "translation":
            S[:3, :] = np.eye(3)
        elif k == "planar":
            S[0, 0] = S[1, 1] = S[5, 2] = 1.0
        elif k == "spherical":
            S[3:, :] = np.eye(3)
        elif k == "freeflyer":
            S[:, :] = np.eye(6)
        self.S = S
        self.S_lin = ca.sparsify(ca.DM(S[:3, :]))
        self.S_ang = ca.sparsify(ca.DM(S[3:, :]))

    def transform(self, qj) -> Tuple[Any, Any]:
        """M_J(q_j) = (R, p); qj is this joint's slice of q (SX column)."""
        k = self.kind_class
        zero = ca.DM.zeros(3, 1)
        if k in ("revolute", "helical"):
            R = _rot_axis(self.axis, ca.cos(qj[0]), ca.sin(qj[0]))
            p = zero if k == "revolute" else ca.DM(self.pitch * self.axis) * qj[0]
            return R, p
        if k == "revolute_unbounded":
            return _rot_axis(self.axis, qj[0], qj[1]), zero
        if k == "prismatic":
            return ca.DM.eye(3), ca.DM(self.axis) * qj[0]
        if k == "translation":
            return ca.DM.eye(3), qj[0:3]
        if k == "planar":
            return _rot_axis(_unit(2), qj[2], qj[3]), ca.vertcat(qj[0], qj[1], 0)
        if k == "spherical":
            return _quat_rot(qj[0], qj[1], qj[2], qj[3]), zero
        if k == "freeflyer":
            return _quat_rot(qj[3], qj[4], qj[5], qj[6]), qj[0:3]
        raise AssertionError(k)  # pragma: no cover


def _is_zero(x) -> bool:
    return isinstance(x, ca.DM) and not np.any(np.asarray(x))


# ----------------------------------------------------------------------------- main class


class RigidBodyDynamics:
    """Symbolic (CasADi SX) rigid-body algorithms over a pinocchio.Model's joints, placements, inertias.

    Args:
        model: a ``pinocchio.Model`` (read once, at construction; later edits are not seen).
        gravity: (3,) gravity vector; default ``model.gravity.linear``.

    Attributes:
        nq, nv: configuration and velocity dimensions; model: the pinocchio model.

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
        self._joints: List[Optional[_Joint]] = [None]
        for i in range(1, self.njoints):
            self._joints.append(_Joint(model.joints[i], i, str(model.names[i])))
        self._parents = [int(p) for p in model.parents]
        self._placements = []
        for i in range(self.njoints):
            M = model.jointPlacements[i]
            self._placements.append((np.asarray(M.rotation, float).copy(), np.asarray(M.translation, float).copy()))
        # Body inertias as (m, h = m c, Ibar = I_c - m [c]x [c]x about the joint origin), numeric.
        self._inertias = []
        for i in range(self.njoints):
            Y = model.inertias[i]
            m = float(Y.mass)
            c = np.asarray(Y.lever, float).reshape(3)
            Ic = np.asarray(Y.inertia, float).reshape(3, 3)
            Sc = np.array([[0, -c[2], c[1]], [c[2], 0, -c[0]], [-c[1], c[0], 0]])
            self._inertias.append((m, m * c, Ic - m * Sc @ Sc, c))
        self._mass = sum(self._inertias[i][0] for i in range(1, self.njoints))
        # Parent of every velocity dof (-1: none) for the tree-sparse L^T D L factorisation.
        self._dof_parent = [-1] * self.nv
        for i in range(1, self.njoints):
            J = self._joints[i]
            par = self._parents[i]
            prev = -1
            while par > 0 and self._joints[par].nv == 0:  # pragma: no cover (no nv=0 joints supported)
                par = self._parents[par]
            if par > 0:
                prev = self._joints[par].idx_v + self._joints[par].nv - 1
            for k in range(J.nv):
                self._dof_parent[J.idx_v + k] = prev
                prev = J.idx_v + k
        # Frames.
        self._frame_names = [str(f.name) for f in model.frames]
        self._frames = []
        for f in model.frames:
            pj = int(f.parentJoint) if hasattr(f, "parentJoint") else int(f.parent)
            self._frames.append((pj, np.asarray(f.placement.rotation, float).copy(),
                                 np.asarray(f.placement.translation, float).copy()))
        self._mx_cache: Dict[Any, ca.Function] = {}

    # ------------------------------------------------------------------ input handling

    def _col(self, x, n: int, what: str):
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
        if isinstance(frame, str):
            try:
                return self._frame_names.index(frame)
            except ValueError:
                raise KeyError(f"frame {frame!r} is not in the model; frames: {self._frame_names}") from None
        if isinstance(frame, (int, np.integer)) and not isinstance(frame, bool):
            if 0 <= int(frame) < len(self._frames):
                return int(frame)
            raise KeyError(f"frame id {int(frame)} is not in the model ({len(self._frames)} frames)")
        raise TypeError(f"frame must be a name or an integer id, got {type(frame).__name__}")

    # ------------------------------------------------------------------ kinematics building blocks

    def _local_transforms(self, q) -> List[Optional[Tuple[Any, Any]]]:
        """liMi = jointPlacements[i] * M_J(q_i) for every joint (index 0: None)."""
        X: List[Optional[Tuple[Any, Any]]] = [None]
        for i in range(1, self.njoints):
            J = self._joints[i]
            Rj, pj = J.transform(q[J.idx_q:J.idx_q + J.nq])
            R0, p0 = self._placements[i]
            R0d, p0d = ca.DM(R0), ca.DM(p0)
            if np.array_equal(R0, np.eye(3)):
                R, p = Rj, (p0d + pj if not _is_zero(pj) else p0d)
            else:
                R = ca.mtimes(R0d, Rj)
                p = p0d + ca.mtimes(R0d, pj) if not _is_zero(pj) else p0d
            X.append((R, p))
        return X

    def _joints_to(self, upto: Optional[int]):
        """Joint ids from the root to ``upto`` in order (all joints when None)."""
        if upto is None:
            return range(1, self.njoints)
        chain = []
        j = upto
        while j > 0:
            chain.append(j)
            j = self._parents[j]
        return reversed(chain)

    def _world_transforms(self, X, upto: Optional[int] = None) -> Dict[int, Tuple[Any, Any]]:
        """oMi for joint ``upto`` and its ancestors (all joints when None)."""
        needed = self._joints_to(upto)
        oM: Dict[int, Tuple[Any, Any]] = {0: (ca.DM.eye(3), ca.DM.zeros(3, 1))}
        for i in needed:
            R, p = X[i]
            par = self._parents[i]
            if par == 0:
                oM[i] = (R, p)
            else:
                Rp, pp = oM[par]
                oM[i] = (ca.mtimes(Rp, R), pp + ca.mtimes(Rp, p))
        return oM

    def _velocities(self, X, v, upto: Optional[int] = None) -> Dict[int, Tuple[Any, Any]]:
        """Local spatial velocities (lin, ang) of joint ``upto`` and its ancestors (all when None)."""
        needed = self._joints_to(upto)
        vel: Dict[int, Tuple[Any, Any]] = {}
        for i in needed:
            J = self._joints[i]
            vq = v[J.idx_v:J.idx_v + J.nv]
            vJl, vJa = ca.mtimes(J.S_lin, vq), ca.mtimes(J.S_ang, vq)
            par = self._parents[i]
            if par == 0:
                vel[i] = (vJl, vJa)
            else:
                R, p = X[i]
                vl, va = self._act_inv_motion(R, p, *vel[par])
                vel[i] = (vl + vJl, va + vJa)
        return vel

    @staticmethod
    def _act_inv_motion(R, p, lin, ang):
        """(R, p)^-1 . [lin; ang] for a motion (parent -> child coordinates)."""
        Rt = R.T
        ang_c = ca.mtimes(Rt, ang)
        if _is_zero(p):
            return ca.mtimes(Rt, lin), ang_c
        return ca.mtimes(Rt, lin - _cross(p, ang)), ang_c

    @staticmethod
    def _act_force(R, p, lin, ang):
        """(R, p) . [lin; ang] for a force (child -> parent coordinates); lin, ang may be 3 x k."""
        f = ca.mtimes(R, lin)
        n = ca.mtimes(R, ang)
        if _is_zero(p):
            return f, n
        return f, n + _cross(p, f)

    def _apply_inertia(self, i: int, lin, ang):
        m, h, Ibar, _ = self._inertias[i]
        hd = ca.DM(h)
        return m * lin - _cross(hd, ang), ca.mtimes(ca.DM(Ibar), ang) + _cross(hd, lin)

    # ------------------------------------------------------------------ algorithms (SX in, SX out)

    def _rnea_impl(self, X, v, a, fext: Mapping[int, Any], with_velocity: bool = True) -> ca.SX:
        nj = self.njoints
        vel: List[Any] = [None] * nj
        f: List[Any] = [None] * nj
        a0 = (ca.DM(-self.gravity), ca.DM.zeros(3, 1))
        acc: List[Any] = [None] * nj
        for i in range(1, nj):
            J = self._joints[i]
            R, p = X[i]
            par = self._parents[i]
            vq = v[J.idx_v:J.idx_v + J.nv]
            aq = a[J.idx_v:J.idx_v + J.nv]
            vJl, vJa = ca.mtimes(J.S_lin, vq), ca.mtimes(J.S_ang, vq)
            al, aa = self._act_inv_motion(R, p, *(a0 if par == 0 else acc[par]))
            al = al + ca.mtimes(J.S_lin, aq)
            aa = aa + ca.mtimes(J.S_ang, aq)
            if par == 0 or not with_velocity:
                vl, va = vJl, vJa
            else:
                pl, pa = self._act_inv_motion(R, p, *vel[par])
                # v_i x vJ = (liMi^-1 v_par) x vJ, since vJ x vJ = 0.
                al = al + _cross(pa, vJl) + _cross(pl, vJa)
                aa = aa + _cross(pa, vJa)
                vl, va = pl + vJl, pa + vJa
            vel[i] = (vl, va)
            acc[i] = (al, aa)
            fl, fa = self._apply_inertia(i, al, aa)
            if with_velocity:
                hl, ha = self._apply_inertia(i, vl, va)
                fl = fl + _cross(va, hl)
                fa = fa + _cross(va, ha) + _cross(vl, hl)
            if i in fext:
                fe = fext[i]
                fl = fl - fe[0:3]
                fa = fa - fe[3:6]
            f[i] = [fl, fa]
        tau: List[Any] = [None] * self.nv
        for i in range(nj - 1, 0, -1):
            J = self._joints[i]
            fl, fa = f[i]
            ti = ca.mtimes(J.S_lin.T, fl) + ca.mtimes(J.S_ang.T, fa)
            for k in range(J.nv):
                tau[J.idx_v + k] = ti[k]
            par = self._parents[i]
            if par > 0:
                R, p = X[i]
                gl, ga = self._act_force(R, p, fl, fa)
                f[par][0] = f[par][0] + gl
                f[par][1] = f[par][1] + ga
        return ca.vertcat(*tau) if tau else ca.SX(0, 1)

    def _crba_impl(self, X) -> ca.SX:
        nj, nv = self.njoints, self.nv
        # Composite inertias (m, h, Ibar) in each joint's local frame.
        comp = [None] * nj
        for i in range(1, nj):
            m, h, Ibar, _ = self._inertias[i]
            comp[i] = [m, ca.DM(h), ca.DM(Ibar)]
        for i in range(nj - 1, 0, -1):
            par = self._parents[i]
            if par > 0:
                m, h, Ibar = comp[i]
                R, p = X[i]
                y = ca.mtimes(R, h)
                Ib = ca.mtimes(ca.mtimes(R, Ibar), R.T)
                if not _is_zero(p):
                    Sp, Sy = _skew(p), _skew(y)
                    Ib = Ib - ca.mtimes(Sy, Sp) - ca.mtimes(Sp, Sy) - m * ca.mtimes(Sp, Sp)
                    y = y + m * p
                comp[par][0] = comp[par][0] + m
                comp[par][1] = comp[par][1] + y
                comp[par][2] = comp[par][2] + Ib
        Mrows = [[ca.SX(0)] * nv for _ in range(nv)]
        for i in range(nj - 1, 0, -1):
            J = self._joints[i]
            m, h, Ibar = comp[i]
            Sl, Sa = J.S_lin, J.S_ang
            Fl = m * Sl - ca.mtimes(_skew(h), Sa)
            Fa = ca.mtimes(Ibar, Sa) + ca.mtimes(_skew(h), Sl)
            j = i
            while j > 0:
                Jj = self._joints[j]
                blk = ca.mtimes(Jj.S_lin.T, Fl) + ca.mtimes(Jj.S_ang.T, Fa)
                for r in range(Jj.nv):
                    for c in range(J.nv):
                        Mrows[Jj.idx_v + r][J.idx_v + c] = blk[r, c]
                        Mrows[J.idx_v + c][Jj.idx_v + r] = blk[r, c]
                par = self._parents[j]
                if par > 0:
                    Fl, Fa = self._act_force(*X[j], Fl, Fa)
                j = par
        if nv == 0:
            return ca.SX(0, 0)
        return ca.vertcat(*[ca.horzcat(*row) for row in Mrows])

    def _ltdl_factor(self, M) -> dict:
        """Featherstone's tree-sparse L^T D L factorisation of M (RBDA sec. 6.5): no fill across
        branches, so the two legs of a walker stay decoupled."""
        n = self.nv
        lam = self._dof_parent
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

    def _ltdl_apply(self, H: dict, b) -> ca.SX:
        """Solve with a factor from :meth:`_ltdl_factor` for one right-hand side b (nv,)."""
        n = self.nv
        lam = self._dof_parent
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

    def _ltdl_solve(self, M, b) -> ca.SX:
        """Solve M x = b (tree-sparse L^T D L)."""
        return self._ltdl_apply(self._ltdl_factor(M), b)

    # ------------------------------------------------------------------ public API

    def rnea(self, q, v, a, fext=None) -> ca.SX:
        """Inverse dynamics tau (nv,) = M(q) a + C(q, v) v + g(q) - sum_i J_i^T fext_i.

        fext: optional ``{joint_id: (6,) [f; n]}`` (or a length-njoints sequence, pinocchio-style),
        spatial forces in each joint's LOCAL frame.
        """
        def impl(q, v, a, fx):
            return self._rnea_impl(self._local_transforms(q), v, a, fx)
        return self._dispatch("rnea", impl, (q, v, a), (("q", self.nq), ("v", self.nv), ("a", self.nv)), fext)

    def crba(self, q) -> ca.SX:
        """Joint-space mass matrix M(q) (nv, nv), full and symmetric (composite-rigid-body algorithm)."""
        return self._dispatch("crba", lambda q, fx: self._crba_impl(self._local_transforms(q)), (q,), (("q", self.nq),))

    def nonlinear_effects(self, q, v) -> ca.SX:
        """Coriolis, centrifugal and gravity terms (nv,) = rnea(q, v, 0)."""
        def impl(q, v, fx):
            return self._rnea_impl(self._local_transforms(q), v, ca.SX.zeros(self.nv, 1), {})
        return self._dispatch("nle", impl, (q, v), (("q", self.nq), ("v", self.nv)))

    def gravity_torques(self, q) -> ca.SX:
        """Generalised gravity g(q) (nv,) = rnea(q, 0, 0)."""
        def impl(q, fx):
            z = ca.SX.zeros(self.nv, 1)
            return self._rnea_impl(self._local_transforms(q), z, z, {}, with_velocity=False)
        return self._dispatch("gravity", impl, (q,), (("q", self.nq),))

    def aba(self, q, v, tau, fext=None) -> ca.SX:
        """Forward dynamics a (nv,): M(q) a = tau - rnea(q, v, 0, fext), by a tree-sparse L^T D L solve."""
        def impl(q, v, tau, fx):
            X = self._local_transforms(q)
            rhs = tau - self._rnea_impl(X, v, ca.SX.zeros(self.nv, 1), fx)
            return self._ltdl_solve(self._crba_impl(X), rhs)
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
        M = self._crba_impl(self._local_transforms(qs))
        if diagonal is not None:
            M = M + ca.diag(self._col(diagonal, self.nv, "diagonal"))
        H = self._ltdl_factor(M)
        return ca.horzcat(*[self._ltdl_apply(H, rhs[:, k]) for k in range(rhs.size2())])

    def frame_placement(self, q, frame) -> Tuple[ca.SX, ca.SX]:
        """World placement (R (3, 3), p (3,)) of a frame (name or id)."""
        fid = self._frame_id(frame)

        def impl(q, fx):
            pj, Rf, pf = self._frames[fid]
            Rj, pj_ = self._world_transforms(self._local_transforms(q), upto=pj)[pj]
            return ca.vertcat(ca.mtimes(Rj, ca.DM(Rf)), (pj_ + ca.mtimes(Rj, ca.DM(pf))).T)
        out = self._dispatch(f"frame_placement_{fid}", impl, (q,), (("q", self.nq),))
        return out[0:3, :], out[3, :].T

    def frame_position(self, q, frame) -> ca.SX:
        """World position (3,) of a frame's origin (name or id) -- e.g. a contact point."""
        fid = self._frame_id(frame)

        def impl(q, fx):
            pj, _, pf = self._frames[fid]
            Rj, pj_ = self._world_transforms(self._local_transforms(q), upto=pj)[pj]
            return pj_ + ca.mtimes(Rj, ca.DM(pf))
        return self._dispatch(f"frame_position_{fid}", impl, (q,), (("q", self.nq),))

    def frame_rotation(self, q, frame) -> ca.SX:
        """World orientation (3, 3) of a frame (name or id)."""
        fid = self._frame_id(frame)

        def impl(q, fx):
            pj, Rf, _ = self._frames[fid]
            Rj, _ = self._world_transforms(self._local_transforms(q), upto=pj)[pj]
            return ca.mtimes(Rj, ca.DM(Rf))
        return self._dispatch(f"frame_rotation_{fid}", impl, (q,), (("q", self.nq),))

    def frame_velocity(self, q, v, frame) -> ca.SX:
        """World-frame linear velocity (3,) of a frame's origin (pinocchio's LOCAL_WORLD_ALIGNED linear part)."""
        fid = self._frame_id(frame)

        def impl(q, v, fx):
            pj, _, pf = self._frames[fid]
            if pj == 0:
                return ca.SX.zeros(3, 1)
            X = self._local_transforms(q)
            Rj, _ = self._world_transforms(X, upto=pj)[pj]
            vl, va = self._velocities(X, v, upto=pj)[pj]
            return ca.mtimes(Rj, vl - _cross(ca.DM(pf), va))  # v + w x r
        return self._dispatch(f"frame_velocity_{fid}", impl, (q, v), (("q", self.nq), ("v", self.nv)))

    def frame_jacobian(self, q, frame) -> ca.SX:
        """World-aligned translational Jacobian (3, nv) of a frame's origin: frame_velocity = J v."""
        fid = self._frame_id(frame)

        def impl(q, fx):
            pj, _, pf = self._frames[fid]
            X = self._local_transforms(q)
            oM = self._world_transforms(X, upto=pj)
            Rj, pjw = oM[pj]
            pfw = pjw + ca.mtimes(Rj, ca.DM(pf))
            cols = [ca.SX.zeros(3, 1) for _ in range(self.nv)]
            j = pj
            while j > 0:
                J = self._joints[j]
                R, p = oM[j]
                lin = ca.mtimes(R, J.S_lin)
                ang = ca.mtimes(R, J.S_ang)
                blk = lin - _cross(pfw - p, ang)  # (R s_w) x (p_f - p_j) = -(p_f - p_j) x (R s_w)
                for k in range(J.nv):
                    cols[J.idx_v + k] = blk[:, k]
                j = self._parents[j]
            return ca.horzcat(*cols) if cols else ca.SX(3, 0)
        return self._dispatch(f"frame_jacobian_{fid}", impl, (q,), (("q", self.nq),))

    def _check_mass(self):
        if self._mass <= 0:
            raise ValueError("the model's moving bodies have zero total mass; the centre of mass is undefined")

    def center_of_mass(self, q) -> ca.SX:
        """World position (3,) of the centre of mass of all moving bodies."""
        self._check_mass()

        def impl(q, fx):
            oM = self._world_transforms(self._local_transforms(q))
            acc = ca.DM.zeros(3, 1)
            for i in range(1, self.njoints):
                m, h, _, _ = self._inertias[i]
                if m == 0:
                    continue
                R, p = oM[i]
                acc = acc + m * p + ca.mtimes(R, ca.DM(h))
            return acc / self._mass
        return self._dispatch("com", impl, (q,), (("q", self.nq),))

    def center_of_mass_velocity(self, q, v) -> ca.SX:
        """World-frame velocity (3,) of the centre of mass."""
        self._check_mass()

        def impl(q, v, fx):
            X = self._local_transforms(q)
            oM = self._world_transforms(X)
            vel = self._velocities(X, v)
            acc = ca.DM.zeros(3, 1)
            for i in range(1, self.njoints):
                m, h, _, _ = self._inertias[i]
                if m == 0:
                    continue
                R, _ = oM[i]
                vl, va = vel[i]
                acc = acc + ca.mtimes(R, m * vl + _cross(va, ca.DM(h)))
            return acc / self._mass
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
        if self._mass > 0:
            out["com"] = ca.Function("com", [q], [self.center_of_mass(q)], ["q"], ["com"])
            out["com_velocity"] = ca.Function("com_velocity", [q, v], [self.center_of_mass_velocity(q, v)],
                                              ["q", "v"], ["vcom"])
        return out
