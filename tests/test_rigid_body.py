"""RigidBodyDynamics (CasADi SX) against pinocchio's numeric algorithms.

Tolerance rule: for every model and algorithm, over a batch of random states,
``max |ours - pinocchio| <= 1e-9 * max(1, max |pinocchio|)`` (absolute 1e-9 where values are O(1),
relative to the batch's largest magnitude where they are large, e.g. accelerations of light feet).
"""

import casadi as ca
import numpy as np
import pytest
from finite_differences import central_jacobian

pin = pytest.importorskip("pinocchio")

from periodic_ocp.dynamics import RigidBodyDynamics  # noqa: E402
from periodic_ocp.problems.walker.model import build_model  # noqa: E402

N_STATES = 1000
TOL = 1e-9
SCALES = {}  # largest |reference| per check, for reporting


# ----------------------------------------------------------------------------- models


def _rod(mass, length, axis):
    """Slender rod along +axis from the joint origin: centre at length/2, m L^2 / 12 transverse."""
    lever = 0.5 * length * np.asarray(axis, float)
    Ic = mass * length ** 2 / 12.0 * (np.eye(3) - np.outer(axis, axis))
    return pin.Inertia(mass, lever, Ic)


def walker_model():
    """Planar 7-link walker-like model: x, z, trunk pitch; two legs (hip, knee, ankle; all about y)."""
    model = pin.Model()
    I = pin.SE3.Identity()
    jx = model.addJoint(0, pin.JointModelPX(), I, "base_x")
    jz = model.addJoint(jx, pin.JointModelPZ(), I, "base_z")
    jt = model.addJoint(jz, pin.JointModelRY(), I, "trunk_pitch")
    model.appendBodyToJoint(jt, _rod(4.0, 2.0, [0, 0, 1]), I)
    model.addFrame(pin.Frame("trunk_tip", jt, pin.SE3(np.eye(3), np.array([0, 0, 2.0])), pin.FrameType.OP_FRAME))
    for side in ("left", "right"):
        hip = model.addJoint(jt, pin.JointModelRY(), I, f"{side}_hip")
        model.appendBodyToJoint(hip, _rod(1.0, 2.0, [0, 0, -1]), I)
        knee = model.addJoint(hip, pin.JointModelRY(), pin.SE3(np.eye(3), np.array([0, 0, -2.0])), f"{side}_knee")
        model.appendBodyToJoint(knee, _rod(0.4, 2.0, [0, 0, -1]), I)
        ankle = model.addJoint(knee, pin.JointModelRY(), pin.SE3(np.eye(3), np.array([0, 0, -2.0])), f"{side}_ankle")
        # Foot: length 1 pointing forward (+x), heel 0.2 behind the ankle, toe 0.8 ahead.
        Yf = pin.Inertia(0.1, np.array([0.3, 0, 0]), 0.1 / 12 * np.diag([0.0, 1.0, 1.0]))
        model.appendBodyToJoint(ankle, Yf, I)
        for name, x in (("heel", -0.2), ("toe", 0.8)):
            model.addFrame(pin.Frame(f"{side}_{name}", ankle, pin.SE3(np.eye(3), np.array([x, 0, 0.0])),
                                     pin.FrameType.OP_FRAME))
    return model


def _random_rotation(rng):
    return pin.exp3(rng.normal(size=3))


def _random_inertia(rng):
    A = rng.normal(size=(3, 3))
    return pin.Inertia(float(rng.uniform(0.5, 2.0)), rng.normal(size=3), A @ A.T + 0.1 * np.eye(3))


def _random_placement(rng):
    return pin.SE3(_random_rotation(rng), rng.normal(size=3))


