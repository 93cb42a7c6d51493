"""Smooth ground contact by stochastic complementarity (Tassa & Todorov, RSS 2010).

Rigid contact over one time step ``h`` at the velocity level (method notes, section 9). For a
contact point with gap ``z`` (height above the ground), normal and tangential velocities ``vn``,
``vt`` and contact-less ("free") accelerations ``an_free``, ``at_free`` the unknown normal impulse
``lam`` (N s) changes the predicted *gap rate* ::

    w = b + A lam,     b = vn + h an_free + z / h,     A = (J M^-1 J^T)_nn

and rigid contact is the complementarity problem ``lam >= 0, w >= 0, lam w = 0`` with the kinked
solution ``lam = max(0, -b / A)``. ``h w`` is the gap after the step, ``z + h vn+``, when positions
are updated with the new velocity (semi-implicit Euler, ``z+ = z + h vn+``). That is why ``b``
carries the position term ``z / h``: the contact pushes exactly as hard as needed to end the step
*on* the ground, so a point that has penetrated (``z < 0``) is pushed out within one step instead
of its penetration being frozen in (velocity-level contact without it drifts into the ground), and
a point above the ground may approach at up to ``z / h`` without any force, so it lands exactly
instead of being stopped a step early.

Units. ``A`` is the point's inverse effective mass, the diagonal of the Delassus matrix
``J M^-1 J^T`` (1/kg) *without* a factor ``h``; then ``lam`` is an impulse, and the force to put
into a continuous-time drift is ``lam / h`` (generalised force ``J^T lam / h``). (With ``A = h J
M^-1 J^T`` the same formulas return forces instead of impulses; do not divide by ``h`` twice.)

Stochastic complementarity. With Gaussian noise of scale ``s`` (velocity units) on ``b`` the
expected solution is ``lam_s = (s / A) g(-b / s)``, ``g(t) = t Phi(t) + phi(t)``, a Gaussian-smoothed
ramp: C-infinity, ``g' = Phi``, ``g'' = phi``, ``0 < g(t) - max(0, t) <= phi(0) = 0.399``, so
``0 < lam_s - max(0, -b/A) <= 0.399 s / A``. Exact consequence: the gap rate after the step is
``w = b + A lam_s = s g(b / s) > 0``, so a single contact *never* ends a step below the ground
(penetration zero, not just small); the price of smoothing is that the contact ends each step a
little *above* it (``h s g(b/s)``), i.e. a force appears once the predicted gap ``z + h(vn + h
an_free)`` is within about ``2 s h`` of the ground, and a resting point floats at
``z* = h s u``, ``u = g(u - h g0 / s)`` (``z* <= 0.4 h s`` for ``s <= h g0 / 0.4``).

Explicit Euler (the ring's edge ``x+ = x + h a(x)``). There positions use the *old* velocity,
``z+ = z + h vn``, and the new velocity first moves the point one step later. The semi-implicit
``b`` then makes the resting contact a marginally stable oscillator (the linearised step has
determinant exactly 1: it rings forever). ``ContactParams(integrator="explicit")`` aims at the gap
two steps ahead instead, ``b = vn + h an_free + (z + h vn) / h``, which is the exact analogue
(deadbeat for rigid contact, damped with ``|eigenvalue|^2 = Phi < 1`` when smoothed). Use it when
the contact forces go into a drift integrated by explicit Euler.

Friction. Given the normal impulse, the friction impulse is the sticking impulse ``-bt / At``
(``bt = vt + h at_free``) projected onto the cone ``|lam_t| <= mu lam_n``: a clip, again a kink. The
default (``friction="gaussian"``) is its stochastic-complementarity expectation with Gaussian
noise of scale ``eps`` (velocity units) on ``bt``: with ``y = bt / At``, ``c = mu lam_n``,
``sigma = eps / At``, ``lam_t = -E clip(Y, -c, c)`` for ``Y ~ N(y, sigma^2)``, i.e. ::

    lam_t = -( c - sigma g((c - y) / sigma) + sigma g(-(c + y) / sigma) )

C-infinity in ``(y, c)``, strictly inside the cone, exactly zero at ``c = 0``, and, unlike the
algebraic projection ``-y c / sqrt(c^2 + y^2 + eps^2)`` (``friction="sqrt"``, also
available), it sticks *exactly* (up to ``exp(-(c - |y|)^2 / 2 sigma^2)`` terms) whenever the demand
is inside the cone by a few ``sigma``: the algebraic one gives up ``1 - 1/sqrt(1 + (y/c)^2)`` of
the sticking impulse at every step (11% at half the cone), so a body pushed at half of ``mu m g``
creeps steadily.

Several contacts. Contacts coupled through the same body form an LCP with the full Delassus
matrix ``D = J M^-1 J^T`` (normal and tangential rows of all contacts). ``decoupled=True`` (the
default; the Jacobi approximation) treats each contact with its own diagonal entry as if it were
alone. That is exact for one contact per body and cheap, but coupled contacts each get an impulse
sized to stop themselves: with ``D_ij > 0`` (heel and toe of one foot, nearly rigidly linked, the
body's mass behind both) the impulses add up and overshoot (the rigid post-step gap rate is
``-b D_ij / D_ii`` instead of zero: a hop, and a foot resting higher than it should); with
``D_ij < 0`` (the ends of a free rod, ``D_12 = -2``, ``D_ii = 4``) they undershoot: the contact
penetrates (about ``h |v| / 2`` on landing), is pushed out by the position term with a rebound, and
rests slightly below the ground. The exact alternative is a projected Gauss-Seidel solve of the
LCP; ``decoupled=False`` runs ``sweeps`` smoothed Gauss-Seidel sweeps with the full ``D``
(off-diagonal and normal-tangent coupling included), starting from the decoupled solution. Each
sweep is a composition of smooth functions, so the result is as smooth (but it is not the exact
expectation of the stochastic LCP, only a smooth approximation converging to its fixed point). It
converges with the rate of Gauss-Seidel on ``D``, ``(D_ij / D_ii)^2`` per sweep for a symmetric
pair: fast for the rod, ``1/4``, slow for heel and toe close together, ``(0.99/1.01)^2 = 0.96`` for
a foot 0.2 long under a body of inertia 1, where a few sweeps are *worse* than Jacobi (the first
contact in the order takes the load, which rocks the foot). See ``tests/test_contact.py`` for
the measured costs.

Everything accepts CasADi SX/MX/DM (symbolic, exact AD) or floats/NumPy arrays (vectorised over
contact points; CasADi inputs as column vectors), and returns the same kind.
"""

