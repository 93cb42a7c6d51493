"""Tests of periodic_ocp.linalg (block LDL^T, selected inversion, the dense reduced-Hessian check)
against dense numpy linear algebra on small random matrices."""

from __future__ import annotations

import numpy as np
import pytest

from periodic_ocp.errors import InputError
from periodic_ocp.linalg.blocks import BlockLDL, check_blocks, dense_from_blocks, factorize, selected_inverse
from periodic_ocp.linalg.kkt import reduced_hessian_min_eig

SIZES = [(3, 1), (3, 2), (4, 3), (10, 2), (25, 5), (50, 20)]
KKT_SIZES = [(3, 1, 1), (4, 2, 1), (10, 2, 1), (25, 3, 2), (50, 12, 8)]  # (N, n_h, n_c)
RTOL = 1e-10


def random_symmetric_blocks(rng, n, k):
    d = rng.standard_normal((n, k, k))
    return d + d.transpose(0, 2, 1), rng.standard_normal((n, k, k))


def spd_blocks(rng, n, k, open_chain=False):
    """A random SPD block-cyclic matrix, condition number ~ 11, not diagonally dominant:
    random symmetric blocks shifted so the smallest eigenvalue is 10% of the spectrum's spread."""
    d, s = random_symmetric_blocks(rng, n, k)
    if open_chain:
        s[-1] = 0.0
    lam = np.linalg.eigvalsh(dense_from_blocks(d, s))
    d += (-lam[0] + 0.1 * (lam[-1] - lam[0])) * np.eye(k)
    return d, s


def shifted_blocks(rng, n, k, n_negative):
    """Random symmetric block-cyclic matrix with exactly ``n_negative`` negative eigenvalues
    (the shift is put mid-gap between eigenvalue n_negative-1 and n_negative)."""
    d, s = random_symmetric_blocks(rng, n, k)
    lam = np.linalg.eigvalsh(dense_from_blocks(d, s))
    d -= 0.5 * (lam[n_negative - 1] + lam[n_negative]) * np.eye(k)
    return d, s


def kkt_blocks(rng, n, nh, nc, open_chain=False):
    """A symmetric indefinite KKT-like matrix reordered per node: node i holds (x_i, lambda_i),
    diag[i] = [[H_ii, J_i^T], [J_i, 0]], and the couplings have H and J parts,
    sub[i] = [[H_(i+1)i, G_i], [K_i, 0]]: lambda_i touches x_(i+1), lambda_(i+1) touches x_i.
    H (the x-x part) is made SPD, so the inertia is (n nh, n nc, 0)."""
    k = nh + nc
    h, hs = random_symmetric_blocks(rng, n, nh)
    if open_chain:
        hs[-1] = 0.0
    lam = np.linalg.eigvalsh(dense_from_blocks(h, hs))
    h += (-lam[0] + 0.3 * (lam[-1] - lam[0])) * np.eye(nh)
    d = np.zeros((n, k, k))
    s = np.zeros((n, k, k))
    d[:, :nh, :nh] = h
    d[:, nh:, :nh] = rng.standard_normal((n, nc, nh))
    d[:, :nh, nh:] = d[:, nh:, :nh].transpose(0, 2, 1)
    s[:, :nh, :nh] = hs
    s[:, :nh, nh:] = rng.standard_normal((n, nh, nc))
    s[:, nh:, :nh] = rng.standard_normal((n, nc, nh))
    if open_chain:
        s[-1] = 0.0
    assert np.linalg.cond(dense_from_blocks(d, s)) < 1e6  # so 1e-10 relative is a fair target
    return d, s


def dense_blocks_of_inverse(d, s):
    n, k, _ = d.shape
    z = np.linalg.inv(dense_from_blocks(d, s))
    blk = lambda i, j: z[i * k:(i + 1) * k, j * k:(j + 1) * k]
    return (np.array([blk(i, i) for i in range(n)]),
            np.array([blk((i + 1) % n, i) for i in range(n)]), np.abs(z).max())


def assert_selected_inverse_matches(d, s):
    z_diag, z_sub, scale = dense_blocks_of_inverse(d, s)
    s_diag, s_sub = selected_inverse(d, s)
    assert s_diag.shape == s_sub.shape == d.shape
    np.testing.assert_allclose(s_diag, z_diag, rtol=0, atol=RTOL * scale)
    np.testing.assert_allclose(s_sub, z_sub, rtol=0, atol=RTOL * scale)
    np.testing.assert_array_equal(s_diag, s_diag.transpose(0, 2, 1))