def unaligned_model():
    """Unaligned revolute/prismatic joints and principal-axis joints, random placements and inertias,
    a fixed-offset chain of bodies and a branch."""
    rng = np.random.default_rng(1234)
    model = pin.Model()
    ax1 = np.array([1.0, 2.0, 3.0]) / np.sqrt(14.0)
    ax2 = rng.normal(size=3)
    ax2 /= np.linalg.norm(ax2)
    j1 = model.addJoint(0, pin.JointModelRevoluteUnaligned(ax1), _random_placement(rng), "rev_unaligned")
    j2 = model.addJoint(j1, pin.JointModelPrismaticUnaligned(ax2), _random_placement(rng), "pri_unaligned")
    j3 = model.addJoint(j2, pin.JointModelRZ(), _random_placement(rng), "rz")
    j4 = model.addJoint(j3, pin.JointModelPY(), _random_placement(rng), "py")
    j5 = model.addJoint(j1, pin.JointModelRX(), _random_placement(rng), "rx_branch")
    for j in (j1, j2, j3, j4, j5):
        # A fixed-offset chain of bodies on every joint (appendBodyToJoint merges them).
        for _ in range(2 if j != j3 else 4):
            model.appendBodyToJoint(j, _random_inertia(rng), _random_placement(rng))
        model.addFrame(pin.Frame(f"frame_{j}", j, _random_placement(rng), pin.FrameType.OP_FRAME))
    return model


def freeflyer_model():
    """Free-flyer base + 2 revolute joints."""
    rng = np.random.default_rng(99)
    model = pin.Model()
    jb = model.addJoint(0, pin.JointModelFreeFlyer(), _random_placement(rng), "base")
    model.appendBodyToJoint(jb, _random_inertia(rng), pin.SE3.Identity())
    j1 = model.addJoint(jb, pin.JointModelRevoluteUnaligned(np.array([0.6, 0.0, 0.8])), _random_placement(rng), "r1")
    model.appendBodyToJoint(j1, _random_inertia(rng), pin.SE3.Identity())
    j2 = model.addJoint(j1, pin.JointModelRY(), _random_placement(rng), "r2")
    model.appendBodyToJoint(j2, _random_inertia(rng), pin.SE3.Identity())
    for j in (jb, j1, j2):
        model.addFrame(pin.Frame(f"frame_{j}", j, _random_placement(rng), pin.FrameType.OP_FRAME))
    return model


def mixed_model():
    """Planar, unbounded revolute, helical, translation and spherical joints."""
    rng = np.random.default_rng(7)
    model = pin.Model()
    parent = 0
    joints = [pin.JointModelPlanar(), pin.JointModelRUBY(), pin.JointModelHZ(0.3),
              pin.JointModelHelicalUnaligned(np.array([0.0, 0.6, 0.8]), -0.2), pin.JointModelTranslation(),
              pin.JointModelSpherical(), pin.JointModelRUBX()]
    for k, jm in enumerate(joints):
        parent = model.addJoint(parent, jm, _random_placement(rng), f"j{k}")
        model.appendBodyToJoint(parent, _random_inertia(rng), pin.SE3.Identity())
        model.addFrame(pin.Frame(f"frame_{parent}", parent, _random_placement(rng), pin.FrameType.OP_FRAME))
    return model


def double_pendulum():
    erd = pytest.importorskip("example_robot_data")
    return erd.load("double_pendulum").model


def random_configurations(model, rng, n):
    """q uniform in [-pi, pi] (revolute), [-2, 2] (prismatic); unit quaternions / cos-sin pairs."""
    Q = np.empty((n, model.nq))
    for jm in model.joints[1:]:
        k, iq, nq = jm.shortname(), jm.idx_q, jm.nq
        if k == "JointModelFreeFlyer":
            Q[:, iq:iq + 3] = rng.uniform(-2, 2, (n, 3))
            quat = rng.normal(size=(n, 4))
            Q[:, iq + 3:iq + 7] = quat / np.linalg.norm(quat, axis=1, keepdims=True)
        elif k == "JointModelSpherical":
            quat = rng.normal(size=(n, 4))
            Q[:, iq:iq + 4] = quat / np.linalg.norm(quat, axis=1, keepdims=True)
        elif k == "JointModelPlanar":
            th = rng.uniform(-np.pi, np.pi, n)
            Q[:, iq:iq + 4] = np.column_stack([rng.uniform(-2, 2, (n, 2)), np.cos(th), np.sin(th)])
        elif k.startswith("JointModelRUB"):
            th = rng.uniform(-np.pi, np.pi, n)
            Q[:, iq:iq + 2] = np.column_stack([np.cos(th), np.sin(th)])
        elif k.startswith("JointModelP") or k == "JointModelTranslation":
            Q[:, iq:iq + nq] = rng.uniform(-2, 2, (n, nq))
        else:
            Q[:, iq:iq + nq] = rng.uniform(-np.pi, np.pi, (n, nq))
    return Q


