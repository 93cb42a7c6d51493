"""Smooth contact by stochastic complementarity (periodic_ocp.dynamics.contact).

The Gaussian-smoothed ramp and its exact derivatives; the rigid limit; a point mass dropped onto
the ground (penetration, resting height, force at a distance), for semi-implicit and explicit
Euler; Coulomb friction (sticking, sliding, cone); a rod dropped flat and tilted (decoupled vs
Gauss-Seidel sweeps, and a heel-toe-like "foot"); finite Hessians everywhere, the kinks included.
The measured numbers are printed (``pytest -s``) as well as asserted.
"""

import math

import casadi as ca
import numpy as np
import pytest
from finite_differences import central_jacobian
from scipy.optimize import brentq
from scipy.stats import norm

from periodic_ocp.dynamics import contact as C
from periodic_ocp.errors import InputError

G0 = 9.81
H = 1 / 80
PHI0 = 1 / math.sqrt(2 * math.pi)
# the values recommended for the walker (velocity units, mass-independent)
S, MU, EPS = 0.3, 1.0, 0.02


def sx_fn(f, n=1):
    x = ca.SX.sym("x", n)
    return ca.Function("f", [x], [f(x)]), x


# ---------------------------------------------------------------------------------------------
# the smoothed ramp g(t) = t Phi(t) + phi(t)

def test_ramp_bounds_and_tails():
    t = np.linspace(-40, 40, 4001)
    g = C.smoothed_ramp(t)
    ramp = np.maximum(0, t)
    rounding = 1e-15 * np.maximum(1, np.abs(t))          # g(t) - t = g(-t) underflows for t >~ 8
    assert np.all(g - ramp >= -rounding)
    assert np.all(g - ramp <= PHI0 + 1e-15)
    assert C.smoothed_ramp(0.0) == pytest.approx(PHI0, rel=1e-15)
    # equals max(0, t) up to phi-size terms: |g - max(0,t)| = g(-|t|) <= phi(t) / t^2
    far = np.abs(t) > 1
    assert np.all(np.abs(g - ramp)[far] <= norm.pdf(t[far]) / t[far] ** 2 + rounding[far])
    assert C.smoothed_ramp(-10.0) == pytest.approx(norm.pdf(10) / 100 * (1 - 3 / 100), rel=2e-3)
    np.testing.assert_allclose(C.smoothed_ramp(t) - C.smoothed_ramp(-t), t, atol=1e-13)
    # the CasADi version (Phi via erf) agrees to ~1e-15 absolute, in the far tail too
    f, _ = sx_fn(C.smoothed_ramp)
    gc = np.array(f.map(t.size)(t[None, :])).ravel()
    np.testing.assert_allclose(gc, g, rtol=1e-13, atol=5e-15)
    assert np.all(gc - ramp >= -5e-15)
    # DM in, DM out; float in, float out
    assert isinstance(C.smoothed_ramp(ca.DM(0.5)), ca.DM)
    assert isinstance(C.smoothed_ramp(0.5), float)


def test_ramp_derivatives_exact_and_against_finite_differences():
    t = ca.SX.sym("t")
    g = C.smoothed_ramp(t)
    d1 = ca.Function("d1", [t], [ca.jacobian(g, t)])
    d2 = ca.Function("d2", [t], [ca.hessian(g, t)[0]])
    d3 = ca.Function("d3", [t], [ca.jacobian(ca.hessian(g, t)[0], t)])
    pts = np.array([-12, -5, -2.5, -1, -0.3, 0, 1e-8, 0.3, 1, 2.5, 5, 12.0])
    for p in pts:
        assert float(d1(p)) == pytest.approx(norm.cdf(p), rel=1e-12, abs=1e-15)   # g' = Phi
        assert float(d2(p)) == pytest.approx(norm.pdf(p), rel=1e-12, abs=1e-15)   # g'' = phi
        assert float(d3(p)) == pytest.approx(-p * norm.pdf(p), rel=1e-10, abs=1e-15)
        e = 1e-5
        fd1 = (C.smoothed_ramp(p + e) - C.smoothed_ramp(p - e)) / (2 * e)
        fd2 = (C.smoothed_ramp(p + e) - 2 * C.smoothed_ramp(p) + C.smoothed_ramp(p - e)) / e ** 2
        assert float(d1(p)) == pytest.approx(fd1, abs=1e-9)
        assert float(d2(p)) == pytest.approx(fd2, abs=2e-5)


