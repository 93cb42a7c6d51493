"""The grid baseline: the average-cost linearly-solvable MDP on a 2-D grid (paper section 5.1, Fig. 2a-d).

The continuous problem ``dx = a(x) dt + B(x) (u dt + sigma dw)`` with cost rate
``q(x) + |u|^2 / (2 sigma^2)`` is the h -> 0 limit of the discrete LMDP with passive dynamics
``p(x'|x) = N(x + h a(x), h sigma^2 B B^T)`` and state cost ``h q(x)`` (paper section 3.1, eq. 3).
On a grid the average-cost LMDP is the Perron eigenproblem::

    lambda z = G z,        G = diag(exp(-h q)) P          (P row-stochastic, S x S)

with ``z`` the right principal eigenvector (the desirability ``exp(-v)``), ``r`` the left one (the
forward filtering density), the stationary density of the optimally controlled chain
``mu ~ z * r`` and the optimal average cost rate ``-log(lambda) / h``. The optimally controlled
transition is ``pi(x'|x) ~ p(x'|x) z(x')``.

The grid, its transition matrix and the limits of its step are built by
:mod:`periodic_ocp.baselines.lmdp_grid` (supported problems, the cylinder, resolution, step limits).

The weights are scaled by ``exp(dt min q)`` for the eigensolve (the reported eigenvalue and rate
are those of ``G`` itself), so a large cost level does not underflow. A factorisation or eigensolve
that still fails raises ``InputError`` naming ``dt`` (noise resolved: decrease dt) or ``grid``
(noise unresolved: refine the grid or increase dt) with that advice, never a bare traceback.

The eigenvectors are found with ARPACK in shift-invert mode: the spectral gap of G is O(h), so
plain Arnoldi converges slowly, while ``(G - s I)^{-1}`` with ``s`` just above the bound
``exp(-h min q) >= rho(G)`` has a well-separated dominant eigenvalue (the Perron root is the
eigenvalue of G nearest to any ``s >= rho(G)``). One sparse LU factorisation serves both the right
and (transposed) the left eigenvector; the reported eigenvalue is the two-sided Rayleigh quotient
``r^T G z / r^T z`` of the two (second-order accurate, so ``-log(lambda) / h`` stays precise for
small h).
"""

from __future__ import annotations

import dataclasses
import time
import warnings
from typing import Any

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from .lmdp_grid import GridLMDP, build_lmdp
from ..errors import InputError
from ..interrupts import interruptible
from ..problem.problem import Problem

__all__ = ["LMDPResult", "solve_lmdp"]

ZR_MIN = 1e-10  # z . r below this (max z = 1, sum r = 1): the Perron vectors do not overlap