def paper_walker_model():
    """The walker problem's own model."""
    return build_model()


MODELS = {
    "double_pendulum": double_pendulum,
    "walker": walker_model,
    "paper_walker": paper_walker_model,
    "unaligned": unaligned_model,
    "freeflyer": freeflyer_model,
    "mixed": mixed_model,
}


def _check(name, ours, ref):
    ours, ref = np.asarray(ours, float), np.asarray(ref, float)
    assert ours.shape == ref.shape, (name, ours.shape, ref.shape)
    err = np.max(np.abs(ours - ref))
    scale = max(1.0, np.max(np.abs(ref)))
    assert err <= TOL * scale, f"{name}: max error {err:.3e} > {TOL:.0e} * {scale:.3g}"
    SCALES[name] = scale
    return err


def _sym(M):
    return np.triu(M) + np.triu(M, 1).T


@pytest.fixture(scope="module", params=list(MODELS))
def case(request):
    model = MODELS[request.param]()
    rng = np.random.default_rng(2024)
    Q = random_configurations(model, rng, N_STATES)
    V = rng.standard_normal((N_STATES, model.nv))
    A = rng.standard_normal((N_STATES, model.nv))
    TAU = rng.standard_normal((N_STATES, model.nv))
    return request.param, model, RigidBodyDynamics(model), Q, V, A, TAU


def _batch(fun, *args):
    """Evaluate a ca.Function on N stacked states at once; returns a list of (N, ...) arrays."""
    out = fun.map(N_STATES)(*[np.asarray(x).T for x in args])
    out = out if isinstance(out, (list, tuple)) else [out]
    return [np.asarray(o.full()) for o in out]


def test_dynamics_match_pinocchio(case):
    name, model, rb, Q, V, A, TAU = case
    data = model.createData()
    F = rb.functions()
    tau = _batch(F["rnea"], Q, V, A)[0].T
    M_flat = _batch(F["crba"], Q)[0]  # (nv, nv * N)
    M = M_flat.reshape(model.nv, N_STATES, model.nv).transpose(1, 0, 2)
    ddq = _batch(F["aba"], Q, V, TAU)[0].T
    nle = _batch(F["nle"], Q, V)[0].T
    com = _batch(F["com"], Q)[0].T
    vcom = _batch(F["com_velocity"], Q, V)[0].T
    ref = {k: [] for k in ("rnea", "crba", "aba", "nle", "com", "vcom")}
    for q, v, a, t in zip(Q, V, A, TAU):
        ref["rnea"].append(pin.rnea(model, data, q, v, a))
        ref["crba"].append(_sym(pin.crba(model, data, q)))
        ref["aba"].append(pin.aba(model, data, q, v, t))
        ref["nle"].append(pin.nonLinearEffects(model, data, q, v))
        ref["com"].append(pin.centerOfMass(model, data, q, v))
        ref["vcom"].append(data.vcom[0].copy())
    errs = {
        "rnea": _check(f"{name} rnea", tau, np.array(ref["rnea"])),
        "crba": _check(f"{name} crba", M, np.array(ref["crba"])),
        "aba": _check(f"{name} aba", ddq, np.array(ref["aba"])),
        "nle": _check(f"{name} nle", nle, np.array(ref["nle"])),
        "com": _check(f"{name} com", com, np.array(ref["com"])),
        "vcom": _check(f"{name} vcom", vcom, np.array(ref["vcom"])),
    }
    print(f"\n{name}: " + ", ".join(f"{k} {e:.1e} (scale {SCALES[f'{name} {k}']:.3g})" for k, e in errs.items()))