def test_normal_impulse_tends_to_rigid_linearly_in_s():
    A = 0.25
    b = np.concatenate([np.linspace(-3, 3, 6001), [0.0]])
    rigid = np.maximum(0, -b / A)
    errors = []
    for s in (1e-1, 1e-2, 1e-3, 1e-4):
        lam = C.normal_impulse(b, A, s)
        err = lam - rigid
        assert np.all(err >= -1e-12)                        # above the rigid solution...
        errors.append(err.max())
        assert err.max() == pytest.approx(PHI0 * s / A, rel=1e-12)   # ...by at most phi(0) s / A, at b = 0
        # and the post-step gap rate b + A lam = s g(b / s) is strictly positive
        np.testing.assert_allclose(b + A * lam, s * C.smoothed_ramp(b / s), atol=1e-12)
    ratios = np.array(errors[:-1]) / np.array(errors[1:])
    np.testing.assert_allclose(ratios, 10.0, rtol=1e-10)    # error proportional to s
    print(f"\nsup |lam_s - lam_rigid| / (s/A) = {errors[0] * A / 1e-1:.6f} (phi(0) = {PHI0:.6f})")


# ---------------------------------------------------------------------------------------------
# a point mass (m = 1) dropped from 1 m

def drop(params, z0=1.0, T=3.0, scheme="semi_implicit", m=1.0):
    """Returns heights, velocities, normal impulses, gap-rate predictions b over T seconds."""
    z, v = z0, 0.0
    zs, vs, lams, bs = [], [], [], []
    for _ in range(int(round(T / H))):
        lam, _ = C.contact_impulses(z, v, 0.0, -G0, 0.0, 1 / m, 1 / m, H, params)
        lam = float(lam)
        if params.integrator == "semi_implicit":
            bs.append(v - H * G0 + z / H)
        else:
            bs.append(v - H * G0 + (z + H * v) / H)
        if scheme == "semi_implicit":
            v = v - H * G0 + lam / m
            z = z + H * v
        else:                                    # explicit Euler, as the ring's edges
            z, v = z + H * v, v - H * G0 + lam / m
        zs.append(z); vs.append(v); lams.append(lam)
    return np.array(zs), np.array(vs), np.array(lams), np.array(bs)


def resting_height(s):
    """z* = h s u with u = g(u - h g0 / s): the fixed point of z+ = h s g(b / s), v = 0."""
    c = H * G0 / s
    u = brentq(lambda u: u - C.smoothed_ramp(u - c), 0.0, 10.0, xtol=1e-15)
    return H * s * u


@pytest.mark.parametrize("s", [0.1, S, 0.5])
def test_point_mass_drop_semi_implicit(s):
    p = C.ContactParams(s=s, mu=MU, eps=EPS)
    zs, vs, lams, bs = drop(p)
    # penetration: exactly none, z+ = h (b + A lam) = h s g(b / s) > 0 at every step
    np.testing.assert_allclose(zs, H * s * C.smoothed_ramp(bs / s), atol=1e-14)
    assert zs.min() >= -1e-14
    # comes to rest within 1 s of landing (at t ~ 0.45 s) at z* = h s u
    z_star = resting_height(s)
    settled = slice(int(1.5 / H), None)
    assert np.abs(vs[settled]).max() < 1e-6
    assert np.abs(zs[settled] - z_star).max() < 1e-8
    assert 0 < z_star < H * s                                # band: (0, h s)
    if s <= H * G0 / 0.4:
        assert z_star <= 0.4 * H * s                         # (0, 0.4 h s] when s <= h g0 / phi(0)
    # at rest the force carries the weight exactly
    assert lams[-1] / H == pytest.approx(G0, rel=1e-6)
    # force at a distance: a point held at z (v = 0, gravity on)
    force = lambda z: float(C.normal_impulse(z / H - H * G0, 1.0, s)) / H / G0  # in units of m g
    assert force(0.1) < 1e-12
    z_1pc = brentq(lambda z: force(z) - 0.01, 0, 1)           # where it reaches 1% of m g
    assert z_1pc < 0.02
    # while falling: no force until the step that lands (z_k < h |v_k| + 2 s h)
    falling = np.flatnonzero(zs > 0.1)
    assert lams[falling[:-1]].max() / H < 1e-9 * G0
    print(f"\ns = {s}: min z = {zs.min():.2e} m, rest z* = {z_star:.3e} m (0.4 h s = {0.4 * H * s:.1e}),"
          f" F(z=0.1)/mg = {force(0.1):.1e}, F = 1% mg at z = {z_1pc * 1e3:.1f} mm")


