"""The joints of a ``pinocchio.Model`` parsed for the rigid-body bridge.

Supported joints: ``JointModelRX/RY/RZ``, ``RevoluteUnaligned``, ``RUBX/RUBY/RUBZ`` (unbounded
revolute), ``PX/PY/PZ``, ``PrismaticUnaligned``, ``HX/HY/HZ``, ``HelicalUnaligned``, ``Translation``,
``Planar``, ``Spherical`` and ``FreeFlyer``. Others (``SphericalZYX``, ``Universal``, ``Ellipsoid``,
``Mimic``, ``Composite``, ``RevoluteUnboundedUnaligned`` ...) raise ``NotImplementedError`` naming
the type. Every supported joint has a constant motion subspace ``S`` (so no joint bias term).
Configurations with cos/sin pairs (``RUBX/Y/Z``, ``Planar``) or quaternions (``Spherical``,
``FreeFlyer``: ``[x, y, z, qx, qy, qz, qw]``) are used as given, without renormalisation, exactly
like pinocchio (which assumes them normalised).
"""

from __future__ import annotations

from typing import Any, Optional, Tuple

import casadi as ca
import numpy as np

from .spatial import quat_rot, rot_axis, unit

__all__ = ["Joint"]

_REVOLUTE = {"JointModelRX": 0, "JointModelRY": 1, "JointModelRZ": 2}
_REVOLUTE_UNBOUNDED = {"JointModelRUBX": 0, "JointModelRUBY": 1, "JointModelRUBZ": 2}
_PRISMATIC = {"JointModelPX": 0, "JointModelPY": 1, "JointModelPZ": 2}
_HELICAL = {"JointModelHX": 0, "JointModelHY": 1, "JointModelHZ": 2}
_OTHER = {"JointModelRevoluteUnaligned", "JointModelPrismaticUnaligned", "JointModelHelicalUnaligned",
          "JointModelTranslation", "JointModelPlanar", "JointModelSpherical", "JointModelFreeFlyer"}


class Joint:
    """One parsed joint: index ranges, constant motion subspace S (6, nv) and its transform M_J(q).

    Attributes:
        kind: pinocchio's short name (``"JointModelRY"`` ...); kind_class: ``"revolute"``,
        ``"revolute_unbounded"``, ``"prismatic"``, ``"helical"``, ``"translation"``, ``"planar"``,
        ``"spherical"`` or ``"freeflyer"``.
        id, name: the joint's id and name in the model.
        idx_q, idx_v, nq, nv: its slices ``q[idx_q:idx_q + nq]``, ``v[idx_v:idx_v + nv]``.
        axis: (3,) unit axis (revolute, prismatic, helical joints) or None; pitch: helical pitch.
        S: (6, nv) motion subspace; S_lin, S_ang: its rows 0:3 and 3:6 as sparse DM.
    """

    def __init__(self, jmodel, jid: int, name: str):
        kind = jmodel.shortname()
        self.kind, self.id, self.name = kind, jid, name
        self.idx_q, self.idx_v, self.nq, self.nv = int(jmodel.idx_q), int(jmodel.idx_v), int(jmodel.nq), int(jmodel.nv)
        self.axis: Optional[np.ndarray] = None
        self.pitch = 0.0
        self._classify(jmodel, kind, jid, name)
        self.S = self._motion_subspace()
        self.S_lin = ca.sparsify(ca.DM(self.S[:3, :]))
        self.S_ang = ca.sparsify(ca.DM(self.S[3:, :]))

    def _classify(self, jmodel, kind: str, jid: int, name: str) -> None:
        """Set kind_class, axis and pitch from the joint type; NotImplementedError if unsupported."""
        if kind in _REVOLUTE:
            self.axis, self.kind_class = unit(_REVOLUTE[kind]), "revolute"
        elif kind in _REVOLUTE_UNBOUNDED:
            self.axis, self.kind_class = unit(_REVOLUTE_UNBOUNDED[kind]), "revolute_unbounded"
        elif kind in _PRISMATIC:
            self.axis, self.kind_class = unit(_PRISMATIC[kind]), "prismatic"
        elif kind in _HELICAL:
            self.axis, self.kind_class = unit(_HELICAL[kind]), "helical"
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

    def _motion_subspace(self) -> np.ndarray:
        """The constant motion subspace S (6, nv), linear rows first."""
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
        return S

    def transform(self, qj) -> Tuple[Any, Any]:
        """M_J(q_j) = (R (3, 3), p (3, 1)); qj is this joint's slice of q (SX column, (nq, 1))."""
        k = self.kind_class
        zero = ca.DM.zeros(3, 1)
        if k in ("revolute", "helical"):
            R = rot_axis(self.axis, ca.cos(qj[0]), ca.sin(qj[0]))
            p = zero if k == "revolute" else ca.DM(self.pitch * self.axis) * qj[0]
            return R, p
        if k == "revolute_unbounded":
            return rot_axis(self.axis, qj[0], qj[1]), zero
        if k == "prismatic":
            return ca.DM.eye(3), ca.DM(self.axis) * qj[0]
        if k == "translation":
            return ca.DM.eye(3), qj[0:3]
        if k == "planar":
            return rot_axis(unit(2), qj[2], qj[3]), ca.vertcat(qj[0], qj[1], 0)
        if k == "spherical":
            return quat_rot(qj[0], qj[1], qj[2], qj[3]), zero
        if k == "freeflyer":
            return quat_rot(qj[3], qj[4], qj[5], qj[6]), qj[0:3]
        raise AssertionError(k)  # pragma: no cover