def test_frames_match_pinocchio(case):
    name, model, rb, Q, V, _, _ = case
    data = model.createData()
    q, v = ca.SX.sym("q", model.nq), ca.SX.sym("v", model.nv)
    frames = list(range(model.nframes))
    outs = []
    for f in frames:
        outs += [rb.frame_position(q, f), rb.frame_rotation(q, f), rb.frame_jacobian(q, f),
                 rb.frame_velocity(q, v, f)]
    fun = ca.Function("frames", [q, v], outs)
    res = _batch(fun, Q, V)
    nf = len(frames)
    pos = [res[4 * k].T for k in range(nf)]
    rot = [res[4 * k + 1].reshape(3, N_STATES, 3).transpose(1, 0, 2) for k in range(nf)]
    jac = [res[4 * k + 2].reshape(3, N_STATES, model.nv).transpose(1, 0, 2) for k in range(nf)]
    vel = [res[4 * k + 3].T for k in range(nf)]
    ref_pos, ref_rot, ref_jac, ref_vel = ([[] for _ in frames] for _ in range(4))
    for qq, vv in zip(Q, V):
        pin.forwardKinematics(model, data, qq, vv)
        pin.updateFramePlacements(model, data)
        pin.computeJointJacobians(model, data, qq)
        for k, f in enumerate(frames):
            ref_pos[k].append(data.oMf[f].translation.copy())
            ref_rot[k].append(data.oMf[f].rotation.copy())
            ref_jac[k].append(pin.getFrameJacobian(model, data, f, pin.LOCAL_WORLD_ALIGNED)[:3].copy())
            ref_vel[k].append(pin.getFrameVelocity(model, data, f, pin.LOCAL_WORLD_ALIGNED).linear.copy())
    errs = {"position": 0.0, "rotation": 0.0, "jacobian": 0.0, "velocity": 0.0}
    for k, f in enumerate(frames):
        fname = model.frames[f].name
        errs["position"] = max(errs["position"], _check(f"{name} {fname} position", pos[k], np.array(ref_pos[k])))
        errs["rotation"] = max(errs["rotation"], _check(f"{name} {fname} rotation", rot[k], np.array(ref_rot[k])))
        errs["jacobian"] = max(errs["jacobian"], _check(f"{name} {fname} jacobian", jac[k], np.array(ref_jac[k])))
        errs["velocity"] = max(errs["velocity"], _check(f"{name} {fname} velocity", vel[k], np.array(ref_vel[k])))
    print(f"\n{name} ({nf} frames): " + ", ".join(f"{k} {e:.1e}" for k, e in errs.items()))


def test_frame_jacobian_is_pinocchio_compute_frame_jacobian(case):
    """computeFrameJacobian(..., LOCAL_WORLD_ALIGNED)[:3] at a few states, by name."""
    name, model, rb, Q, _, _, _ = case
    data = model.createData()
    q = ca.SX.sym("q", model.nq)
    fname = model.frames[model.nframes - 1].name
    fun = ca.Function("J", [q], [rb.frame_jacobian(q, fname)])
    fid = model.getFrameId(fname)
    for qq in Q[:20]:
        ref = pin.computeFrameJacobian(model, data, qq, fid, pin.LOCAL_WORLD_ALIGNED)[:3]
        _check(f"{name} {fname} computeFrameJacobian", fun(qq).full(), ref)


def _fext_list(model, fdict):
    out = [pin.Force.Zero() for _ in range(model.njoints)]
    for j, f in fdict.items():
        out[j] = pin.Force(np.asarray(f, float))
    return out


def test_external_forces_local_frame(case):
    name, model, rb, Q, V, A, TAU = case
    data = model.createData()
    joints = list(range(1, model.njoints))[-2:]
    q, v, a = ca.SX.sym("q", model.nq), ca.SX.sym("v", model.nv), ca.SX.sym("a", model.nv)
    fs = [ca.SX.sym(f"f{j}", 6) for j in joints]
    fext = dict(zip(joints, fs))
    fr = ca.Function("rnea_f", [q, v, a] + fs, [rb.rnea(q, v, a, fext)])
    fa = ca.Function("aba_f", [q, v, a] + fs, [rb.aba(q, v, a, fext)])
    rng = np.random.default_rng(5)
    er = ea = 0.0
    for qq, vv, aa, tt in zip(Q[:50], V[:50], A[:50], TAU[:50]):
        fd = {j: rng.standard_normal(6) for j in joints}
        fl = _fext_list(model, fd)
        er = max(er, _check(f"{name} rnea fext", fr(qq, vv, aa, *fd.values()).full().ravel(),
                            pin.rnea(model, data, qq, vv, aa, fl)))
        ea = max(ea, _check(f"{name} aba fext", fa(qq, vv, tt, *fd.values()).full().ravel(),
                            pin.aba(model, data, qq, vv, tt, fl)))
    print(f"\n{name} fext on joints {joints}: rnea {er:.1e}, aba {ea:.1e}")
    # The plain-sequence form (pinocchio's list of Force objects) is accepted as well.
    fd = {j: rng.standard_normal(6) for j in joints}
    ours = rb.rnea(Q[0], V[0], A[0], _fext_list(model, fd))
    _check(f"{name} rnea fext list", np.asarray(ca.DM(ours)).ravel(),
           pin.rnea(model, data, Q[0], V[0], A[0], _fext_list(model, fd)))