from __future__ import annotations

import dataclasses
import math
from numbers import Real
from typing import Any

import casadi as ca
import numpy as np
from scipy import special as _special

from ..errors import InputError

__all__ = [
    "ContactParams", "smoothed_ramp", "normal_impulse", "friction_impulse", "contact_impulses",
    "delassus_matrix", "contact_generalized_force",
]

_CASADI = (ca.SX, ca.MX, ca.DM)
_INV_SQRT_2PI = 1.0 / math.sqrt(2.0 * math.pi)
_INV_SQRT_2 = 1.0 / math.sqrt(2.0)
PHI0 = _INV_SQRT_2PI  # g(0) = phi(0) = max_t (g(t) - max(0, t))


def _is_casadi(*xs) -> bool:
    return any(isinstance(x, _CASADI) for x in xs)


def _to_casadi(x):
    if isinstance(x, _CASADI):
        return x
    if isinstance(x, Real):
        return float(x)
    return ca.DM(np.asarray(x, dtype=float).reshape(-1, 1) if np.ndim(x) <= 1 else np.asarray(x, float))


def _to_numpy(x):
    return float(x) if isinstance(x, Real) else np.asarray(x, dtype=float)


def _normal_pdf(t, cas: bool):
    return (ca.exp if cas else np.exp)(-0.5 * t * t) * _INV_SQRT_2PI


def _normal_cdf(t, cas: bool):
    if cas:
        return 0.5 * (1.0 + ca.erf(t * _INV_SQRT_2))
    return 0.5 * _special.erfc(-t * _INV_SQRT_2)  # accurate in the lower tail, where g cancels