def test_point_mass_drop_explicit_euler():
    # the ring integrates x+ = x + h a(x): positions with the old velocity. Aiming at the gap two
    # steps ahead (integrator="explicit") lands and rests exactly as the semi-implicit pair does.
    p = C.ContactParams(s=S, mu=MU, eps=EPS, integrator="explicit")
    zs, vs, lams, bs = drop(p, scheme="explicit")
    assert zs[1:].min() >= -1e-14
    settled = slice(int(1.0 / H), None)
    assert np.abs(vs[settled]).max() < 1e-6
    assert np.abs(zs[settled] - resting_height(S)).max() < 1e-8
    # the semi-implicit b under explicit Euler acts one step late: the mass bounces back up
    bad = C.ContactParams(s=S, mu=MU, eps=EPS, integrator="semi_implicit")
    zb, vb, _, _ = drop(bad, scheme="explicit")
    landed = np.flatnonzero(zb < 0.01)[0]
    print(f"\nsemi-implicit contact under explicit Euler: penetration {-zb.min():.3f} m, "
          f"rebound to {zb[landed:].max():.2f} m, |v| at 3 s {abs(vb[-1]):.2f} m/s")
    assert zb.min() < -0.02 and zb[landed:].max() > 0.5


# ---------------------------------------------------------------------------------------------
# friction

def slide(F, params, vx0=0.0, T=1.0, m=1.0):
    """A point mass settled on the ground, then pushed sideways by F for T seconds."""
    z, v = resting_height(params.s), 0.0
    x, vx = 0.0, vx0
    xs, vxs, ln_, lt_ = [], [], [], []
    for _ in range(int(round(T / H))):
        ln, lt = C.contact_impulses(z, v, vx, -G0, F / m, 1 / m, 1 / m, H, params)
        ln, lt = float(ln), float(lt)
        v = v - H * G0 + ln / m
        vx = vx + H * F / m + lt / m
        z, x = z + H * v, x + H * vx
        xs.append(x); vxs.append(vx); ln_.append(ln); lt_.append(lt)
    return np.array(xs), np.array(vxs), np.array(ln_), np.array(lt_)


def test_friction_sticks_below_the_cone():
    p = C.ContactParams(s=S, mu=MU, eps=EPS)
    slip = {f: abs(slide(f * MU * G0, p)[0][-1]) for f in (0.3, 0.5, 0.8)}
    assert slip[0.3] < 1e-6 and slip[0.5] < 1e-4 and slip[0.8] < 5e-3
    # the algebraic projection creeps: it gives up 1 - 1/sqrt(1 + (y/c)^2) of the sticking
    # impulse every step
    q = C.ContactParams(s=S, mu=MU, eps=EPS, friction="sqrt")
    slip_sqrt = abs(slide(0.5 * MU * G0, q)[0][-1])
    assert slip_sqrt > 100 * slip[0.5]
    print(f"\nslip over 1 s (gaussian, eps={EPS}): " + ", ".join(f"{f} mu m g: {d:.1e} m" for f, d in slip.items())
          + f"; sqrt model at 0.5 mu m g: {slip_sqrt:.1e} m")