# ----------------------------------------------------------------------------- derivatives


def test_aba_derivatives_exact_walker():
    model = walker_model()
    data = model.createData()
    rb = RigidBodyDynamics(model)
    q, v, tau = (ca.SX.sym(n, model.nv) for n in ("q", "v", "tau"))
    ddq = rb.aba(q, v, tau)
    fun = ca.Function("daba", [q, v, tau], [ca.jacobian(ddq, q), ca.jacobian(ddq, v), ca.jacobian(ddq, tau)])
    rng = np.random.default_rng(11)
    Q = random_configurations(model, rng, 5)
    h = 1e-6
    worst = {}
    for qq in Q:
        vv, tt = rng.standard_normal(model.nv), rng.standard_normal(model.nv)
        dq, dv, dtau = (x.full() for x in fun(qq, vv, tt))
        rq, rv, rtau = pin.computeABADerivatives(model, data, qq, vv, tt)
        for label, ours, ref in (("dq", dq, rq), ("dv", dv, rv), ("dtau", dtau, _sym(rtau))):
            err = np.max(np.abs(ours - ref))
            assert err <= 1e-8 * max(1.0, np.max(np.abs(ref))), f"walker aba {label} vs pinocchio: {err:.2e}"
            worst[f"{label} vs computeABADerivatives"] = max(worst.get(f"{label} vs computeABADerivatives", 0), err)
        fd_q = central_jacobian(lambda q: pin.aba(model, data, q, vv, tt), qq, h)
        fd_v = central_jacobian(lambda v: pin.aba(model, data, qq, v, tt), vv, h)
        for label, ours, ref in (("dq", dq, fd_q), ("dv", dv, fd_v)):
            err = np.max(np.abs(ours - ref))
            assert err <= 1e-5 * max(1.0, np.max(np.abs(ref))), f"walker aba {label} vs FD: {err:.2e}"
            worst[f"{label} vs FD"] = max(worst.get(f"{label} vs FD", 0), err)
    print("\nwalker aba derivatives: " + ", ".join(f"{k} {e:.1e}" for k, e in worst.items()))


def test_mx_and_numeric_inputs():
    model = walker_model()
    rb = RigidBodyDynamics(model)
    rng = np.random.default_rng(3)
    qq = random_configurations(model, rng, 1)[0]
    vv, tt = rng.standard_normal(model.nv), rng.standard_normal(model.nv)
    ref = pin.aba(model, model.createData(), qq, vv, tt)
    num = rb.aba(qq, vv, tt)  # numeric in: constant SX out
    assert isinstance(num, ca.SX)
    _check("numeric aba", np.asarray(ca.DM(num)).ravel(), ref)
    qm = ca.MX.sym("q", model.nq)
    out = rb.aba(qm, vv, list(tt))
    assert isinstance(out, ca.MX)
    _check("MX aba", ca.Function("f", [qm], [out])(qq).full().ravel(), ref)
    with pytest.raises(ValueError, match="9 entries"):
        rb.aba(np.zeros(3), vv, tt)


def test_aba_graph_is_lean():
    """Report (and bound) the size of the walker's forward-dynamics expression graph."""
    rb = RigidBodyDynamics(walker_model())
    F = rb.functions()
    n_aba = F["aba"].n_instructions()
    q, v, tau = (ca.SX.sym(n, rb.nv) for n in ("q", "v", "tau"))
    n_cse = ca.Function("aba_cse", [q, v, tau], [rb.aba(q, v, tau)], {"cse": True}).n_instructions()
    print(f"\nwalker aba: {n_aba} SX instructions ({n_cse} with cse); "
          f"rnea {F['rnea'].n_instructions()}, crba {F['crba'].n_instructions()}")
    assert n_aba < 2500