def smoothed_ramp(t):
    """``g(t) = t Phi(t) + phi(t)`` = E max(0, t + xi), xi ~ N(0, 1): the Gaussian-smoothed ramp.

    Elementwise: t of any shape, the result of the same shape.

    C-infinity, convex, ``g' = Phi``, ``g'' = phi``, ``g(t) - g(-t) = t``,
    ``0 < g(t) - max(0, t) <= phi(0)`` and ``g(t) ~ phi(t) / t^2`` as ``t -> -inf``.
    CasADi SX/MX/DM in, same out (Phi via ``casadi.erf``); float/array in, float/array out (Phi via
    ``scipy.special.erfc``, accurate in the lower tail). The CasADi value can be off by ~1e-16 in
    absolute terms in the far lower tail (``1 + erf`` cancels), never more.
    """
    cas = _is_casadi(t)
    t = _to_casadi(t) if cas else _to_numpy(t)
    return t * _normal_cdf(t, cas) + _normal_pdf(t, cas)


def normal_impulse(b, A, s):
    """Expected solution of ``0 <= lam  _|_  b + A lam >= 0`` with N(0, s^2) noise on ``b``.

    ``(s / A) g(-b / s)``; tends to the rigid ``max(0, -b / A)`` as ``s -> 0`` with error at most
    ``phi(0) s / A`` (attained at ``b = 0``). ``A > 0``. Units: those of ``b / A``. Elementwise:
    scalars or (K,) entries, one per contact point (CasADi: (K, 1) columns); returns the same shape.
    """
    if _is_casadi(b, A, s):
        b, A, s = _to_casadi(b), _to_casadi(A), _to_casadi(s)
    else:
        b, A, s = _to_numpy(b), _to_numpy(A), _to_numpy(s)
    return (s / A) * smoothed_ramp(-b / s)


def friction_impulse(bt, At, lam_n, mu, eps, model: str = "gaussian"):
    """Smooth projection of the sticking impulse ``-bt / At`` onto the cone ``|lam_t| <= mu lam_n``.

    ``bt``: tangential velocity the point would have after the step without friction
    (``vt + h at_free``, plus coupling terms); ``At``: tangential inverse effective mass
    (``(J M^-1 J^T)_tt``); ``eps``: smoothing, velocity units. Elementwise over scalars or (K,)
    entries (CasADi: (K, 1) columns), one per contact point. With ``y = bt / At``, ``c = mu lam_n``:

    * ``model="gaussian"`` (default): ``-E clip(Y, -c, c)``, ``Y ~ N(y, (eps/At)^2)``, i.e.
      ``-(c - sigma g((c - y)/sigma) + sigma g(-(c + y)/sigma))``, ``sigma = eps / At``. Sticks up to
      exponentially small terms while ``|y| < c - 2 sigma``, slides with ``|lam_t| -> c``, zero at
      ``c = 0``, ``|lam_t| < c``.
    * ``model="sqrt"``: ``-y c / sqrt(c^2 + y^2 + eps_i^2)`` with ``eps_i = eps / At`` (the algebraic
      projection, ``eps`` again in velocity units). Same limits, but leaks a fraction
      ``1 - 1/sqrt(1 + (y/c)^2)`` of the sticking impulse inside the cone.
    """
    cas = _is_casadi(bt, At, lam_n, mu, eps)
    conv = _to_casadi if cas else _to_numpy
    bt, At, lam_n, mu, eps = (conv(v) for v in (bt, At, lam_n, mu, eps))
    y = bt / At
    c = mu * lam_n
    if model == "gaussian":
        sig = eps / At
        # c - sig g((c - y)/sig) + sig g(-(c + y)/sig) = E clip(Y, -c, c): this arrangement of the
        # identity g(t) = t + g(-t) is exactly 0 at c = 0 for every y.
        e_clip = c - sig * smoothed_ramp((c - y) / sig) + sig * smoothed_ramp(-(c + y) / sig)
        return -e_clip
    if model == "sqrt":
        ei = eps / At
        return -y * c / (ca.sqrt if cas else np.sqrt)(c * c + y * y + ei * ei)
    raise InputError("friction", f"unknown friction model {model!r}; use 'gaussian' or 'sqrt'")