# ---------------------------------------------------------------- selected inversion

@pytest.mark.parametrize("n,k", SIZES)
def test_selected_inverse_spd(n, k):
    assert_selected_inverse_matches(*spd_blocks(np.random.default_rng(n * 100 + k), n, k))


@pytest.mark.parametrize("n,nh,nc", KKT_SIZES)
def test_selected_inverse_kkt_indefinite(n, nh, nc):
    assert_selected_inverse_matches(*kkt_blocks(np.random.default_rng(7 + n), n, nh, nc))


@pytest.mark.parametrize("n,k", [(3, 2), (10, 2), (25, 5)])
def test_selected_inverse_open_chain(n, k):
    d, s = spd_blocks(np.random.default_rng(3 + n), n, k, open_chain=True)
    assert not s[-1].any()
    assert_selected_inverse_matches(d, s)


@pytest.mark.parametrize("n,nh,nc", [(4, 2, 1), (25, 3, 2)])
def test_selected_inverse_open_chain_kkt(n, nh, nc):
    assert_selected_inverse_matches(*kkt_blocks(np.random.default_rng(11 + n), n, nh, nc,
                                                open_chain=True))


def test_selected_inverse_indefinite_shifted():
    assert_selected_inverse_matches(*shifted_blocks(np.random.default_rng(5), 12, 3, 4))


def test_selected_inverse_reuses_factor():
    d, s = spd_blocks(np.random.default_rng(1), 10, 3)
    f = factorize(d, s)
    a = selected_inverse(d, s, f)
    b = selected_inverse(d, s, single_thread=False)
    np.testing.assert_allclose(a[0], b[0], rtol=0, atol=1e-14 * np.abs(b[0]).max())
    with pytest.raises(InputError) as exc:
        selected_inverse(*spd_blocks(np.random.default_rng(1), 11, 3), f)
    assert exc.value.field == "factor"


# ---------------------------------------------------------------- factorization, solve

def test_factor_layout_reconstructs_matrix():
    """P A P^T = L D L^T with the documented field layout (elimination order 1..N-1, 0)."""
    n, k = 6, 2
    d, s = kkt_blocks(np.random.default_rng(2), n, 1, 1)
    f = factorize(d, s)
    assert isinstance(f, BlockLDL) and (f.n_nodes, f.block_size) == (n, k)
    assert f.L_sub.shape == (n - 2, k, k) and f.L_border.shape == (n - 1, k, k)
    assert f.lu.shape == f.D.shape == (n, k, k) and f.piv.shape == (n, k)
    order = list(range(1, n)) + [0]
    pos = {node: p for p, node in enumerate(order)}
    L = np.eye(n * k)
    D = np.zeros((n * k, n * k))
    put = lambda m, i, j, b: m.__setitem__((slice(pos[i] * k, pos[i] * k + k),
                                            slice(pos[j] * k, pos[j] * k + k)), b)
    for j in range(1, n - 1):
        put(L, j + 1, j, f.L_sub[j - 1])
    for j in range(1, n):
        put(L, 0, j, f.L_border[j - 1])
    for j in range(n):
        put(D, j, j, f.D[j])
    perm = np.concatenate([np.arange(i * k, i * k + k) for i in order])
    a = dense_from_blocks(d, s)[np.ix_(perm, perm)]
    np.testing.assert_allclose(L @ D @ L.T, a, rtol=0, atol=1e-12 * np.abs(a).max())
    with pytest.raises((AttributeError, TypeError)):
        f.D = None
    with pytest.raises(ValueError):
        f.D[0, 0, 0] = 1.0  # the stored arrays are read-only


