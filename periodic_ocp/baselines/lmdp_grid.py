"""The grid of the LMDP baseline (:mod:`periodic_ocp.baselines.lmdp`): the discrete chain of a 2-D problem, its
transition matrix and the limits of its step.

The chain: passive dynamics ``p(x'|x) = N(x + h a(x), h sigma^2 B B^T)`` and state cost
``h q(x)`` (paper section 3.1, eq. 3), discretised on the grid as below; the row-stochastic P
(S x S) and the node costs q (S,) are what :func:`periodic_ocp.baselines.lmdp.solve_lmdp`'s
eigenproblem takes.

Supported problems: ``n = 2`` states, ``m = 1`` channel and noise entering the second state only
(``B(x)[0] == 0`` at every grid node), like the paper's oscillator. Then

* the x1 transition is deterministic, ``x1' = x1 + h a1(x)``; it is interpolated linearly onto the
  two neighbouring nodes of the x1 axis (exact in the mean). A target outside ``bounds`` is
  clamped to the edge node (the x1 mass never leaves the grid);
* the x2 transition is ``N(x2 + h a2(x), h sigma^2 B2(x)^2)``, discretised on the x2 grid by
  integrating the density over each node's cell ``[x2_j - d/2, x2_j + d/2]`` (normal CDF
  differences), truncated symmetrically at ``truncate`` standard deviations of the mean (a cell
  cut by the cutoff keeps only its part inside). The mass outside -- the Gaussian tails beyond
  ``truncate`` sd and whatever falls beyond the outer cell edges ``lo - d/2``, ``hi + d/2`` -- is
  *truncated*: dropped and each row renormalised to sum 1 (so the chain never leaves the grid: the
  mass that would cross an edge is given to the kept cells in proportion). Where
  ``B2(x) = 0`` the x2 step is deterministic too and is interpolated like x1. A row whose whole
  Gaussian lies off the grid sends its mass to the nearest edge node.

Index convention: the state index is row-major, ``i = i1 * grid + i2`` for the node
``(x1[i1], x2[i2])``, so a length-S vector reshaped to ``(grid, grid)`` is indexed
``z[i1, i2]``. The two axes are the same ``linspace(lo, hi, grid)``.

A cylinder. When the first state winds (``problem.winding``, an angle with turn ``tau``), its
axis is the circle itself, ``x1 = tau * arange(grid) / grid`` with no boundary: the step
``x1 + h a1`` is taken modulo ``tau`` and interpolated onto its two neighbouring nodes, the last
node's neighbour being the first, so no mass is clamped and the grid optimum is the reference
for a rotating problem. ``bounds`` then applies to x2 only. The noise stays on x2 (the
non-winding coordinate); a winding second state is refused.

Resolution: the cell width ``d = (hi - lo) / (grid - 1)`` should not exceed the per-step noise sd
``sqrt(h) sigma |b(x)|`` by much (the cell integration adds ``d^2 / 12`` to the step variance, and
the x1 interpolation a numerical diffusion ~ ``d |a1|``); both errors vanish as the grid refines
at fixed h, leaving the O(h) error of the Euler LMDP itself. Where the grid does not resolve the
noise the x2 steps round to the nearest node: :func:`solve_lmdp` warns (``RuntimeWarning``)
when the median noise sd is under half a cell, and where the chain becomes (nearly) reducible, with
no unique Perron root, raises ``InputError("grid", ...)`` with that advice (refine the grid or
increase dt, which widens the noise).

Step limits. The Euler step must be small against the dynamics on the bounds, or the transition
kernel degenerates; :func:`build_lmdp` refuses such a ``dt`` before any work, with
``InputError("dt", ...)`` naming the limit, when (measured at the nodes of the grid, and before the
build on a sample of at most 41 x 41 of them):

* the step is longer than the whole domain, ``dt max_j |a_j(x)| > hi - lo``, at half of the nodes
  or more: the step moves those nodes off the grid, where they are clamped to the edge (the limit
  is ``(hi - lo) / median max_j |a_j|``; decrease dt);
* the median per-step noise sd ``sqrt(dt) sigma |b(x)|`` exceeds ``hi - lo``: the Gaussian is
  wider than the domain and the kernel is flat, the truncation's and not the dynamics' (the limit
  is ``((hi - lo) / median sigma |b|)^2``; decrease dt or widen the bounds);
* the per-step cost spread ``dt (max q - min q)`` exceeds 700: ``exp(-dt q)`` spans more than the
  floating-point range and the costly nodes' weights underflow to 0 (decrease dt);
* ``dt (max q - min q)`` is below 1e-10: the cost rate ``-log(lambda) / dt`` would be round-off
  (increase dt).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import scipy.sparse as sp
from scipy.special import ndtr

from ..errors import InputError
from ..memory import require_memory
from ..problem.problem import Problem
from ..validation import integer, positive_float

__all__ = ["GridLMDP", "build_lmdp", "lmdp_memory_need"]


# ---- validation -------------------------------------------------------------------------------
def _validate_bounds(bounds) -> tuple[float, float]:
    """``(lo, hi)`` as floats, finite with lo < hi; InputError("bounds") otherwise."""
    try:
        lo, hi = (float(b) for b in bounds)
    except (TypeError, ValueError):
        raise InputError("bounds", f"must be a pair (lo, hi) of finite numbers, got {bounds!r}") from None
    if not (math.isfinite(lo) and math.isfinite(hi)):
        raise InputError("bounds", f"must be finite, got ({lo}, {hi})")
    if not lo < hi:
        raise InputError("bounds", f"need lo < hi, got ({lo}, {hi})")
    if not math.isfinite(hi - lo):
        raise InputError("bounds", f"the width hi - lo of ({lo:g}, {hi:g}) overflows; use narrower bounds")
    return lo, hi


# ---- the step's limits --------------------------------------------------------------------------
# h (max q - min q) above this: exp(-h q) spans more than the float range (e^-708 is the smallest
# normal double); below the other: the rate -log(lambda) / h would be round-off of lambda ~ 1
COST_SPREAD_MAX, COST_SPREAD_MIN = 700.0, 1e-10


def _check_step(h: float, lo: float, hi: float, sigma: float, a, B, q, where: str) -> None:
    """InputError("dt") when the Euler step ``h`` degenerates the kernel on ``bounds`` (module
    docstring, step limits), judged at the nodes whose a (S, 2), B (S, 2, 1), q (S,) are given;
    ``where`` names those nodes in the message."""
    width = hi - lo
    step = np.abs(a).max(axis=1)                        # the drift's largest component per node
    off = h * step > width
    if off.mean() >= 0.5:
        limit = width / float(np.median(step))
        raise InputError("dt", f"dt = {h:g} is too large: the Euler step dt |a(x)| is longer than the "
                               f"whole domain (hi - lo = {width:g}) at {int(off.sum())} of {where}, "
                               "so the step moves them off the grid and the transition kernel "
                               "degenerates (every such node is clamped to the edge); decrease dt below "
                               f"{limit:.3g} (where the median node steps the domain's width), and well "
                               "below it for an accurate Euler model")
    b = float(np.median(sigma * np.abs(B[:, 1, 0])))
    if math.sqrt(h) * b > width:
        limit = (width / b) ** 2
        fix = (f"decrease dt below {limit:.3g} or widen the bounds" if limit > 0 else
               "widen the bounds (the limit on dt, ((hi - lo) / (sigma |b|))^2, underflows to 0)")
        raise InputError("dt", f"dt = {h:g} is too large: the per-step noise sd sqrt(dt) sigma |b| = "
                               f"{math.sqrt(h) * b:.3g} (median over {where}) is wider than the domain "
                               f"(hi - lo = {width:g}), so the transition kernel degenerates to the "
                               f"truncation's flat one and forgets the dynamics; {fix}")
    spread = float(q.max() - q.min())
    if h * spread > COST_SPREAD_MAX:
        raise InputError("dt", f"dt = {h:g} is too large: the per-step cost spread dt (max q - min q) = "
                               f"{h * spread:.3g} (over {where}) exceeds {COST_SPREAD_MAX:g}, so the "
                               "weights exp(-dt q) of the costly nodes underflow to 0 and the transition "
                               f"kernel degenerates; decrease dt below {COST_SPREAD_MAX / spread:.3g}")
    if 0 < h * spread < COST_SPREAD_MIN:
        raise InputError("dt", f"dt = {h:g} is too small: the per-step cost spread dt (max q - min q) = "
                               f"{h * spread:.3g} (over {where}) is below {COST_SPREAD_MIN:g}, so the "
                               "eigenvalue exp(-dt rate) is 1 to round-off and the cost rate "
                               f"-log(lambda) / dt would be noise; increase dt to at least "
                               f"{COST_SPREAD_MIN / spread:.3g}")


def _half_window(T: float, sd_max: float, d: float, G: int) -> int:
    """K: the x2 window's half width in nodes, ``ceil(T sd_max / d) + 1`` capped at ``G - 1``
    (also when the ratio overflows)."""
    ratio = T * sd_max / d
    return G - 1 if not ratio < G else min(int(math.ceil(ratio)) + 1, G - 1)


def _sample(problem: Problem, G: int, lo: float, hi: float):
    """a, B, q at a coarse (at most 41 x 41) grid of the bounds: what is judged before the build."""
    x = np.linspace(lo, hi, min(G, 41))
    X1, X2 = np.meshgrid(x, x, indexing="ij")
    return _evaluate_on_grid(problem, np.column_stack([X1.ravel(), X2.ravel()]))


def _validate_problem(problem) -> None:
    """InputError("problem") unless the problem has n = 2 states and m = 1 channel."""
    supported = ("the grid LMDP supports 2-D problems (n = 2) with one noise/control channel "
                 "(m = 1) entering the second state only, B(x) = [0, b(x)]^T")
    if not isinstance(problem, Problem):
        raise InputError("problem", f"must be a periodic_ocp.Problem, got {type(problem).__name__}")
    if problem.n != 2:
        raise InputError("problem", f"{problem.name!r} has n = {problem.n} states; {supported}")
    if problem.m != 1:
        raise InputError("problem", f"{problem.name!r} has m = {problem.m} noise channels; {supported}")
    if problem.turns[1] > 0:
        raise InputError("problem", f"{problem.name!r} declares its second state {problem.state_names[1]!r} "
                                    "winding; the grid LMDP winds the first state only (a cylinder in x1, "
                                    "the noise on x2): order the states so the angle comes first")


# ---- the discrete model -----------------------------------------------------------------------
@dataclasses.dataclass(frozen=True, eq=False)
class GridLMDP:
    """The discretised passive dynamics and state cost on the grid (S = grid^2 states).

    Fields:
        grid: nodes per axis G.
        dt: the Euler step h.
        bounds: (lo, hi), the same for both axes (for x2 only on a cylinder).
        x1, x2: (G,) the axes.
        turn: the first state's turn when it winds (a cylinder: x1 is periodic), else 0.
        states: (S, 2) node coordinates, row i = (x1[i // G], x2[i % G]).
        P: (S, S) CSR row-stochastic passive transition matrix.
        q: (S,) state cost rate q(x) at the nodes.
        drift: (S, 2) a(x) at the nodes.
        noise: (S, 2, 1) B(x) at the nodes.
    """

    grid: int
    dt: float
    bounds: tuple
    x1: np.ndarray
    x2: np.ndarray
    states: np.ndarray
    P: sp.csr_matrix
    q: np.ndarray
    drift: np.ndarray
    noise: np.ndarray
    turn: float = 0.0

    @property
    def G(self) -> sp.csr_matrix:
        """(S, S) CSR ``diag(exp(-h q)) P``, the matrix whose Perron pair solves the LMDP."""
        return sp.csr_matrix(sp.diags(np.exp(-self.dt * self.q)) @ self.P)


def build_lmdp(problem: Problem, grid: int = 201, bounds=(-4.0, 4.0), dt: float = 0.05,
               truncate: float = 4.0) -> GridLMDP:
    """Discretise ``problem`` on a ``grid x grid`` grid over ``bounds^2`` with Euler step ``dt``.

    Vectorised over all S = grid^2 states (no Python loop over states). See the module docstring
    for the scheme, the truncation at the grid edges and the index convention. Raises
    :class:`~periodic_ocp.errors.InputError` naming the field for unsupported input.
    """
    _validate_problem(problem)
    G = integer("grid", grid, 3)
    h = positive_float("dt", dt)
    lo, hi = _validate_bounds(bounds)
    T = positive_float("truncate", truncate)
    if T < 1.0:
        raise InputError("truncate", f"must be at least 1 (standard deviations), got {T:g}: a Gaussian cut "
                                     "closer than one sd keeps under 68 % of its mass and under a third of "
                                     "its variance (and at 1e-300 every cell's mass rounds to 0)")
    n_sample = min(G, 41)
    _check_step(h, lo, hi, problem.sigma, *_sample(problem, G, lo, hi),
                f"the {n_sample * n_sample} nodes" + (f" of the {G} x {G} grid" if n_sample == G
                                                      else f" of a {n_sample} x {n_sample} sample of the bounds"))
    need = lmdp_memory_need(problem, G, (lo, hi), h, T)
    require_memory("grid", need["bytes"], f"the {G} x {G} grid LMDP ({G * G} states, about "
                   f"{need['nnz']:.3g} transition nonzeros, {need['lu_nnz']:.3g} LU nonzeros)",
                   "use a smaller grid (memory grows about as grid^3 at fixed bounds and dt) or a "
                   "smaller dt (it grows with dt too: the noise window as sqrt(dt), the LU's band as dt)")

    x = np.linspace(lo, hi, G)
    d = (hi - lo) / (G - 1)
    turn = float(problem.turns[0])
    x1 = turn * np.arange(G) / G if turn > 0 else x  # a cylinder: the circle, no boundary
    X1, X2 = np.meshgrid(x1, x, indexing="ij")
    states = np.column_stack([X1.ravel(), X2.ravel()])  # row-major: i = i1 * G + i2
    S = G * G

    a, B, q = _evaluate_on_grid(problem, states)
    if G > 41:  # the sample judged it before the build; now the grid's own nodes
        _check_step(h, lo, hi, problem.sigma, a, B, q, f"the {S} nodes of the {G} x {G} grid")
    if turn > 0:
        w1, c1 = _x1_weights_periodic(states, a, h, turn, G)
    else:
        w1, c1 = _x1_weights(states, a, h, lo, d, G)
    w2, j2 = _x2_weights(states, a, B, h, problem.sigma, lo, d, G, T)
    P = _assemble(w1, c1, w2, j2, G, S)

    for arr in (x, x1, states, q, a, B):
        arr.setflags(write=False)
    return GridLMDP(grid=G, dt=h, bounds=(lo, hi), x1=x1, x2=x, states=states, P=P, q=q,
                    drift=a, noise=B, turn=turn)


def lmdp_memory_need(problem: Problem, grid: int, bounds, dt: float, truncate: float) -> dict[str, float]:
    """Estimated peak bytes of :func:`solve_lmdp` on a ``grid x grid`` grid, before building it.

    The problem is evaluated on a coarse (at most 41 x 41) subgrid of the same bounds, which gives
    the x2 window (2K+1 nodes, from the largest noise sd), the transition nonzeros (S x 2 x window,
    an upper bound), and the LU's fill: the natural-order factor stays within each row's envelope,
    about ``|x1 shift| * grid + K`` columns either side of the diagonal. The peak is the larger of
    the assembly (about ten (S, window) float arrays) and the solve (five sparse copies of P at 16
    bytes a nonzero plus 12 bytes a factor nonzero), plus the (S,) vectors. Returns ``{"bytes",
    "nnz", "lu_nnz", "window"}``.
    """
    G, (lo, hi) = int(grid), bounds
    S, d = G * G, (hi - lo) / (G - 1)
    a, B, _ = _sample(problem, G, lo, hi)
    sd = math.sqrt(dt) * problem.sigma * np.abs(B[:, 1, 0])
    K = _half_window(truncate, float(sd.max()), d, G)
    W = 2 * K + 1
    s1 = np.floor(dt * a[:, 0] / d)                  # x1 shift in cells
    s2 = np.rint(dt * a[:, 1] / d)
    lower = np.clip(-s1 * G + K - s2, 0, S)          # envelope left and right of the diagonal
    upper = np.clip((s1 + 1) * G + K + s2, 0, S)
    nnz = float(S) * 2 * W
    lu_nnz = float(S) * float(np.mean(np.minimum(lower + upper, 2 * S)) + 1)
    build = 10 * 8 * float(S) * W
    solve = 5 * 16 * nnz + 12 * lu_nnz
    return {"bytes": max(build, solve) + 30 * 8 * float(S), "nnz": nnz, "lu_nnz": lu_nnz, "window": W}


def _evaluate_on_grid(problem: Problem, states: np.ndarray):
    """a (S, 2), B (S, 2, 1), q (S,) at the nodes ``states`` (S, 2); InputError where unsupported."""
    S = states.shape[0]
    a = problem.eval_drift(states)
    B = problem.eval_noise(states)
    q = problem.eval_cost(states)
    for name, arr in (("drift", a), ("noise", B), ("cost", q)):
        bad = ~np.isfinite(arr)
        if bad.any():
            k = int(np.argwhere(bad.reshape(S, -1).any(axis=1))[0, 0])
            node = tuple(float(v) for v in states[k])
            raise InputError("problem", f"{name} is not finite at the grid node {node}; the grid "
                                        "LMDP needs finite a, B, q on the whole grid (narrow the "
                                        "bounds if they reach where the model overflows)")
    if np.any(B[:, 0, 0] != 0):
        k = int(np.flatnonzero(B[:, 0, 0] != 0)[0])
        raise InputError("problem", f"noise enters the first state (B(x)[0] = {B[k, 0, 0]:g} at "
                                    f"{tuple(float(v) for v in states[k])}); the grid LMDP supports noise on the second "
                                    "state only, B(x) = [0, b(x)]^T")
    return a, B, q


def _x1_weights(states, a, h: float, lo: float, d: float, G: int):
    """x1: deterministic step, linear interpolation onto nodes j1 and j1 + 1 (clamped to the grid).

    Returns the weights w1 (S, 2) and the x1 node indices c1 (S, 2).
    """
    f1 = np.clip((states[:, 0] + h * a[:, 0] - lo) / d, 0.0, G - 1.0)
    j1 = np.minimum(np.floor(f1).astype(np.intp), G - 2)
    t1 = f1 - j1
    w1 = np.stack([1.0 - t1, t1], axis=1)              # (S, 2)
    c1 = np.stack([j1, j1 + 1], axis=1)                # (S, 2)
    return w1, c1


def _x1_weights_periodic(states, a, h: float, turn: float, G: int):
    """x1 on a circle of ``turn``: the deterministic step taken modulo the turn and interpolated
    onto nodes j1 and j1 + 1 modulo G (the last node's neighbour is the first). Returns w1 (S, 2)
    and c1 (S, 2), each row's two columns in increasing order (the assembly's CSR needs them
    sorted)."""
    d1 = turn / G
    f1 = np.mod((states[:, 0] + h * a[:, 0]) / d1, G)
    j1 = np.minimum(np.floor(f1).astype(np.intp), G - 1)
    t1 = f1 - j1
    lo_w, hi_w = 1.0 - t1, t1
    wraps = j1 == G - 1  # neighbours G - 1 and 0: swap so the smaller column comes first
    w1 = np.stack([np.where(wraps, hi_w, lo_w), np.where(wraps, lo_w, hi_w)], axis=1)
    c1 = np.stack([np.where(wraps, 0, j1), np.where(wraps, G - 1, j1 + 1)], axis=1)
    return w1, c1


def _x2_weights(states, a, B, h: float, sigma: float, lo: float, d: float, G: int, T: float):
    """x2: Gaussian cell masses on a window of 2K+1 nodes around the (clamped) nearest node.

    Returns the normalised weights w2 (S, 2K+1) and the x2 node indices j2 (S, 2K+1).
    """
    mean2 = states[:, 1] + h * a[:, 1]
    sd = np.sqrt(h) * sigma * np.abs(B[:, 1, 0])
    K = _half_window(T, float(sd.max()), d, G)
    centre = np.clip(np.rint((mean2 - lo) / d), 0, G - 1).astype(np.intp)
    j2 = centre[:, None] + np.arange(-K, K + 1)[None, :]   # (S, 2K+1)
    inside = (j2 >= 0) & (j2 < G)
    node = lo + d * j2
    det = sd == 0
    with np.errstate(divide="ignore", invalid="ignore"):
        sdn = np.where(det, 1.0, sd)[:, None]
        # standardised cell edges, clipped to [-T, T]: the Gaussian truncated symmetrically at
        # +-T sd, integrated over each cell (cells entirely beyond T sd get exactly 0)
        zhi = np.clip((node + 0.5 * d - mean2[:, None]) / sdn, -T, T)
        zlo = np.clip((node - 0.5 * d - mean2[:, None]) / sdn, -T, T)
        w2 = ndtr(zhi) - ndtr(zlo)
    if det.any():  # B2 = 0: deterministic x2 step, linear interpolation
        hat = np.maximum(0.0, 1.0 - np.abs(node - mean2[:, None]) / d)
        w2 = np.where(det[:, None], hat, w2)
    w2 = np.where(inside, w2, 0.0)
    mass = w2.sum(axis=1)
    empty = mass <= 0  # the whole Gaussian is off the grid: all mass to the nearest edge node
    if empty.any():
        w2[empty, K] = 1.0
        mass[empty] = 1.0
    w2 /= mass[:, None]
    return w2, j2


def _assemble(w1, c1, w2, j2, G: int, S: int) -> sp.csr_matrix:
    """The (S, S) CSR passive transition matrix from the x1 and x2 weights and node indices."""
    # Assemble CSR directly: row i has entries (c1[i, a], j2[i, b]) for a in {0,1}, b in window,
    # already sorted by column because c1[:, 0] < c1[:, 1] and j2 increases along the window.
    data = (w1[:, :, None] * w2[:, None, :]).reshape(S, -1)
    cols = (c1[:, :, None] * G + j2[:, None, :]).reshape(S, -1)
    keep = data > 0
    indptr = np.concatenate([[0], np.cumsum(keep.sum(axis=1))]).astype(np.int64)
    P = sp.csr_matrix((data[keep], cols[keep].astype(np.int64), indptr), shape=(S, S))
    P.has_sorted_indices = True
    return P