# ---- the solution -----------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True, eq=False)
class LMDPResult:
    """The grid LMDP solution (G = ``grid`` nodes per axis, m = 1 control channel).

    Index convention: ``z[i1, i2]`` is the value at ``(x1[i1], x2[i2])``; the same for r, mu, u.

    Fields:
        grid: G.
        dt: the Euler step h.
        bounds: (lo, hi) of both axes (of x2 only on a cylinder).
        x1, x2: (G,) the axes.
        turn: the first state's turn on a cylinder (x1 periodic), else 0.
        z: (G, G) desirability exp(-v), the right Perron eigenvector, scaled to max 1.
        r: (G, G) forward filtering density, the left Perron eigenvector, scaled to sum 1.
        mu: (G, G) stationary density of the optimally controlled chain, z * r normalised to sum 1.
        u: (G, G, m) optimal control at the nodes.
        eigenvalue: the Perron root lambda of G = diag(exp(-h q)) P.
        cost_rate: the optimal average cost rate -log(lambda) / h.
        nnz: nonzeros of the passive transition matrix P.
        build_seconds: wall time to evaluate the problem and assemble P.
        eig_seconds: wall time of the LU factorisation, both eigensolves and the control.
    """

    grid: int
    dt: float
    bounds: tuple
    x1: np.ndarray
    x2: np.ndarray
    z: np.ndarray
    r: np.ndarray
    mu: np.ndarray
    u: np.ndarray
    eigenvalue: float
    cost_rate: float
    nnz: int
    build_seconds: float
    eig_seconds: float
    turn: float = 0.0

    def policy(self, X: np.ndarray) -> np.ndarray:
        """The grid policy at arbitrary states: (R, 2) -> (R, m).

        Bilinear interpolation of ``u`` on the grid; states outside ``bounds`` are clamped to the
        edge, so the policy is defined everywhere (for closed-loop simulation). On a cylinder the
        first state is taken modulo its turn, the last node's neighbour the first.
        """
        X = np.atleast_2d(np.asarray(X, dtype=float))
        if X.ndim != 2 or X.shape[1] != 2:
            raise InputError("X", f"states must have shape (R, 2), got {X.shape}")
        lo, hi = self.bounds
        G = self.grid
        d = (hi - lo) / (G - 1)
        f = np.clip((X - lo) / d, 0.0, G - 1.0)
        i = np.minimum(np.floor(f).astype(np.intp), G - 2)
        t = f - i
        i1, i2 = i[:, 0], i[:, 1]
        t1, t2 = t[:, :1], t[:, 1:]
        n1 = i1 + 1
        if self.turn > 0:  # the circle: x1 modulo the turn, node G - 1's neighbour node 0
            f1 = np.mod(X[:, 0] / (self.turn / G), G)
            i1 = np.minimum(np.floor(f1).astype(np.intp), G - 1)
            t1 = (f1 - i1)[:, None]
            n1 = (i1 + 1) % G
        u = self.u
        return ((1 - t1) * (1 - t2) * u[i1, i2] + (1 - t1) * t2 * u[i1, i2 + 1]
                + t1 * (1 - t2) * u[n1, i2] + t1 * t2 * u[n1, i2 + 1])

    def to_dict(self) -> dict[str, Any]:
        """The JSON-able scalars of the result."""
        return {
            "grid": self.grid,
            "dt": self.dt,
            "turn": self.turn,
            "cost_rate": self.cost_rate,
            "eigenvalue": self.eigenvalue,
            "nnz": self.nnz,
            "eig_seconds": self.eig_seconds,
            "build_seconds": self.build_seconds,
        }


def _perron(A: sp.spmatrix, shift: float, OPinv: spla.LinearOperator) -> tuple[float, np.ndarray]:
    """Perron root and a nonnegative eigenvector of the nonnegative matrix A by shift-invert ARPACK."""
    S = A.shape[0]
    vals, vecs = spla.eigs(A, k=1, sigma=shift, OPinv=OPinv, which="LM", v0=np.ones(S))
    lam = float(vals[0].real)
    v = vecs[:, 0]
    v = v * np.exp(-1j * np.angle(v[np.argmax(np.abs(v))]))  # undo ARPACK's arbitrary phase
    v = np.maximum(v.real, 0.0)  # the Perron vector is >= 0; drop round-off of the tiny entries
    v = A @ v / lam              # one power step keeps v >= 0 and removes the clipping error
    return lam, v