@pytest.mark.parametrize("make", ["spd", "kkt", "open"])
def test_solve_vector_and_matrix_rhs(make):
    rng = np.random.default_rng(4)
    n = 9
    d, s = {"spd": lambda: spd_blocks(rng, n, 3), "kkt": lambda: kkt_blocks(rng, n, 2, 1),
            "open": lambda: spd_blocks(rng, n, 3, open_chain=True)}[make]()
    a = dense_from_blocks(d, s)
    f = factorize(d, s)
    b = rng.standard_normal((n, 3))
    y = f.solve(b)
    assert y.shape == b.shape
    np.testing.assert_allclose(y.ravel(), np.linalg.solve(a, b.ravel()), rtol=0, atol=1e-12)
    bm = rng.standard_normal((n, 3, 4))
    before = bm.copy()
    ym = f.solve(bm)
    assert ym.shape == bm.shape
    np.testing.assert_array_equal(bm, before)  # the right-hand side is not overwritten
    np.testing.assert_allclose(ym.reshape(n * 3, 4), np.linalg.solve(a, bm.reshape(n * 3, 4)),
                               rtol=0, atol=1e-12)
    np.testing.assert_allclose(f.solve(bm, single_thread=False), ym, rtol=0, atol=1e-15)


def test_solve_bad_rhs():
    f = factorize(*spd_blocks(np.random.default_rng(0), 4, 2))
    for bad in (np.zeros(8), np.zeros((4, 3)), np.zeros((5, 2, 1)), np.zeros((4, 2, 1, 1))):
        with pytest.raises(InputError) as exc:
            f.solve(bad)
        assert exc.value.field == "rhs"
    with pytest.raises(InputError):
        f.solve(np.full((4, 2), np.nan))


# ---------------------------------------------------------------- inertia, log-determinant

def dense_inertia(a):
    lam = np.linalg.eigvalsh(a)
    tol = 1e-9 * np.abs(lam).max()
    return int((lam > tol).sum()), int((lam < -tol).sum()), int((np.abs(lam) <= tol).sum())


@pytest.mark.parametrize("case", ["spd", "kkt", "kkt_open", "one_negative", "five_negative"])
def test_inertia_and_logdet(case):
    rng = np.random.default_rng(8)
    d, s = {
        "spd": lambda: spd_blocks(rng, 20, 4),
        "kkt": lambda: kkt_blocks(rng, 15, 3, 2),
        "kkt_open": lambda: kkt_blocks(rng, 15, 3, 2, open_chain=True),
        "one_negative": lambda: shifted_blocks(rng, 20, 3, 1),
        "five_negative": lambda: shifted_blocks(rng, 20, 3, 5),
    }[case]()
    a = dense_from_blocks(d, s)
    f = factorize(d, s)
    inertia = f.inertia()
    assert inertia == dense_inertia(a)
    expected_neg = {"spd": 0, "kkt": 30, "kkt_open": 30, "one_negative": 1, "five_negative": 5}
    assert inertia[1] == expected_neg[case] and inertia[2] == 0
    sign, logdet = np.linalg.slogdet(a)
    assert sign == (-1) ** inertia[1]
    assert f.logdet_abs() == pytest.approx(logdet, rel=1e-12, abs=1e-10)


def test_exactly_singular_matrix():
    """A zero row/column at node 0 makes the last pivot exactly singular: the factorization
    still reports inertia and logdet, while solve and selected_inverse refuse."""
    d, s = spd_blocks(np.random.default_rng(6), 8, 3)
    d[0, -1, :] = d[0, :, -1] = 0.0
    s[0][:, -1] = 0.0   # A[1, 0] column of node 0's last coordinate
    s[-1][-1, :] = 0.0  # A[0, N-1] row of node 0's last coordinate
    a = dense_from_blocks(d, s)
    f = factorize(d, s)
    assert f.is_singular
    assert f.inertia() == dense_inertia(a)
    assert f.inertia()[2] == 1
    assert f.logdet_abs() == -np.inf
    with pytest.raises(np.linalg.LinAlgError):
        f.solve(np.ones((8, 3)))
    with pytest.raises(np.linalg.LinAlgError):
        selected_inverse(d, s, f)


def test_singular_intermediate_pivot_raises():
    d, s = spd_blocks(np.random.default_rng(9), 6, 2)
    d[1] = 0.0  # node 1 is eliminated first: its pivot block is zero
    with pytest.raises(np.linalg.LinAlgError, match="node 1"):
        factorize(d, s)


# ---------------------------------------------------------------- input validation

