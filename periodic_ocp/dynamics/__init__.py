"""Rigid-body dynamics as exact CasADi expressions.

:class:`RigidBodyDynamics` turns a ``pinocchio.Model`` (joints, placements, inertias, frames) into
CasADi SX expressions for inverse dynamics (RNEA), the mass matrix (CRBA), forward dynamics (a
sparse linear solve), frame kinematics and the centre of mass, so that every derivative the ring
solver needs is exact.
"""

from .rigid_body import RigidBodyDynamics

__all__ = ["RigidBodyDynamics"]