def test_friction_slides_above_the_cone():
    p = C.ContactParams(s=S, mu=MU, eps=EPS)
    # sliding at 3 m/s, no push: decelerates at mu g until it stops
    _, vxs, ln, lt = slide(0.0, p, vx0=3.0)
    decel = -(vxs[20] - vxs[5]) / (15 * H)
    assert decel == pytest.approx(MU * G0, rel=1e-3)
    assert abs(vxs[-1]) < 1e-6                                  # stopped after 3 / (mu g) = 0.31 s
    # pushed at 1.5 mu m g from rest: accelerates at F/m - mu g
    _, vxs, ln, lt = slide(1.5 * MU * G0, p)
    acc = (vxs[60] - vxs[20]) / (40 * H)
    assert acc == pytest.approx(0.5 * MU * G0, rel=1e-3)
    np.testing.assert_allclose(np.abs(lt[5:]), MU * ln[5:], rtol=1e-6)   # on the cone's edge


@pytest.mark.parametrize("model", ["gaussian", "sqrt"])
def test_friction_cone_and_zero_normal_impulse(model):
    rng = np.random.default_rng(0)
    bt = rng.normal(0, 3, 20000) * rng.choice([1e-4, 1e-2, 1, 100], 20000)
    At = rng.uniform(0.05, 20, 20000)
    lam_n = rng.exponential(1, 20000) * rng.choice([0, 1e-8, 1e-3, 1, 10], 20000)
    mu = rng.uniform(0, 2, 20000)
    lt = C.friction_impulse(bt, At, lam_n, mu, EPS, model)
    assert np.all(np.abs(lt) <= mu * lam_n * (1 + 1e-12) + 1e-12 * np.abs(bt / At))
    assert np.all(lt * bt <= 1e-12 * np.abs(bt / At) ** 2)      # opposes the motion
    zero = C.friction_impulse(bt, At, 0.0, mu, EPS, model)
    assert np.all(zero == 0.0)
    assert float(C.friction_impulse(ca.DM(2.0), 1.0, 0.0, 1.0, EPS, model)) == 0.0
    # sticking inside the cone, sliding at its edge outside
    assert float(C.friction_impulse(0.01, 1.0, 1.0, 1.0, 1e-4, model)) == pytest.approx(-0.01, rel=1e-3)
    assert float(C.friction_impulse(50.0, 1.0, 1.0, 0.5, 1e-4, model)) == pytest.approx(-0.5, rel=1e-3)


# ---------------------------------------------------------------------------------------------
# a rod (mass 1, length 1, inertia 1/12) with contacts at its ends

def rod(params, theta0, y0=1.0, T=3.0, m=1.0, inertia=1 / 12, r=0.5, omega0=0.0):
    """Semi-implicit Euler with contacts at the ends (x +- r cos th, y +- r sin th)."""
    q = np.array([0.0, y0, theta0])
    v = np.array([0.0, 0.0, omega0])
    M = np.diag([m, m, inertia])
    Minv = np.linalg.inv(M)
    sg = np.array([1.0, -1.0])
    zs, vns = [], []
    for _ in range(int(round(T / H))):
        th, w = q[2], v[2]
        z = q[1] + sg * r * np.sin(th)
        Jn = np.column_stack([np.zeros(2), np.ones(2), sg * r * np.cos(th)])
        Jt = np.column_stack([np.ones(2), np.zeros(2), -sg * r * np.sin(th)])
        a_free = Minv @ np.array([0.0, -m * G0, 0.0])
        an = Jn @ a_free - sg * r * np.sin(th) * w ** 2        # + Jdot qdot
        at = Jt @ a_free - sg * r * np.cos(th) * w ** 2
        D = C.delassus_matrix(Jn, Jt, M)
        ln, lt = C.contact_impulses(z, Jn @ v, Jt @ v, an, at, np.diag(D)[:2], np.diag(D)[2:], H,
                                    params, delassus=D)
        v = v + H * a_free + Minv @ (Jn.T @ ln + Jt.T @ lt)
        q = q + H * v
        zs.append(q[1] + sg * r * np.sin(q[2]))
        vns.append(Jn @ v)
    zs = np.array(zs)
    first = np.flatnonzero(zs.min(axis=1) < 2 * H * 0.5)[0]    # the first landing step
    rebound = zs[first + 2:].min(axis=1).max()               # lift-off: the lower end's highest
    return dict(penetration=max(0.0, -zs.min()), rebound=rebound, z_end=zs[-1], v_end=np.abs(v).max(),
                theta_end=q[2])


