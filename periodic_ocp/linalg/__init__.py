"""The linear algebra of the ring's block-cyclic-tridiagonal matrices, below the back ends and the posterior.

* :mod:`periodic_ocp.linalg.blocks`: block LDL^T factorization (with the pivots' inertia) and
  selected inversion of a block-cyclic matrix ``(diag, sub)``, each (N, k, k).
* :mod:`periodic_ocp.linalg.banded`: the same matrix as a banded one for LAPACK's banded Cholesky.
* :mod:`periodic_ocp.linalg.kkt`: the ring's KKT matrix in per-node order, the Lagrangian
  gradient, the dense reduced-Hessian check and the ridge shift that pins the phase direction.
"""