def _check_positive(name, value, allow_zero=False):
    if isinstance(value, _CASADI):  # symbolic parameters (continuation in s, say) are allowed
        return
    if isinstance(value, bool) or not isinstance(value, Real) or not math.isfinite(value) \
            or value < 0 or (value == 0 and not allow_zero):
        raise InputError(name, f"must be a finite number {'>=' if allow_zero else '>'} 0, got {value!r}")


@dataclasses.dataclass(frozen=True)
class ContactParams:
    """Parameters of the smooth contact model.

    Fields:
        s: normal smoothing (noise scale on the gap rate ``b``), velocity units (m/s), > 0. A force
            appears when the predicted gap ``z + h(vn + h an_free)`` is within ~``2 s h`` of the ground;
            a resting contact floats at ``z* <= 0.4 h s`` for ``s <= 2.5 h g0`` (1.5 mm for s = 0.3,
            3.8 mm for s = 0.5 at h = 1/80).
        mu: Coulomb friction coefficient, >= 0.
        eps: friction smoothing, velocity units (m/s), > 0; sticking is exact while the demand is
            inside the cone by more than about ``2 eps / At``.
        decoupled: True: Jacobi (each contact alone with its own diagonal Delassus entries).
            False: ``sweeps`` smoothed Gauss-Seidel sweeps with the full Delassus matrix (pass
            ``delassus=`` to :func:`contact_impulses`).
        sweeps: number of Gauss-Seidel sweeps (or Newton iterations) when ``decoupled`` is False.
        coupled_solver: ``"gauss_seidel"`` (default) or ``"newton"``: Newton's method on the
            smoothed fixed point of the normal impulses ``lam_i = (s/W_ii) g(-(b_i + sum_j W_ij
            lam_j)/s)`` with the full normal Delassus block W, started from the decoupled impulses;
            each iteration is smooth and converges quadratically, which Gauss-Seidel does not for a
            light foot's heel and toe (rate about 0.96 per sweep). Friction then follows each
            contact's own tangential demand, including the normal impulses' coupling.
        friction: ``"gaussian"`` (default) or ``"sqrt"``, see :func:`friction_impulse`.
        friction_coupling: with ``coupled_solver="newton"`` and Gaussian friction: True runs
            ``sweeps`` Newton iterations on the friction impulses' own fixed point
            ``lam_t,i = Psi_i(bt_i + (D_tn lam_n)_i + sum_{j != i} D_tt,ij lam_t,j)`` too, after the
            normal ones. False (the default, for compatibility) sets each friction impulse from its
            own demand alone (Jacobi). That is wrong for heel and toe of one foot: their tangential
            rows of D are nearly equal (the foot's translation), each impulse is sized to stop the
            foot by itself, and in an optimised gait the stance foot then creeps inside the cone
            (measured on the walker: the heel slides up to 0.2 m/s under a load of 50 N with
            ``|F_t| / F_n`` below 0.1).
        friction_compliance: r >= 0, used with ``friction_coupling``: each contact's tangential
            inverse mass is taken as ``(1 + r) At`` in the coupled friction solve. For heel and toe
            of a rigid foot the tangential rows of D are equal and only the sum of the two impulses
            is determined (the Newton matrix is singular at r = 0); r > 0 picks the even split and
            leaves ``r / (2 + r)`` of a sticking foot's tangential velocity per step (2.4% at the
            default 0.05), a compliance as in the regularised solvers of physics engines.
        integrator: ``"semi_implicit"`` (``z+ = z + h v+``, the default) or ``"explicit"``
            (``z+ = z + h v``, the ring's Euler edge): which gap the contact aims at, see module doc.
        normal_compliance: R >= 0 (1/kg, the units of ``A_n``): each contact's normal inverse
            mass is taken as ``A_n + R`` in the decoupled and the coupled solves alike, a compliant
            contact (the diagonal regulariser of MuJoCo's soft constraints). Rigid contact leaves
            the load split undetermined whenever the normal rows of ``D`` are dependent, as for two
            flat feet side by side under straight legs (the normal block is singular there, and
            the coupled Newton's four iterations then land anywhere along its null space: forces
            that jump by 170 N between the feet under perturbations of 1e-6). ``W + R I`` is
            positive definite, so the split is unique and smooth in the state and Newton converges
            in a few iterations. The price is a resting sink of ``h^2 R F`` under a steady normal
            force F (a stiffness ``1 / (h^2 R)``). With ``R = r / m``, m the body's whole mass, a
            body landing flat on K points keeps about ``r / (K + r)`` of its approach velocity over
            the step and rests about ``h^2 r g / K`` deep. 0 (the default) is rigid.

    s, mu and eps may be CasADi symbols (e.g. for a continuation in s).
    """

    s: Any
    mu: Any
    eps: Any
    decoupled: bool = True
    sweeps: int = 4
    coupled_solver: str = "gauss_seidel"
    friction: str = "gaussian"
    integrator: str = "semi_implicit"
    friction_coupling: bool = False
    friction_compliance: float = 0.05
    normal_compliance: float = 0.0

    def __post_init__(self):
        _check_positive("s", self.s)
        _check_positive("mu", self.mu, allow_zero=True)
        _check_positive("eps", self.eps)
        if not isinstance(self.decoupled, bool):
            raise InputError("decoupled", f"must be True or False, got {self.decoupled!r}")
        if isinstance(self.sweeps, bool) or not isinstance(self.sweeps, int) or self.sweeps < 1:
            raise InputError("sweeps", f"must be an integer >= 1, got {self.sweeps!r}")
        if self.coupled_solver not in ("gauss_seidel", "newton"):
            raise InputError("coupled_solver", f"use 'gauss_seidel' or 'newton', got {self.coupled_solver!r}")
        if self.friction not in ("gaussian", "sqrt"):
            raise InputError("friction", f"use 'gaussian' or 'sqrt', got {self.friction!r}")
        if not isinstance(self.friction_coupling, bool):
            raise InputError("friction_coupling", f"must be True or False, got {self.friction_coupling!r}")
        _check_positive("friction_compliance", self.friction_compliance, allow_zero=True)
        _check_positive("normal_compliance", self.normal_compliance, allow_zero=True)
        if self.friction_coupling and self.friction != "gaussian":
            raise InputError("friction_coupling", "needs friction='gaussian' (its slope is used in Newton)")
        if self.integrator not in ("semi_implicit", "explicit"):
            raise InputError("integrator",
                             f"use 'semi_implicit' or 'explicit', got {self.integrator!r}")


