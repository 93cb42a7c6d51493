"""Checks that a loaded library computes the Function it stands for.

A library found through a provenance record (:func:`periodic_ocp.compiled.codegen.load_recorded`)
is used only after it passes one of these at a seeded random input: cheap tests that need no
symbolic build of the costly Function itself (the ring's edge Hessians, the discrete model's
derivatives). :func:`open_library` comes first: a library that cannot even be opened as its
Function is moved aside like one that fails a check.
"""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import casadi as ca
import numpy as np

from .integrity import reject


def open_library(name: str, lib: Path) -> Optional[ca.Function]:
    """The library ``lib`` opened as Function ``name`` (``casadi.external``), or None when it
    cannot be: not a shared library (bytes whose recorded digest was rewritten to match), or one
    without that Function's symbols (two libraries swapped, digests and all). It is then moved
    aside (:func:`~periodic_ocp.compiled.integrity.reject`), to be compiled anew."""
    try:
        return ca.external(name, str(lib))
    except RuntimeError as exc:
        reason = next((line.strip() for line in str(exc).splitlines() if line.strip()), "")
        reject(lib, f"cannot be opened as {name} ({reason[:200]})")
        return None


def agrees(f: ca.Function, g: ca.Function, seed: int = 0, outputs: Optional[tuple] = None) -> bool:
    """Whether ``g`` (a loaded library) computes ``f`` at one seeded random input in (0.05, 0.5)
    per entry (positive: steps and noise floors are inputs too): every output equal to 1e-8
    relative, non-finite entries in the same places.

    ``outputs``: check only that ``f``'s outputs are ``g``'s outputs of these indices (``f``
    computing part of ``g``, from ``g``'s leading inputs; ``g``'s further inputs get random
    values too): :func:`periodic_ocp.compiled.codegen.load_recorded` checks a library of
    derivatives against the symbolic Function of its first-order outputs, which is cheap to build."""
    if outputs is None:
        if (f.n_in(), f.n_out()) != (g.n_in(), g.n_out()):
            return False
        outputs = tuple(range(f.n_out()))
    elif f.n_in() > g.n_in() or len(outputs) != f.n_out() or max(outputs) >= g.n_out():
        return False
    rng = np.random.default_rng(seed)
    args = []
    for i in range(g.n_in()):
        if i < f.n_in() and f.sparsity_in(i).shape != g.sparsity_in(i).shape:
            return False
        args.append(rng.uniform(0.05, 0.5, g.sparsity_in(i).shape))
    a, b = f(*args[:f.n_in()]), g(*args)
    a, b = (a,) if f.n_out() == 1 else a, (b,) if g.n_out() == 1 else b
    return all(same(np.asarray(ca.DM(u)), np.asarray(ca.DM(b[k]))) for u, k in zip(a, outputs))


def same(want: np.ndarray, got: np.ndarray) -> bool:
    """The comparison of :func:`agrees` and :func:`product_agrees`: equal shapes, non-finite
    entries in the same places, the rest equal to 1e-8 relative (of ``want``'s largest entry).
    Arrays of any shape."""
    if want.shape != got.shape or not np.array_equal(np.isfinite(want), np.isfinite(got)):
        return False
    ok = np.isfinite(want)
    scale = np.abs(want[ok]).max() if ok.any() else 0.0
    return bool(np.allclose(want[ok], got[ok], rtol=1e-8, atol=1e-8 * scale))


def product_agrees(f: ca.Function, g: ca.Function, output: int, seed: int = 1) -> bool:
    """Whether output ``output`` of ``g`` (a loaded library; a square matrix) times a random
    vector ``v`` is ``f(*g's inputs, v)``, at one seeded random input as :func:`agrees` (to the
    same 1e-8): a library's Hessian against the symbolic Hessian-vector product, which is
    cheap to build where the Hessian is not."""
    if f.n_in() != g.n_in() + 1 or output >= g.n_out() or f.n_out() != 1:
        return False
    rng = np.random.default_rng(seed)
    args = [rng.uniform(0.05, 0.5, g.sparsity_in(i).shape) for i in range(g.n_in())]
    if any(f.sparsity_in(i).shape != a.shape for i, a in enumerate(args)):
        return False
    H = np.asarray(ca.DM(g(*args)[output] if g.n_out() > 1 else g(*args)))
    v = rng.normal(size=f.sparsity_in(g.n_in()).shape)
    if H.ndim != 2 or H.shape[1] != v.shape[0]:
        return False
    return same(np.asarray(ca.DM(f(*args, v))).reshape(-1), (H @ v).reshape(-1))


def curvature_agrees(deriv: ca.Function, curv: ca.Function, n: int, m: int, theta: np.ndarray,
                     delta: float = 1e-6) -> bool:
    """Whether ``curv`` computes the second derivatives of ``lam^T f`` that central differences
    of ``deriv``'s ``Fx`` and ``Fu`` give along one random direction (to 1e-5 relative): the
    check of a discrete model's curvature library (:class:`periodic_ocp.ring.euler_model.DiscreteModel`)
    against its checked derivatives library. Both take theta (k,) last (the compiled, parametric
    Functions); states have n entries, controls m."""
    if (deriv.n_in(), curv.n_in(), curv.n_out()) != (3, 4, 3) or curv.size1_in(2) != n:
        return False
    rng = np.random.default_rng(0)
    x, u, lam = rng.uniform(0.05, 0.5, n), rng.uniform(0.05, 0.5, m), rng.uniform(0.05, 0.5, n)
    dx = rng.normal(size=n)
    plus, minus = deriv(x + delta * dx, u, theta), deriv(x - delta * dx, u, theta)
    xx, _, xu = (np.asarray(o) for o in curv(x, u, lam, theta))
    # d/de of lam^T Fx and lam^T Fu at x + e dx: fxx dx and fxu^T dx
    want = [(lam @ np.asarray(plus[k]) - lam @ np.asarray(minus[k])) / (2 * delta) for k in (2, 3)]
    for w, g in zip(want, (xx @ dx, xu.T @ dx)):
        scale = max(np.abs(w).max(), np.abs(g).max(), 1e-12)
        if not (np.all(np.isfinite(g)) and np.abs(w - g).max() <= 1e-5 * scale):
            return False
    return True