def solve_lmdp(problem: Problem, grid: int = 201, bounds=(-4.0, 4.0), dt: float = 0.05,
               truncate: float = 4.0) -> LMDPResult:
    """Solve the average-cost LMDP of ``problem`` on a ``grid x grid`` grid (see module docstring).

    Args:
        problem: a 2-D problem with one channel entering the second state, B(x) = [0, b(x)]^T.
        grid: nodes per axis (>= 3); S = grid^2 states.
        bounds: (lo, hi), the grid is ``linspace(lo, hi, grid)`` on both axes.
        dt: the Euler step h (> 0).
        truncate: the x2 Gaussian is kept within this many standard deviations (>= 1).

    Returns:
        :class:`LMDPResult`. The optimal control is the mean shift of the controlled over the
        passive transition, ``u = B^+ (E_pi[x'] - E_p[x']) / h``: in the interior
        ``E_p[x'] = x + h a(x)`` (the discretisation preserves the mean), so this is
        ``B^+ ((E_pi[x'] - x) / h - a(x))``; using the discrete passive mean keeps the truncated
        rows at the grid edges from showing a spurious control.

    Raises:
        InputError: naming ``problem``, ``grid``, ``dt``, ``bounds`` or ``truncate`` for an
            unsupported problem or invalid argument; ``dt`` for a step beyond the limits where
            the kernel degenerates (module docstring: decrease dt; or below the cost's round-off:
            increase it); and when the eigensolve finds no unique Perron root, or fails, ``grid``
            where the grid is too coarse for the per-step noise (refine it or increase dt) and
            ``dt`` where the noise is resolved (decrease dt).
    """
    t0 = time.perf_counter()
    m = build_lmdp(problem, grid=grid, bounds=bounds, dt=dt, truncate=truncate)
    t1 = time.perf_counter()

    h, G = m.dt, m.grid
    field, advice, sd_cells = _advice(m, problem.sigma)
    if sd_cells < 0.5:
        warnings.warn(f"{advice}; the x2 steps round to the nearest node and the solution is a "
                      "discretisation artefact", RuntimeWarning, stacklevel=2)
    # G scaled by exp(h min q): the same eigenvectors, the Perron root times exp(h min q) (<= 1,
    # and 1 at the cheapest node's row), so a large cost level cannot underflow the weights
    qmin = float(m.q.min())
    A = sp.csr_matrix(sp.diags(np.exp(-h * (m.q - qmin))) @ m.P)
    try:
        lam_right, z, lam_left, r = _perron_pair(A, h, m.q - qmin)
    except RuntimeError as exc:  # singular shift-invert factor, ARPACK (no) convergence errors
        raise InputError(field, f"the eigensolver failed ({exc}): {advice}") from None
    lam, z, r, mu = _stationary(A, lam_right, z, lam_left, r, field, advice)
    u = _optimal_control(m, z)
    t2 = time.perf_counter()

    arrays = dict(z=z.reshape(G, G), r=r.reshape(G, G), mu=mu.reshape(G, G), u=u.reshape(G, G, 1))
    for arr in arrays.values():
        arr.setflags(write=False)
    return LMDPResult(grid=G, dt=h, bounds=m.bounds, x1=m.x1, x2=m.x2, turn=m.turn, **arrays,
                      eigenvalue=float(np.exp(-h * qmin) * lam), cost_rate=float(qmin - np.log(lam) / h),
                      nnz=int(m.P.nnz),
                      build_seconds=t1 - t0, eig_seconds=t2 - t1)


def _advice(m: GridLMDP, sigma: float) -> tuple[str, str, float]:
    """What to change when the chain has no usable Perron pair: ``(field, advice, sd_cells)``, the
    median per-step noise sd in cells deciding the direction. Unresolved noise (under a cell):
    refine the grid or increase dt, which widens the noise. Resolved noise: the trouble is not the
    resolution but the step, so decrease dt (or refine the grid)."""
    h, G, (lo, hi) = m.dt, m.grid, m.bounds
    d = (hi - lo) / (G - 1)
    sd_cells = float(np.median(np.sqrt(h) * sigma * np.abs(m.noise[:, 1, 0]))) / d
    where = f"the {G} x {G} grid on {[lo, hi]}"
    if sd_cells < 1.0:
        return "grid", (f"{where} does not resolve the per-step noise at dt = {h:g} (noise sd sqrt(dt) "
                        f"sigma |b| = {sd_cells:.3g} cells); refine the grid or increase dt so the sd "
                        "is at least about one cell"), sd_cells
    return "dt", (f"{where} resolves the per-step noise at dt = {h:g} (sd {sd_cells:.3g} cells), so "
                  f"the step is what degenerates the chain; decrease dt (below {h:g}, e.g. to "
                  f"{h / 10:g}) or refine the grid"), sd_cells