def _entries(v, K, cas):
    """The K scalar entries of a column vector / 1-D array / scalar (broadcast)."""
    if cas:
        if isinstance(v, float) or v.numel() == 1:
            return [v if isinstance(v, float) else v[0]] * K
        return [v[i] for i in range(K)]
    v = np.asarray(v, dtype=float).reshape(-1)
    return [float(v[0])] * K if v.size == 1 else [float(x) for x in v]


def _size(v, cas):
    if cas:
        return 1 if isinstance(v, float) else v.numel()
    return int(np.size(v))


def contact_impulses(z, vn, vt, an_free, at_free, A_n, A_t, h, params: ContactParams,
                     delassus=None):
    """Normal and friction impulses ``(lam_n, lam_t)`` (N s) of K contact points over one step h.

    z: gaps (heights above ground); vn, vt: normal and tangential point velocities; an_free,
    at_free: the points' accelerations without contact forces (including the ``Jdot qdot`` terms);
    A_n, A_t: diagonal entries ``(J M^-1 J^T)_nn``, ``(J M^-1 J^T)_tt`` (inverse effective masses,
    1/kg, no factor h); h: time step; params: :class:`ContactParams`. Each is a column vector of K
    entries (CasADi) or a 1-D array / scalar (NumPy, broadcast); scalars broadcast in either.

    delassus: only with ``params.decoupled=False``: the full (2K, 2K) Delassus matrix
    ``J M^-1 J^T`` with rows and columns ordered ``(n_1 .. n_K, t_1 .. t_K)`` (see
    :func:`delassus_matrix`); its off-diagonal entries couple the contacts in the Gauss-Seidel
    sweeps (the diagonal used is ``A_n``, ``A_t``).

    Returns column vectors (CasADi) or 1-D arrays (NumPy) of K entries. Forces for a
    continuous-time drift are ``lam / h``. Post-step velocities: ``v+ = v + h a_free + M^-1 J^T lam``.
    """
    p = params
    args = (z, vn, vt, an_free, at_free, A_n, A_t, h, p.s, p.mu, p.eps, delassus)
    cas = _is_casadi(*args)
    conv = _to_casadi if cas else _to_numpy
    z, vn, vt, an_free, at_free, A_n, A_t = (conv(v) for v in (z, vn, vt, an_free, at_free, A_n, A_t))
    h, s, mu, eps = conv(h), conv(p.s), conv(p.mu), conv(p.eps)
    _check_positive("h", h)

    if p.integrator == "semi_implicit":
        bn = vn + h * an_free + z / h          # (z + h vn+) / h without the impulse
    else:
        bn = vn + h * an_free + (z + h * vn) / h   # (z+ + h vn+) / h, z+ = z + h vn
    bt = vt + h * at_free
    if p.normal_compliance:  # R = 0 leaves the rigid graph as it was
        A_n = A_n + p.normal_compliance

    lam_n = normal_impulse(bn, A_n, s)
    lam_t = friction_impulse(bt, A_t, lam_n, mu, eps, p.friction)
    if p.decoupled:
        return lam_n, lam_t

    if delassus is None:
        raise InputError("delassus", "decoupled=False needs the full (2K, 2K) Delassus matrix")
    K = max(_size(v, cas) for v in (z, vn, vt, an_free, at_free, A_n, A_t))
    D = conv(delassus)
    shape = (D.size1(), D.size2()) if cas else np.shape(D)
    if tuple(shape) != (2 * K, 2 * K):
        raise InputError("delassus", f"must be ({2 * K}, {2 * K}) for {K} contacts, got {shape}")
    bn_, bt_, an_, at_ = (_entries(v, K, cas) for v in (bn, bt, A_n, A_t))
    ln, lt = _entries(lam_n, K, cas), _entries(lam_t, K, cas)
    Dn = [[D[i, j] for j in range(2 * K)] for i in range(2 * K)]

    def coupling(row, skip):
        total = 0.0
        for j in range(K):
            if j != skip:
                total = total + Dn[row][j] * ln[j]
            if K + j != skip:
                total = total + Dn[row][K + j] * lt[j]
        return total

    if p.coupled_solver == "newton":
        return _newton_coupled(bn_, bt_, an_, at_, ln, lt, Dn, K, s, mu, eps, p, cas)

    for _ in range(p.sweeps):
        for i in range(K):
            ln[i] = normal_impulse(bn_[i] + coupling(i, i), an_[i], s)
            lt[i] = friction_impulse(bt_[i] + coupling(K + i, K + i), at_[i], ln[i], mu, eps,
                                     p.friction)
    if cas:
        return ca.vertcat(*ln), ca.vertcat(*lt)
    return np.array(ln, dtype=float), np.array(lt, dtype=float)


