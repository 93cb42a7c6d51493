"""The small spatial algebra of the rigid-body bridge: 3-vectors, rotations and SE3 actions as SX.

A spatial motion is ``[lin; ang]`` (linear first), a spatial force ``[f; n]`` (force first); an SE3
``(R, p)`` maps child coordinates to parent coordinates, ``x_parent = R x_child + p``. Numeric
zeros are tested with :func:`is_zero` so that structural zeros never enter the expression graphs.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

__all__ = ["skew", "cross", "rot_axis", "quat_rot", "unit", "is_zero", "act_inv_motion", "act_force"]


def skew(p) -> ca.SX:
    """[p]x as a 3x3 matrix (p: 3x1 SX or DM)."""
    return ca.vertcat(ca.horzcat(0, -p[2], p[1]), ca.horzcat(p[2], 0, -p[0]), ca.horzcat(-p[1], p[0], 0))


def cross(a, b):
    """a x b for 3x1 a and 3xk b (column-wise)."""
    return ca.mtimes(skew(a), b)


def rot_axis(axis: np.ndarray, c, s) -> ca.SX:
    """Rodrigues' rotation (3, 3) about the unit axis (3,) with cos/sin of the angle given (SX scalars)."""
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


def quat_rot(x, y, z, w) -> ca.SX:
    """Eigen's ``Quaternion::toRotationMatrix`` (3, 3) (assumes a unit quaternion, as pinocchio does)."""
    tx, ty, tz = 2 * x, 2 * y, 2 * z
    twx, twy, twz = tx * w, ty * w, tz * w
    txx, txy, txz = tx * x, ty * x, tz * x
    tyy, tyz, tzz = ty * y, tz * y, tz * z
    return ca.vertcat(ca.horzcat(1 - (tyy + tzz), txy - twz, txz + twy),
                      ca.horzcat(txy + twz, 1 - (txx + tzz), tyz - twx),
                      ca.horzcat(txz - twy, tyz + twx, 1 - (txx + tyy)))


def unit(i: int) -> np.ndarray:
    """The i-th unit vector (3,)."""
    e = np.zeros(3)
    e[i] = 1.0
    return e


def is_zero(x) -> bool:
    """True for a numeric (DM) all-zero value; symbolic values are never zero."""
    return isinstance(x, ca.DM) and not np.any(np.asarray(x))


def act_inv_motion(R, p, lin, ang):
    """(R, p)^-1 . [lin; ang] for a motion (parent -> child coordinates); lin, ang (3, 1)."""
    Rt = R.T
    ang_c = ca.mtimes(Rt, ang)
    if is_zero(p):
        return ca.mtimes(Rt, lin), ang_c
    return ca.mtimes(Rt, lin - cross(p, ang)), ang_c


def act_force(R, p, lin, ang):
    """(R, p) . [lin; ang] for a force (child -> parent coordinates); lin, ang may be (3, k)."""
    f = ca.mtimes(R, lin)
    n = ca.mtimes(R, ang)
    if is_zero(p):
        return f, n
    return f, n + cross(p, f)