ROD_CASES = {"flat": dict(theta0=0.0), "tilted": dict(theta0=0.4), "tilted, spinning": dict(theta0=0.3, omega0=2.0)}


def test_rod_comes_to_rest_on_both_ends():
    report = []
    for name, kw in ROD_CASES.items():
        dec = rod(C.ContactParams(s=S, mu=MU, eps=EPS), **kw)
        gs = rod(C.ContactParams(s=S, mu=MU, eps=EPS, decoupled=False, sweeps=10), **kw)
        for label, r in (("decoupled", dec), ("10 sweeps", gs)):
            assert r["v_end"] < 1e-3, (name, label)
            assert abs(r["theta_end"]) < 1e-3, (name, label)
            assert np.all(np.abs(r["z_end"]) < 2e-3), (name, label)       # both ends touching
            report.append(f"{name:17s} {label:10s} penetration {r['penetration'] * 1e3:6.2f} mm, "
                          f"lift-off {r['rebound'] * 1e3:6.2f} mm, rest z {r['z_end'].mean() * 1e3:+.2f} mm")
        # Jacobi undershoots (D_12 = -2 against D_ii = 4: half the impulse needed when both ends
        # land): penetration up to ~ h |v_impact| / 2, a rebound, and the rod rests ~1 mm deep
        assert dec["penetration"] < 0.05
        assert gs["penetration"] < 1e-3
        assert np.all(gs["z_end"] > 0) and np.all(dec["z_end"] < 0)
        if name == "flat":
            assert dec["rebound"] > 10 * gs["rebound"]
    print("\n" + "\n".join(report))


def test_foot_heel_and_toe():
    # heel and toe 0.2 apart under a body of inertia 1: D = [[1.01, 0.99], [0.99, 1.01]]; the
    # decoupled impulses add up (overshoot): the foot hops a little and rests higher than exact.
    kw = dict(theta0=0.0, y0=0.2, T=2.0, inertia=1.0, r=0.1)
    dec = rod(C.ContactParams(s=S, mu=MU, eps=EPS), **kw)
    exact = rod(C.ContactParams(s=S, mu=MU, eps=EPS, decoupled=False, sweeps=200), **kw)
    few = rod(C.ContactParams(s=S, mu=MU, eps=EPS, decoupled=False, sweeps=4), **kw)
    assert dec["v_end"] < 1e-6 and dec["penetration"] == 0.0
    assert np.all(dec["z_end"] > exact["z_end"])
    print(f"\nfoot: rest z decoupled {dec['z_end'].mean() * 1e3:.2f} mm, 200 sweeps "
          f"{exact['z_end'].mean() * 1e3:.2f} mm; max lower-end height after landing {dec['rebound'] * 1e3:.2f} vs "
          f"{exact['rebound'] * 1e3:.2f} mm; 4 sweeps: |v| at 2 s {few['v_end']:.3f}, tilt {few['theta_end']:.4f}")


# ---------------------------------------------------------------------------------------------
# CasADi and NumPy agree; exact Hessians are finite everywhere

def contact_sx(params, K, D=None):
    zv = ca.SX.sym("zv", 3 * K)                              # (z, vn, vt) per contact
    z, vn, vt = zv[0:K], zv[K:2 * K], zv[2 * K:3 * K]
    A_n, A_t = (np.diag(D)[:K], np.diag(D)[K:]) if D is not None else (0.5, 0.8)
    ln, lt = C.contact_impulses(z, vn, vt, -G0, 0.3, A_n, A_t, H, params, delassus=D)
    out = ca.vertcat(ln, lt)
    hess = [ca.hessian(out[i], zv)[0] for i in range(2 * K)]
    return ca.Function("c", [zv], [out, ca.vertcat(*[ca.vec(hh) for hh in hess])]), A_n, A_t