def _newton_coupled(bn, bt, An, At, ln, lt, D, K, s, mu, eps, p, cas):
    """Newton iterations on ``F(lam) = lam - Phi(lam)`` for the normal impulses (see
    :class:`ContactParams`), friction held at its decoupled value in the normal demand."""
    cdf = (lambda t: 0.5 * (1 + ca.erf(t / np.sqrt(2)))) if cas else (lambda t: 0.5 * (1 + _erf(t / np.sqrt(2))))
    fric_n = [sum(D[i][K + j] * lt[j] for j in range(K)) for i in range(K)]
    for _ in range(p.sweeps):
        beta = [bn[i] + fric_n[i] + sum(D[i][j] * ln[j] for j in range(K) if j != i) for i in range(K)]
        phi = [normal_impulse(beta[i], An[i], s) for i in range(K)]
        slope = [cdf(-beta[i] / s) / An[i] for i in range(K)]  # -dPhi_i/dbeta_i
        # Jacobian of F: I + diag(slope) W_offdiag
        rows = [[(1.0 if i == j else slope[i] * D[i][j]) for j in range(K)] for i in range(K)]
        resid = [ln[i] - phi[i] for i in range(K)]
        if cas:
            Jm = ca.vertcat(*[ca.horzcat(*r) for r in rows])
            step = ca.solve(Jm, ca.vertcat(*resid))
            ln = [ln[i] - step[i] for i in range(K)]
        else:
            step = np.linalg.solve(np.array(rows, dtype=float), np.array(resid, dtype=float))
            ln = [ln[i] - step[i] for i in range(K)]
    bt_n = [bt[i] + sum(D[K + i][j] * ln[j] for j in range(K)) for i in range(K)]
    lt = [friction_impulse(bt_n[i], At[i], ln[i], mu, eps, p.friction) for i in range(K)]
    if p.friction_coupling:
        Ar = [(1.0 + p.friction_compliance) * At[i] for i in range(K)]
        for _ in range(p.sweeps):
            beta = [bt_n[i] + sum(D[K + i][K + j] * lt[j] for j in range(K) if j != i) for i in range(K)]
            psi = [friction_impulse(beta[i], Ar[i], ln[i], mu, eps, p.friction) for i in range(K)]
            # dPsi_i/dbeta_i = -(Phi((c - y)/sig) - Phi(-(c + y)/sig)) / A, y = beta/A, sig = eps/A
            slope = []
            for i in range(K):
                y, c, sig = beta[i] / Ar[i], mu * ln[i], eps / Ar[i]
                slope.append(-(cdf((c - y) / sig) - cdf(-(c + y) / sig)) / Ar[i])
            rows = [[(1.0 if i == j else -slope[i] * D[K + i][K + j]) for j in range(K)] for i in range(K)]
            resid = [lt[i] - psi[i] for i in range(K)]
            step = _solve_unit_diagonal(rows, resid)
            lt = [lt[i] - step[i] for i in range(K)]
    if cas:
        return ca.vertcat(*ln), ca.vertcat(*lt)
    return np.array(ln, dtype=float), np.array(lt, dtype=float)