def _perron_pair(A: sp.csr_matrix, h: float, q: np.ndarray):
    """Right and left Perron pairs ``(lam_right, z (S,), lam_left, r (S,))`` of A (S, S) =
    ``diag(exp(-h q)) P``.

    One shift-invert LU serves both; ``q`` (S,) is the state cost rate that bounds rho(A).
    """
    S = A.shape[0]
    # rho(A) <= max row sum = exp(-h min q); a shift at or above it makes the Perron root the
    # eigenvalue nearest the shift. The small slack keeps A - shift I nonsingular when lambda = 1;
    # it must stay well below the spectrum's spread ~ h (max q - min q), or every shift-inverted
    # eigenvalue is ~ 1 / slack and ARPACK crawls (the oscillator at dt = 1e-9 on the 201 grid:
    # thousands of solves with a slack of 1e-6, 21 with 1e-12), hence proportional to it.
    slack = max(1e-13, 1e-6 * min(1.0, h * float(q.max() - q.min())))
    shift = float(np.exp(-h * q.min())) * (1.0 + slack)
    # A - shift I is strictly row diagonally dominant (row sums of A <= exp(-h min q) < shift),
    # so LU needs no pivoting for stability. The natural (row-major) order is a band of width
    # ~grid + K, and banded LU fills less and runs faster here than COLAMD or minimum degree
    # (201^2 oscillator: 1.6 s and 1.6e7 factor nonzeros vs 3.0 s and 1.8e7 with COLAMD).
    lu = interruptible(spla.splu, sp.csc_matrix(A - shift * sp.identity(S, format="csr")), permc_spec="NATURAL")
    op = spla.LinearOperator((S, S), matvec=lu.solve, dtype=float)
    opT = spla.LinearOperator((S, S), matvec=lambda b: lu.solve(b, trans="T"), dtype=float)
    lam_right, z = _perron(A, shift, op)
    lam_left, r = _perron(sp.csr_matrix(A.T), shift, opT)
    return lam_right, z, lam_left, r


def _stationary(A, lam_right: float, z, lam_left: float, r, field: str, advice: str):
    """The Perron root, z (S,) scaled to max 1, r (S,) to sum 1 and the stationary density mu (S,).

    Raises InputError(field, advice) when the chain has no unique Perron root or splits.
    """
    if not (lam_right > 0 and np.isfinite(lam_right)) or abs(lam_left - lam_right) > 1e-8 * lam_right:
        # the Perron root is not separated from the rest of the spectrum (a nearly reducible chain)
        raise InputError(field, f"the eigensolver found no unique Perron root (right {lam_right!r}, "
                                 f"left {lam_left!r}): {advice}")
    z = z / z.max()
    r = r / r.sum()
    zr = float(z @ r)
    if not zr > ZR_MIN:
        # a reducible chain whose Perron root belongs to several classes: z and r live on
        # different states and there is no unique stationary density. With max z = 1 and sum r = 1,
        # z . r is round-off (~1e-16 S max r) when the two barely overlap: then mu = z r / z . r
        # would be noise (the 3 x 3 oscillator grid at dt = 1e-3, with absorbing nodes: ~1e-41)
        raise InputError(field, f"the discrete chain splits into disconnected parts (z . r = {zr:.3g}, "
                                f"no overlap of the right and left Perron vectors): {advice}")
    # the two-sided Rayleigh quotient is accurate to O(residual^2): it keeps -log(lambda) / h
    # precise when lambda is near 1 (small dt)
    lam = float(r @ (A @ z)) / zr
    mu = z * r / zr
    return lam, z, r, mu


def _optimal_control(m: GridLMDP, z: np.ndarray) -> np.ndarray:
    """The optimal control (S,) at the nodes: B^+ (E_pi[x'] - E_p[x']) / h with pi(x'|x) ~ p(x'|x) z(x')."""
    h = m.dt
    P = m.P
    Pz = P @ z
    with np.errstate(divide="ignore", invalid="ignore"):
        Epi2 = (P @ (z * m.states[:, 1])) / Pz
    Ep2 = P @ m.states[:, 1]
    b = m.noise[:, 1, 0]
    binv = np.divide(1.0, b, out=np.zeros_like(b), where=b != 0)  # B^+ = B^T / |B|^2, 0 where B = 0
    return np.where(Pz > 0, binv * (Epi2 - Ep2) / h, 0.0)