def test_casadi_matches_numpy():
    D = np.array([[4.0, -2.0, 0.3, -0.1], [-2.0, 4.0, 0.2, 0.1], [0.3, 0.2, 1.5, 0.4], [-0.1, 0.1, 0.4, 1.5]])
    rng = np.random.default_rng(1)
    for params, DD in ((C.ContactParams(s=S, mu=MU, eps=EPS), None),
                       (C.ContactParams(s=S, mu=MU, eps=EPS, friction="sqrt"), None),
                       (C.ContactParams(s=S, mu=MU, eps=EPS, decoupled=False, sweeps=3), D),
                       (C.ContactParams(s=S, mu=MU, eps=EPS, decoupled=False, sweeps=3,
                                        coupled_solver="newton"), D),
                       (C.ContactParams(s=S, mu=MU, eps=EPS, integrator="explicit"), None)):
        f, A_n, A_t = contact_sx(params, 2, DD)
        for _ in range(5):
            x = rng.normal(0, 1, 6) * [0.01, 0.01, 1, 1, 1, 1]
            ln, lt = C.contact_impulses(x[:2], x[2:4], x[4:], -G0, 0.3, A_n, A_t, H, params, delassus=DD)
            np.testing.assert_allclose(np.array(f(x)[0]).ravel(), np.concatenate([ln, lt]), rtol=1e-12, atol=1e-14)


@pytest.mark.parametrize("model", ["gaussian", "sqrt"])
@pytest.mark.parametrize("decoupled,solver", [(True, "gauss_seidel"), (False, "gauss_seidel"), (False, "newton")])
def test_hessians_finite_everywhere(model, decoupled, solver):
    D = np.array([[4.0, -2.0, 0.0, 0.0], [-2.0, 4.0, 0.0, 0.0], [0.0, 0.0, 1.0, 1.0], [0.0, 0.0, 1.0, 1.0]]) \
        if not decoupled else None
    params = C.ContactParams(s=S, mu=MU, eps=EPS, decoupled=decoupled, friction=model, coupled_solver=solver)
    K = 2 if not decoupled else 1
    f, *_ = contact_sx(params, K, D)
    grid = [(z, vn, vt) for z in (-0.05, 0.0, 1e-4, 0.1, 10.0) for vn in (-3.0, 0.0, 2.0)
            for vt in (-1.0, 0.0, 1e-3, 1.0)]
    X = np.array([np.repeat(g, K) for g in grid]).T
    lam, hess = (np.array(o) for o in f.map(X.shape[1])(X))
    assert np.all(np.isfinite(lam)) and np.all(np.isfinite(hess))
    assert np.any(lam[:K] == 0.0)                 # z = 10: lam_n underflows to exactly 0, still fine
    # friction alone, at lam_n = 0 exactly, in (bt, lam_n)
    x = ca.SX.sym("x", 2)
    ft = C.friction_impulse(x[0], 0.7, x[1], MU, EPS, model)
    fh = ca.Function("fh", [x], [ca.hessian(ft, x)[0]])
    for bt in (-1.0, 0.0, 1e-6, 1.0):
        assert np.all(np.isfinite(np.array(fh([bt, 0.0]))))


def test_params_are_validated():
    with pytest.raises(InputError, match="s"):
        C.ContactParams(s=0.0, mu=1.0, eps=0.01)
    with pytest.raises(InputError, match="mu"):
        C.ContactParams(s=0.3, mu=-1.0, eps=0.01)
    with pytest.raises(InputError, match="eps"):
        C.ContactParams(s=0.3, mu=1.0, eps=float("nan"))
    with pytest.raises(InputError, match="integrator"):
        C.ContactParams(s=0.3, mu=1.0, eps=0.01, integrator="rk4")
    with pytest.raises(InputError, match="delassus"):
        C.contact_impulses(0.0, 0.0, 0.0, -G0, 0.0, 1.0, 1.0, H,
                           C.ContactParams(s=0.3, mu=1.0, eps=0.01, decoupled=False))
    # a symbolic s (continuation) is accepted
    s = ca.SX.sym("s")
    ln, _ = C.contact_impulses(0.0, 0.0, 0.0, -G0, 0.0, 1.0, 1.0, H, C.ContactParams(s=s, mu=1.0, eps=0.01))
    assert float(ca.Function("f", [s], [ln])(S)) == pytest.approx(float(C.normal_impulse(-H * G0, 1.0, S)))