def test_check_blocks_returns_symmetrized_float_copies():
    d, s = spd_blocks(np.random.default_rng(0), 4, 2)
    d_list = d.tolist()
    d[0, 0, 1] += 1e-13  # rounding-level asymmetry is accepted and removed
    cd, cs = check_blocks(d, s)
    assert cd.dtype == cs.dtype == np.float64
    assert cd is not d and cs is not s and not np.shares_memory(cs, s)
    np.testing.assert_array_equal(cd, cd.transpose(0, 2, 1))
    cd2, _ = check_blocks(d_list, s.astype(np.float32))
    assert cd2.dtype == np.float64


def test_dense_from_blocks_layout():
    n, k = 4, 2
    d = np.arange(n * k * k, dtype=float).reshape(n, k, k)
    d = d + d.transpose(0, 2, 1)
    s = 100 + np.arange(n * k * k, dtype=float).reshape(n, k, k)
    a = dense_from_blocks(d, s)
    np.testing.assert_array_equal(a, a.T)
    np.testing.assert_array_equal(a[2:4, 0:2], s[0])     # A[1, 0]
    np.testing.assert_array_equal(a[0:2, 6:8], s[3])     # A[0, N-1]: the corner
    np.testing.assert_array_equal(a[6:8, 6:8], d[3])
    assert not a[0:2, 4:6].any()


@pytest.mark.parametrize("diag,sub,field", [
    (np.zeros((4, 2)), np.zeros((4, 2)), "diag"),            # diag not 3-D
    (np.zeros((4, 2, 2, 1)), np.zeros((4, 2, 2)), "diag"),
    (np.zeros((4, 2, 3)), np.zeros((4, 2, 3)), "diag"),      # non-square blocks
    (np.zeros((4, 0, 0)), np.zeros((4, 0, 0)), "diag"),      # empty blocks
    (np.zeros((2, 2, 2)), np.zeros((2, 2, 2)), "diag"),      # N < 3
    (np.zeros((4, 2, 2)), np.zeros((3, 2, 2)), "sub"),       # shape mismatch
    (np.zeros((4, 2, 2)), np.zeros((4, 2, 3)), "sub"),
    (np.zeros((4, 2, 2)), np.zeros((4, 2)), "sub"),
    (np.zeros((4, 2, 2)), "abc", "sub"),                     # not numeric
    (np.zeros((4, 2, 2), dtype=complex), np.zeros((4, 2, 2)), "diag"),
])
def test_bad_shapes(diag, sub, field):
    for fn in (check_blocks, factorize, selected_inverse, dense_from_blocks):
        with pytest.raises(InputError) as exc:
            fn(diag, sub)
        assert exc.value.field == field


@pytest.mark.parametrize("field", ["diag", "sub"])
@pytest.mark.parametrize("value", [np.nan, np.inf])
def test_non_finite_entries(field, value):
    d, s = spd_blocks(np.random.default_rng(0), 5, 2)
    {"diag": d, "sub": s}[field][3, 1, 1] = value
    for fn in (check_blocks, factorize, selected_inverse):
        with pytest.raises(InputError, match="block 3") as exc:
            fn(d, s)
        assert exc.value.field == field


def test_asymmetric_diagonal_block():
    d, s = spd_blocks(np.random.default_rng(0), 5, 2)
    d[2, 0, 1] += 0.5
    with pytest.raises(InputError, match="block 2") as exc:
        factorize(d, s)
    assert exc.value.field == "diag"


def test_reduced_hessian_check_sees_curvature_on_the_constraint_manifold_only():
    """W = diag(1, -1) per node and zero coupling: constraining the second component leaves the
    positive curvature (a minimum), constraining the first leaves the negative one (a saddle)."""
    from types import SimpleNamespace
    N, n = 5, 2
    diag = np.tile(np.diag([1.0, -1.0]), (N, 1, 1))
    sub = np.zeros((N, n, n))
    for fixed, expected in ((1, 1.0), (0, -1.0)):
        jac = np.zeros((N, 1, n))
        jac[:, 0, fixed] = 1.0
        d = SimpleNamespace(grad=np.zeros((N, n)), constraints=np.zeros((N, 1)), diag=diag, sub=sub,
                            jac_self=jac, jac_next=np.zeros((N, 1, n)))
        assert reduced_hessian_min_eig(d) == pytest.approx(expected)
        assert reduced_hessian_min_eig(d, shift=0.5) == pytest.approx(expected + 0.5)