def _solve_unit_diagonal(rows, rhs):
    """Solve ``A s = rhs`` for a small matrix with unit diagonal (lists of SX or floats) by
    Gaussian elimination without pivoting. Written out because CasADi's symbolic ``solve`` (a
    QR with square roots) has non-finite derivatives where a column below the diagonal is exactly
    zero, which happens whenever a contact carries no load; the friction Newton matrix
    ``I + diag(slope) D_offdiag`` keeps its pivots away from zero (``friction_compliance``)."""
    K = len(rows)
    A = [list(r) for r in rows]
    b = list(rhs)
    for k in range(K):
        for i in range(k + 1, K):
            f = A[i][k] / A[k][k]
            for j in range(k, K):
                A[i][j] = A[i][j] - f * A[k][j]
            b[i] = b[i] - f * b[k]
    x = [0.0] * K
    for i in reversed(range(K)):
        x[i] = (b[i] - sum(A[i][j] * x[j] for j in range(i + 1, K))) / A[i][i]
    return x


def _erf(x):
    return _special.erf(x)


def delassus_matrix(J_n, J_t, M):
    """``D = J M^-1 J^T`` for ``J = [J_n; J_t]`` (K x nq each): rows/cols ``(n_1..n_K, t_1..t_K)``.

    ``M`` the (nq, nq) mass matrix; CasADi (``casadi.solve``) or NumPy. Its diagonal gives ``A_n``
    and ``A_t`` for :func:`contact_impulses`.
    """
    if _is_casadi(J_n, J_t, M):
        J = ca.vertcat(_to_casadi(J_n), _to_casadi(J_t))
        Mc = _to_casadi(M)
        return J @ ca.solve(Mc, J.T)
    J = np.vstack([np.atleast_2d(J_n), np.atleast_2d(J_t)])
    return J @ np.linalg.solve(np.asarray(M, float), J.T)


def contact_generalized_force(J_n, J_t, lam_n, lam_t, h):
    """Generalised force (nq,) ``(J_n^T lam_n + J_t^T lam_t) / h`` to add to a continuous-time drift.

    J_n, J_t: (K, nq) contact Jacobians; lam_n, lam_t: (K,) impulses; h: the time step.
    """
    if _is_casadi(J_n, J_t, lam_n, lam_t, h):
        J_n, J_t, lam_n, lam_t = (_to_casadi(v) for v in (J_n, J_t, lam_n, lam_t))
        return (J_n.T @ lam_n + J_t.T @ lam_t) / h
    return (np.atleast_2d(J_n).T @ np.atleast_1d(lam_n) + np.atleast_2d(J_t).T @ np.atleast_1d(lam_t)) / h