def test_newton_coupled_solver_matches_many_gauss_seidel_sweeps_in_few_iterations():
    """Newton on the smoothed normal fixed point: 4 iterations reach what 200 Gauss-Seidel
    sweeps reach for the heel-and-toe foot, and the rod lands as with 10 sweeps."""
    kw = dict(theta0=0.0, y0=0.2, T=2.0, inertia=1.0, r=0.1)
    exact = rod(C.ContactParams(s=S, mu=MU, eps=EPS, decoupled=False, sweeps=200), **kw)
    newton = rod(C.ContactParams(s=S, mu=MU, eps=EPS, decoupled=False, sweeps=4, coupled_solver="newton"), **kw)
    assert newton["v_end"] < 1e-6 and newton["penetration"] < 1e-4
    assert np.allclose(newton["z_end"], exact["z_end"], atol=2e-4)
    flat = rod(C.ContactParams(s=S, mu=MU, eps=EPS, decoupled=False, sweeps=4, coupled_solver="newton"),
               theta0=0.0, y0=1.0, T=2.0)
    assert flat["penetration"] < 1e-3 and np.all(flat["z_end"] > 0)


def test_coupled_friction_stops_a_sliding_rigid_foot():
    """Heel and toe of one rigid foot (a 1 kg slab, contacts 0.2 apart) resting on the ground and
    sliding at 0.05 m/s: stopping it takes an impulse of 0.05, inside the cone (mu m g h = 0.12),
    so rigid friction stops the foot in one step. Jacobi friction (each contact sized to stop the
    foot alone) overshoots to about -0.05 m/s; the coupled Newton friction lands on r / (2 + r) of
    the velocity (r the friction compliance; exactly 0 is ill-posed, only the sum of the two
    impulses being determined)."""
    m, I, r, h, g0 = 1.0, 0.1, 0.1, 1 / 80, 9.81
    M = np.diag([m, m, I])
    sg = np.array([-1.0, 1.0])
    Jn = np.stack([np.zeros(2), np.ones(2), sg * r], 1)
    Jt = np.stack([np.ones(2), np.zeros(2), np.zeros(2)], 1)
    v = np.array([0.05, 0.0, 0.0])
    a_free = np.array([0.0, -g0, 0.0])
    D = C.delassus_matrix(Jn, Jt, M)
    out = {}
    for coupled in (False, True):
        p = C.ContactParams(s=0.3, mu=1.0, eps=0.02, decoupled=False, sweeps=6, coupled_solver="newton",
                          integrator="explicit", friction_coupling=coupled)
        ln, lt = C.contact_impulses(np.zeros(2), Jn @ v, Jt @ v, Jn @ a_free, Jt @ a_free,
                                  np.diag(D)[:2], np.diag(D)[2:], h, p, delassus=D)
        v_next = v + h * a_free + np.linalg.solve(M, Jn.T @ ln + Jt.T @ lt)
        out[coupled] = v_next[0]
    r = 0.05
    assert out[True] == pytest.approx(0.05 * r / (2 + r), rel=1e-3)
    assert out[False] < -0.04


def _slab_on_three_points(dz):
    """A planar slab (1 kg, inertia 0.1; x, z, pitch) on three collinear contact points at
    x = -0.2, 0, 0.2, 1 mm into the ground and sliding at 0.5 m/s: a statically indeterminate
    support (the normal block of D has rank 2), like two flat feet under straight legs. dz (3,)
    perturbs the gaps."""
    M = np.diag([1.0, 1.0, 0.1])
    xs = np.array([-0.2, 0.0, 0.2])
    Jn = np.stack([np.zeros(3), np.ones(3), xs], 1)
    Jt = np.stack([np.ones(3), np.zeros(3), np.zeros(3)], 1)
    v = np.array([0.5, 0.0, 0.0])
    a_free = np.array([0.0, -G0, 0.0])
    D = C.delassus_matrix(Jn, Jt, M)
    return dict(z=-1e-3 + dz, vn=Jn @ v, vt=Jt @ v, an=Jn @ a_free, at=Jt @ a_free, D=D)


