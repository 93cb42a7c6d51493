"""Rigid-body dynamics and smoothed contact as exact CasADi expressions.

:class:`RigidBodyDynamics` turns a ``pinocchio.Model`` (joints, placements, inertias, frames) into
CasADi SX expressions for inverse dynamics (RNEA), the mass matrix (CRBA), forward dynamics (a
sparse linear solve), frame kinematics and the centre of mass, so that every derivative the ring
solver needs is exact. Its parts:

* :mod:`.rigid_body`: the public front end, input checks and the SX/MX dispatch;
* :mod:`.algorithms`: RNEA, CRBA and the tree-sparse ``L^T D L`` solve;
* :mod:`.kinematics`: the kinematic tree read from the model, joint placements and velocities;
* :mod:`.joints`: the supported joint types, their motion subspaces and transforms;
* :mod:`.spatial`: the small spatial algebra (cross products, rotations, SE3 actions);
* :mod:`.contact`: ground contact by stochastic complementarity (smoothed contact impulses).
"""

from .rigid_body import RigidBodyDynamics

__all__ = ["RigidBodyDynamics"]