def test_gravity_option_and_extras():
    """gravity= overrides model.gravity; gravity_torques and frame_placement match pinocchio."""
    model = walker_model()
    rng = np.random.default_rng(8)
    qq = random_configurations(model, rng, 1)[0]
    vv, aa = rng.standard_normal(model.nv), rng.standard_normal(model.nv)
    g = np.array([0.5, 0.0, -3.0])
    rb = RigidBodyDynamics(model, gravity=g)
    model_g = model.copy()
    model_g.gravity = pin.Motion(g, np.zeros(3))
    data = model_g.createData()
    _check("gravity= rnea", np.asarray(ca.DM(rb.rnea(qq, vv, aa))).ravel(), pin.rnea(model_g, data, qq, vv, aa))
    _check("gravity_torques", np.asarray(ca.DM(rb.gravity_torques(qq))).ravel(),
           pin.computeGeneralizedGravity(model_g, data, qq))
    pin.forwardKinematics(model_g, data, qq)
    pin.updateFramePlacements(model_g, data)
    fid = model.getFrameId("left_toe")
    R, p = rb.frame_placement(qq, "left_toe")
    _check("frame_placement R", np.asarray(ca.DM(R)), data.oMf[fid].rotation)
    _check("frame_placement p", np.asarray(ca.DM(p)).ravel(), data.oMf[fid].translation)


# ----------------------------------------------------------------------------- bad input


def test_unsupported_joint_raises():
    model = pin.Model()
    model.addJoint(0, pin.JointModelSphericalZYX(), pin.SE3.Identity(), "zyx")
    with pytest.raises(NotImplementedError, match="JointModelSphericalZYX"):
        RigidBodyDynamics(model)


def test_unknown_frame_raises():
    rb = RigidBodyDynamics(walker_model())
    q = ca.SX.sym("q", rb.nq)
    with pytest.raises(KeyError, match="no_such_frame"):
        rb.frame_position(q, "no_such_frame")
    with pytest.raises(KeyError, match="999"):
        rb.frame_jacobian(q, 999)


@pytest.mark.parametrize("mass", [-1.5, 0.0])
def test_a_total_mass_that_is_not_positive_is_reported_as_it_is(mass):
    model = pin.Model()
    j = model.addJoint(0, pin.JointModelPZ(), pin.SE3.Identity(), "z")
    model.appendBodyToJoint(j, pin.Inertia(mass, np.zeros(3), np.eye(3)), pin.SE3.Identity())
    rb = RigidBodyDynamics(model)
    with pytest.raises(ValueError, match=f"total mass {mass:g}, not a positive one"):
        rb.center_of_mass(ca.SX.sym("q", rb.nq))


def test_mass_solve_shares_one_factorisation_and_solves():
    """mass_solve(q, rhs) = M(q)^-1 rhs for several columns, against pinocchio's crba."""
    model = paper_walker_model()
    rb = RigidBodyDynamics(model)
    q = ca.SX.sym("q", model.nq)
    R = ca.SX.sym("R", model.nv, 3)
    f = ca.Function("ms", [q, R], [rb.mass_solve(q, R)])
    rng = np.random.default_rng(0)
    data = model.createData()
    for _ in range(20):
        qn = rng.uniform(-1, 1, model.nq)
        Rn = rng.standard_normal((model.nv, 3))
        M = pin.crba(model, data, qn)
        M = np.triu(M) + np.triu(M, 1).T
        X = np.asarray(f(qn, Rn))
        assert np.abs(M @ X - Rn).max() <= 1e-10 * max(1.0, np.abs(Rn).max())
    # with a diagonal added (a linearly implicit step's M + h^2 K): the same factorisation
    d = ca.SX.sym("d", model.nv)
    fd = ca.Function("msd", [q, R, d], [rb.mass_solve(q, R, d)])
    for _ in range(20):
        qn = rng.uniform(-1, 1, model.nq)
        Rn = rng.standard_normal((model.nv, 3))
        dn = rng.uniform(0, 5, model.nv)
        M = pin.crba(model, data, qn)
        M = np.triu(M) + np.triu(M, 1).T + np.diag(dn)
        X = np.asarray(fd(qn, Rn, dn))
        assert np.abs(M @ X - Rn).max() <= 1e-10 * max(1.0, np.abs(Rn).max())