def _reference_normal_impulses(c, r):
    """The smoothed normal fixed point lam_i = (s / A_i) g(-(b_i + sum_{j != i} W_ij lam_j) / s),
    A_i = W_ii + r, solved by scipy (explicit-Euler gap, friction's share left out: the slab's
    tangential rows do not couple into the normal ones)."""
    from scipy.optimize import fsolve
    W = c["D"][:3, :3]
    b = c["vn"] + H * c["an"] + (c["z"] + H * c["vn"]) / H
    A = np.diag(W) + r
    off = W - np.diag(np.diag(W))

    def g(t):
        return t * norm.cdf(t) + norm.pdf(t)

    def resid(lam):
        return lam - (S / A) * g(-(b + off @ lam) / S)
    lam = fsolve(resid, np.full(3, 1 / 3 * G0 * H), xtol=1e-13)
    assert np.abs(resid(lam)).max() < 1e-12
    return lam


def test_normal_compliance_solve_is_the_fixed_point_and_smooth():
    """Three collinear points under one slab (a statically indeterminate support) with the normal
    compliance R = 0.05 / kg (r = 0.05 of the 1 kg slab's inverse mass): 4 Newton iterations land on scipy's root of the compliant fixed point
    (1e-10) for a dozen perturbations of the gaps, and CasADi's derivative of the impulses matches
    central differences. (The walker's two flat feet side by side, where rigid contact jumps, are
    in tests/test_legged.py.)"""
    rng = np.random.default_rng(4)
    p = C.ContactParams(s=S, mu=MU, eps=EPS, decoupled=False, sweeps=4, coupled_solver="newton",
                        integrator="explicit", friction_coupling=True, normal_compliance=0.05)
    for k in range(12):
        c = _slab_on_three_points(1e-4 * rng.standard_normal(3) if k else np.zeros(3))
        D = c["D"]
        ln, _ = C.contact_impulses(c["z"], c["vn"], c["vt"], c["an"], c["at"], np.diag(D)[:3],
                                   np.diag(D)[3:], H, p, delassus=D)
        assert np.allclose(ln, _reference_normal_impulses(c, 0.05), rtol=0, atol=1e-10)
    # derivative of the impulses in the gaps against central differences
    z = ca.SX.sym("z", 3)
    c = _slab_on_three_points(np.zeros(3))
    D = c["D"]
    p = C.ContactParams(s=S, mu=MU, eps=EPS, decoupled=False, sweeps=4, coupled_solver="newton",
                        integrator="explicit", friction_coupling=True, normal_compliance=0.05)
    ln, lt = C.contact_impulses(z, ca.DM(c["vn"]), ca.DM(c["vt"]), ca.DM(c["an"]), ca.DM(c["at"]),
                                ca.DM(np.diag(D)[:3]), ca.DM(np.diag(D)[3:]), H, p, delassus=ca.DM(D))
    f = ca.Function("f", [z], [ca.vertcat(ln, lt)])
    jac = np.array(ca.Function("j", [z], [ca.jacobian(ca.vertcat(ln, lt), z)])(c["z"]))
    fd = central_jacobian(lambda zz: np.array(f(zz)), np.asarray(c["z"], dtype=float), 1e-7)
    assert np.allclose(jac, fd, rtol=1e-5, atol=1e-6 * np.abs(jac).max())


def test_normal_compliance_is_validated_and_zero_is_rigid():
    with pytest.raises(InputError, match="normal_compliance"):
        C.ContactParams(s=S, mu=MU, eps=EPS, normal_compliance=-0.1)
    c = _slab_on_three_points(np.zeros(3))
    D = c["D"]
    args = (c["z"], c["vn"], c["vt"], c["an"], c["at"], np.diag(D)[:3], np.diag(D)[3:], H)
    rigid = C.contact_impulses(*args, C.ContactParams(s=S, mu=MU, eps=EPS))
    zero = C.contact_impulses(*args, C.ContactParams(s=S, mu=MU, eps=EPS, normal_compliance=0.0))
    soft = C.contact_impulses(*args, C.ContactParams(s=S, mu=MU, eps=EPS, normal_compliance=0.5))
    assert np.array_equal(rigid[0], zero[0]) and np.array_equal(rigid[1], zero[1])
    # decoupled, each point is one contact with inverse mass W_ii + R
    assert np.allclose(soft[0], C.normal_impulse(c["vn"] + H * c["an"] + c["z"] / H, np.diag(D)[:3] + 0.5, S))
