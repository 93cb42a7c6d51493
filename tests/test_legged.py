"""The legged builder (:mod:`periodic_ocp.legged`): a user's own URDF loaded by path and solved,
the planar base's drift against pinocchio's free-flyer model of the same robot, the bad specs
refused by field, the drift's Jacobian against finite differences, and the mirror closure's
permutation.

Every reference value here comes from pinocchio (and numpy) on the robot's original model, not
from the code under test."""

import dataclasses
import math
import re

import casadi as ca
import numpy as np
import pytest
from finite_differences import central_jacobian

pin = pytest.importorskip("pinocchio")

from periodic_ocp.errors import InputError  # noqa: E402
from periodic_ocp.legged import (Actuation, Base, Clearance, ContactPoint, Cost, Fall, Ground, Height,  # noqa: E402
                                 LeggedSpec, Ranges, build, contact_recipe)
from periodic_ocp.solver.recipe import solve_recipe  # noqa: E402
from periodic_ocp.results.status import Status  # noqa: E402

SOLO8_FEET = ("FL_FOOT", "FR_FOOT", "HL_FOOT", "HR_FOOT")
SOLO8_JOINTS = ("FL_HFE", "FL_KFE", "FR_HFE", "FR_KFE", "HL_HFE", "HL_KFE", "HR_HFE", "HR_KFE")
SOLO8_MIRROR = (("FL_", "FR_"), ("HL_", "HR_"))


# ---- a user's own robot: a planar-friendly biped written as a URDF -------------------------------

TORSO_MASS, THIGH_MASS, SHIN_MASS, FOOT_MASS = 5.0, 0.8, 0.4, 0.05
HIP_DROP, THIGH, SHIN = 0.05, 0.25, 0.25  # hip below the torso's origin; segment lengths


def _leg(side: str, y: float) -> str:
    return f"""
  <link name="{side}thigh">
    <inertial><origin xyz="0 0 -0.12"/><mass value="{THIGH_MASS}"/>
      <inertia ixx="0.004" iyy="0.004" izz="0.0005" ixy="0" ixz="0" iyz="0"/></inertial>
  </link>
  <joint name="{side}hip" type="revolute">
    <parent link="torso"/><child link="{side}thigh"/>
    <origin xyz="0 {y} {-HIP_DROP}"/><axis xyz="0 1 0"/>
    <limit lower="-1.5" upper="1.5" effort="30" velocity="20"/>
  </joint>
  <link name="{side}shin">
    <inertial><origin xyz="0 0 -0.12"/><mass value="{SHIN_MASS}"/>
      <inertia ixx="0.002" iyy="0.002" izz="0.0002" ixy="0" ixz="0" iyz="0"/></inertial>
  </link>
  <joint name="{side}knee" type="revolute">
    <parent link="{side}thigh"/><child link="{side}shin"/>
    <origin xyz="0 0 {-THIGH}"/><axis xyz="0 1 0"/>
    <limit lower="-2.5" upper="0.0" effort="30" velocity="20"/>
  </joint>
  <link name="{side}foot_link">
    <inertial><mass value="{FOOT_MASS}"/>
      <inertia ixx="1e-5" iyy="1e-5" izz="1e-5" ixy="0" ixz="0" iyz="0"/></inertial>
  </link>
  <joint name="{side}foot_joint" type="fixed">
    <parent link="{side}shin"/><child link="{side}foot_link"/><origin xyz="0 0 {-SHIN}"/>
  </joint>"""


# The torso floats: pinocchio's URDF parser makes a "floating" joint a free flyer (a URDF without
# one is loaded fixed to the world, which a planar base refuses).
BIPED_URDF = f"""<?xml version="1.0"?>
<robot name="test_biped">
  <link name="world"/>
  <joint name="floating_base" type="floating"><parent link="world"/><child link="torso"/></joint>
  <link name="torso">
    <inertial><mass value="{TORSO_MASS}"/>
      <inertia ixx="0.05" iyy="0.04" izz="0.03" ixy="0" ixz="0" iyz="0"/></inertial>
  </link>{_leg("left_", 0.1)}{_leg("right_", -0.1)}
</robot>
"""
BIPED_MASS = TORSO_MASS + 2 * (THIGH_MASS + SHIN_MASS + FOOT_MASS)
BIPED_SPEED = 0.3


def _biped_spec(path) -> LeggedSpec:
    """A step of a slow walk (the mirror closure: the ring is one step, the legs swapped after
    it). Why these numbers (each measured, see the test's docstring): N=40 over 0.5 s (at N=20
    the optimum is a node-to-node chatter or a hop), the speed weighted 10 (at 1 the recipe ends
    standing still, the local minimum of cost 0.5 * 0.3^2), the torso's pitch held by a posture
    term (without it the N=20 optimum leans 67 degrees forward). Rigid contact (compliance 0):
    one point per foot never makes an indeterminate support, and with the default compliance
    the test's short homotopy (s = 3, 1, 0.3 in the virtual machine, to keep it at seconds) ran
    out of Ipopt's iterations at s = 1 (measured; with s = 3, 1.73, 1, 0.55, 0.3 it converged,
    standing still)."""
    bent = dict(left_hip=0.3, left_knee=-0.6, right_hip=0.3, right_knee=-0.6)  # feet under the hips
    return LeggedSpec(
        name="test_biped", robot=str(path), base=Base("planar"),
        contacts=(ContactPoint("left_foot", "left_foot_link"), ContactPoint("right_foot", "right_foot_link")),
        ground=Ground(compliance=0.0),
        cost=Cost(speed=BIPED_SPEED, speed_weight=10.0, height=Height("torso", weight=10.0, target=0.5),
                  posture=dict(pitch=0.0), posture_weight=1.0, effort=0.01),
        mirror=(("left_", "right_"),), standing=bent, N=40, period=0.5)


def _ff_configuration(z, pitch, joints, x=0.0):
    """A free-flyer model's q: base at (x, 0, z), rotated by ``pitch`` about y, then the joints."""
    quat = np.array([0.0, math.sin(pitch / 2), 0.0, math.cos(pitch / 2)])  # (x, y, z, w)
    return np.concatenate([[x, 0.0, z], quat, joints])


@pytest.fixture(scope="module")
def biped_path(tmp_path_factory):
    path = tmp_path_factory.mktemp("legged") / "test_biped.urdf"
    path.write_text(BIPED_URDF)
    return path


@pytest.fixture(scope="module")
def biped(biped_path):
    return build(_biped_spec(biped_path))


@pytest.fixture(scope="module")
def biped_solved(biped):
    legged = biped
    # a short homotopy (contact s = 3, 1, then the problem's 0.3), CasADi's virtual machine (no C
    # compile: seconds, not minutes) on one thread
    plan = dataclasses.replace(legged.plan, options={**legged.plan.options, "compile": "off", "threads": 1},
                               recipe=contact_recipe(0.3, first_s=3.0, steps=(1.0,)))
    result, stages = solve_recipe(legged.problem, plan, seed=0)
    return legged, result, stages


def test_user_urdf_by_path_builds_the_planar_state(biped_path, biped):
    legged = biped
    joints = ("left_hip", "left_knee", "right_hip", "right_knee")
    assert legged.robot.state_names == (("z", "pitch") + joints + ("vx", "vz", "pitch_rate")
                                        + tuple(f"{j}_rate" for j in joints) + tuple(f"c_{j}" for j in joints))
    assert legged.robot.contact_frames == ("left_foot_link", "right_foot_link")
    model = legged.robot.model
    assert sum(i.mass for i in model.inertias) == pytest.approx(BIPED_MASS, rel=1e-12)
    # the standing pose puts the lowest foot on the ground (pinocchio on the URDF's own model)
    ff = pin.buildModelFromUrdf(str(biped_path))
    data = ff.createData()
    x = legged.standing
    pin.framesForwardKinematics(ff, data, _ff_configuration(x[0], x[1], x[2:6]))
    feet = [data.oMf[ff.getFrameId(f)].translation[2] for f in ("left_foot_link", "right_foot_link")]
    assert min(feet) == pytest.approx(0.0, abs=1e-12)
    hip_to_foot = THIGH * math.cos(0.3) + SHIN * math.cos(0.3 - 0.6)
    assert x[0] == pytest.approx(HIP_DROP + hip_to_foot, abs=1e-12)


def test_user_urdf_solves_to_a_walking_step(biped_path, biped_solved):
    """The recipe converges (posterior included) on a step at the target speed that stands on
    the feet.

    Measured (2 shared cores, virtual machine): Ipopt 9 + 126 + 9 iterations at s = 3, 1, 0.3,
    Newton 2, about 15 s. Designs tried first (all N=20, period 0.5, speed 0.3): speed weight 1
    converged standing still (vx 2e-7: the speed penalty's 0.045 is cheaper than walking on this
    path); weight 10 (and 50) converged at vx 0.300, at weight 10 on a chatter (normal forces
    alternating 8 / 150 N node to node, the torso pitched 1.17 rad); with the pitch posture term
    added, a hop (one node's impulse 11 body weights). s = 3 then 0.3 without the step at 1 ran out of Ipopt's 500
    iterations. N=40 with the posture term walks: one foot sticks through its stance while the
    other swings, then double support."""
    legged, result, stages = biped_solved
    assert result.status is Status.CONVERGED and result.converged, (result.message, [s.status for s in stages])
    X = np.asarray(result.means)
    assert X.shape == (40, 17) and np.all(np.isfinite(X))
    assert result.cov is not None and np.all(np.isfinite(result.cov))
    # mean forward speed: the speed is a penalty (weight 10 against costs of ~1e-3 per period), so
    # the optimum sits within about 1e-4 of the target (measured 0.29998); 0.02 leaves the solver's
    # path room and still refuses the failures seen (standing still, vx 0; a speed off by a factor)
    vx = X[:, 6]
    assert abs(vx.mean() - BIPED_SPEED) < 0.02
    # pinocchio on the URDF's own free-flyer model: feet and torso over the cycle
    ff = pin.buildModelFromUrdf(str(biped_path))
    data = ff.createData()
    feet, torso = [], []
    for x in X:
        pin.framesForwardKinematics(ff, data, _ff_configuration(x[0], x[1], x[2:6]))
        feet.append([data.oMf[ff.getFrameId(f)].translation[2] for f in ("left_foot_link", "right_foot_link")])
        torso.append(data.oMf[ff.getFrameId("torso")].translation[2])
    feet, torso = np.array(feet), np.array(torso)
    leg = HIP_DROP + THIGH + SHIN  # the straight leg, torso origin to sole
    # the feet stay out of the ground: the deepest point above -5 % of the leg, the fall test's
    # default (measured -0.9 cm, 1.6 % of the leg; the smoothed contact lets a loaded foot sink),
    # and each foot is on the ground (within 2 cm) somewhere in the cycle: no flying gait
    assert feet.min() > -0.05 * leg
    assert np.all(np.abs(feet).min(axis=0) < 0.02)
    assert torso.min() > 0.8 * 0.5  # the height target 0.5: the torso does not sink (measured 0.50 to 0.51)
    # over a closed cycle the mean vertical ground force carries the weight (the mean vertical
    # acceleration of the centre of mass is zero; measured 1.0009 weights)
    F = legged.contact_forces(X)
    assert F.shape == (40, 2, 2) and np.all(F[:, :, 1] >= 0)
    assert F[:, :, 1].sum(axis=1).mean() == pytest.approx(BIPED_MASS * 9.81, rel=0.02)


# ---- solo8: the planar base against pinocchio's own free-flyer model ------------------------------

@pytest.fixture(scope="module")
def solo8_model():
    erd = pytest.importorskip("example_robot_data")
    return erd.load("solo8").model


@pytest.fixture(scope="module")
def solo8_air(solo8_model):
    """solo8 far above the ground (at -10: no contact force), no joint-range springs."""
    spec = LeggedSpec(name="solo8_air", robot=solo8_model, base=Base("planar"),
                      contacts=tuple(ContactPoint(f, f) for f in SOLO8_FEET), ground=Ground(height=-10.0),
                      ranges=Ranges(from_model=False), mirror=SOLO8_MIRROR, N=40, period=0.5)
    return build(spec)


def _random_air_state(rng, symmetric: bool):
    """A planar solo8 state (29,): base at z in [0.2, 0.5], joints, rates and activations random
    (with ``symmetric``: each right leg as its left one, so the free flyer stays in its plane)."""
    z, pitch = rng.uniform(0.2, 0.5), rng.uniform(-0.6, 0.6)
    joints, rates, c = rng.uniform(-1.5, 1.5, 8), rng.normal(size=8) * 2, rng.normal(size=8)
    if symmetric:
        for a in (joints, rates, c):
            a[2:4], a[6:8] = a[0:2], a[4:6]
    vx, vz, pr = rng.normal(size=3)
    return np.concatenate([[z, pitch], joints, [vx, vz, pr], rates, c])


def _free_flyer_motion(x):
    """The free-flyer q, v of a planar state, and the base's world rotation R."""
    z, pitch, joints = x[0], x[1], x[2:10]
    vx, vz, pr, rates = x[10], x[11], x[12], x[13:21]
    R = pin.utils.rotate("y", pitch)
    q = _ff_configuration(z, pitch, joints)
    v = np.concatenate([R.T @ [vx, 0.0, vz], [0.0, pr, 0.0], rates])  # local frame
    return q, v, R


def _torques(x, gain=20.0, damping=0.5):
    return np.concatenate([np.zeros(6), gain * x[21:29] - damping * x[13:21]])


def _planar_acceleration(a, v, R):
    """The free flyer's acceleration (local: d/dt of the local velocity) as the planar (x, z,
    pitch, joints) accelerations: d/dt (R v_lin) = R (a_lin + w x v_lin)."""
    world = R @ (a[:3] + np.cross(v[3:6], v[:3]))
    return np.concatenate([[world[0], world[2], a[4]], a[6:]])


def _sagittally_symmetric(model):
    """solo8 with each right leg's inertias the exact mirror (y -> -y) of its left one's: the CAD
    model's differ at 1e-5 (the levers' x), enough for the free flyer to roll and yaw at
    symmetric states."""
    out = pin.Model(model)
    D = np.diag([1.0, -1.0, 1.0])
    for right in SOLO8_JOINTS:
        if right.startswith(("FR_", "HR_")):
            left = out.inertias[out.getJointId(right.replace("R_", "L_", 1))]
            out.inertias[out.getJointId(right)] = pin.Inertia(left.mass, D @ left.lever, D @ left.inertia @ D)
    return out


def test_planar_base_matches_pinocchio_free_flyer_aba(solo8_model):
    """On a sagittally symmetric solo8 at symmetric states (each right leg as its left one) the
    free flyer does not leave its plane, so pinocchio's ABA on the free-flyer model is the planar
    base's dynamics exactly."""
    model = _sagittally_symmetric(solo8_model)
    legged = build(LeggedSpec(name="solo8_symmetric", robot=model, base=Base("planar"),
                              contacts=tuple(ContactPoint(f, f) for f in SOLO8_FEET), ground=Ground(height=-10.0),
                              ranges=Ranges(from_model=False), N=40, period=0.5))
    assert legged.robot.position_names == ("z", "pitch") + SOLO8_JOINTS
    data = model.createData()
    rng = np.random.default_rng(11)
    X = np.array([_random_air_state(rng, symmetric=True) for _ in range(12)])
    drift = legged.problem.eval_drift(X)
    assert np.abs(legged.contact_forces(X)).max() == 0.0  # 10 m above the ground: no force at all
    for x, got in zip(X, drift):
        q, v, R = _free_flyer_motion(x)
        a = pin.aba(model, data, q, v, _torques(x))
        scale = max(1.0, np.abs(a).max())
        assert np.abs(a[[1, 3, 5]]).max() < 1e-12 * scale  # in its plane: no y, roll or yaw
        ref = _planar_acceleration(a, v, R)
        assert np.abs(got[10:21] - ref).max() <= 1e-9 * scale
        assert np.array_equal(got[:10], x[11:21])  # positions move with (vz, pitch rate, joint rates)
        assert np.allclose(got[21:], -x[21:] / 0.025, rtol=1e-14, atol=0)  # the activations' filters


def test_planar_base_matches_the_constrained_free_flyer(solo8_model, solo8_air):
    """At any state (the original, not quite symmetric, model) the planar base is the free flyer
    held in its plane: with v = S v_p,
    S^T (M (S a_p + Sdot v_p) + nle - tau) = 0 (the constraint forces do no work), from
    pinocchio's CRBA and RNEA on the original model."""
    model = pin.Model(solo8_model)
    data = model.createData()
    rng = np.random.default_rng(12)
    X = np.array([_random_air_state(rng, symmetric=False) for _ in range(12)])
    drift = solo8_air.problem.eval_drift(X)
    for x, got in zip(X, drift):
        q, v, R = _free_flyer_motion(x)
        S = np.zeros((14, 11))
        S[:3, 0], S[:3, 1] = R.T[:, 0], R.T[:, 2]  # world vx, vz in the local frame
        S[4, 2] = 1.0
        S[6:, 3:] = np.eye(8)
        Sdot_v = np.concatenate([-np.cross(v[3:6], v[:3]), np.zeros(11)])  # d/dt R^T = -[w] R^T
        M = pin.crba(model, data, q)
        M = np.triu(M) + np.triu(M, 1).T
        rhs = S.T @ (_torques(x) - pin.rnea(model, data, q, v, Sdot_v))
        ref = np.linalg.solve(S.T @ M @ S, rhs)
        assert np.abs(got[10:21] - ref).max() <= 1e-9 * max(1.0, np.abs(ref).max())


def test_planar_model_keeps_the_mass_and_the_frames(solo8_model, solo8_air):
    model = solo8_air.robot.model
    assert sum(i.mass for i in model.inertias) == pytest.approx(sum(i.mass for i in solo8_model.inertias), rel=1e-12)
    assert [model.names[i] for i in range(1, 4)] == ["base_x", "base_z", "base_pitch"]
    # the feet where pinocchio puts them on the original model, at a random symmetric state
    rng = np.random.default_rng(4)
    x = _random_air_state(rng, symmetric=True)
    q, _, _ = _free_flyer_motion(x)
    ref = solo8_model.createData()
    pin.framesForwardKinematics(solo8_model, ref, q)
    data = model.createData()
    pin.framesForwardKinematics(model, data, np.concatenate([[0.0], x[:10]]))
    for f in SOLO8_FEET:
        assert np.allclose(data.oMf[model.getFrameId(f)].translation,
                           ref.oMf[solo8_model.getFrameId(f)].translation, atol=1e-12)


# ---- bad specs: an InputError naming the field and the bad value --------------------------------

def _solo8_spec(model, **changes) -> LeggedSpec:
    fields = dict(name="bad", robot=model, contacts=tuple(ContactPoint(f, f) for f in SOLO8_FEET))
    fields.update(changes)
    return LeggedSpec(**fields)


BAD_SPECS = {
    # name: (f(model, tmp_path) -> build(...) or a part's constructor, field, words of the message)
    "contact frame": (lambda m, p: build(_solo8_spec(m, contacts=(ContactPoint("toe", "NO_SUCH_FRAME"),))),
                      "contacts['toe'].frame", ["NO_SUCH_FRAME"]),
    "actuated joint": (lambda m, p: build(_solo8_spec(m, actuation=Actuation(joints=("FL_HFE", "NO_SUCH_JOINT")))),
                       "actuation.joints", ["NO_SUCH_JOINT"]),
    "locked joint": (lambda m, p: build(_solo8_spec(m, base=Base("planar", locked={"NO_SUCH_JOINT": 0.1}))),
                     "base.locked['NO_SUCH_JOINT']", ["NO_SUCH_JOINT"]),
    "mirror not a bijection": (lambda m, p: build(_solo8_spec(m, mirror=(("FL_", "HL_"), ("FL_", "FR_")))),
                               "mirror", ["bijection", "FL_HFE"]),
    "mirror to no joint": (lambda m, p: build(_solo8_spec(m, mirror=(("FL_", "XX_"),))),
                           "mirror", ["'FL_HFE'", "'XX_HFE'"]),
    "friction -1": (lambda m, p: Ground(friction=-1.0), "ground.friction", ["-1.0"]),
    "friction 10": (lambda m, p: Ground(friction=10.0), "ground.friction", ["10.0"]),
    "friction nan": (lambda m, p: Ground(friction=float("nan")), "ground.friction", ["nan"]),
    "smoothing 0": (lambda m, p: Ground(smoothing=0.0), "ground.smoothing", ["0.0"]),
    "smoothing negative": (lambda m, p: Ground(smoothing=-0.5), "ground.smoothing", ["-0.5"]),
    "clearance height 0": (lambda m, p: Clearance(height=0.0), "cost.clearance.height", ["0.0"]),
    "clearance weight negative": (lambda m, p: Clearance(weight=-1.0), "cost.clearance.weight", ["-1.0"]),
    "clearance not one": (lambda m, p: Cost(clearance=0.5), "cost.clearance", ["Clearance"]),
    "compliance negative": (lambda m, p: Ground(compliance=-0.1), "ground.compliance", ["-0.1"]),
    "compliance 2": (lambda m, p: Ground(compliance=2.0), "ground.compliance", ["2.0"]),
    "tau 0": (lambda m, p: Actuation(tau=0.0), "actuation.tau", ["0.0"]),
    "tau 100": (lambda m, p: Actuation(tau=100.0), "actuation.tau", ["100.0"]),
    "urdf missing": (lambda m, p: build(_solo8_spec(str(p / "missing.urdf"))), "robot", ["missing.urdf"]),
    "urdf garbage": (lambda m, p: build(_solo8_spec(str(_write(p / "bad.urdf", "this is <not a URDF")))),
                     "robot", ["bad.urdf"]),
    "unknown robot name": (lambda m, p: build(_solo8_spec("no_such_robot_xyz")), "robot", ["no_such_robot_xyz"]),
    "a directory": (lambda m, p: build(_solo8_spec(str(p))), "robot", ["directory"]),
    "locked base": (lambda m, p: build(_solo8_spec(m, base=Base("planar", locked={"root_joint": 0.0}))),
                    "base.locked['root_joint']", ["base.kind"]),
    "no actuated joint": (lambda m, p: Actuation(joints=()), "actuation.joints", ["at least one"]),
    "one point twice": (lambda m, p: _solo8_spec(m, contacts=(ContactPoint("a", "FL_FOOT"), ContactPoint("b", "FL_FOOT"))),
                        "contacts", ["'a'", "'b'"]),
    "joint named pitch": (lambda m, p: build(_biped_spec(_write(p / "pitch.urdf", BIPED_URDF.replace(
        '"left_knee"', '"pitch"')))), "robot", ["'pitch'", "collide"]),
    # the left shin alone negative: its joint's body (shin and foot) sums to -0.35
    "negative link mass": (lambda m, p: build(_biped_spec(_urdf_with(p, f'<mass value="{SHIN_MASS}"/>',
                                                                     '<mass value="-0.4"/>'))),
                           "robot", ["link 'left_shin'", "-0.4", "finite number >= 0"]),
    # hidden in a positive body (shin 0.4 + foot -0.3), and NaN, which urdfdom drops silently
    "negative mass in a positive body": (lambda m, p: build(_biped_spec(_urdf_with(
        p, f'<mass value="{FOOT_MASS}"/>', '<mass value="-0.3"/>'))), "robot", ["link 'left_foot_link'", "-0.3"]),
    "nan link mass": (lambda m, p: build(_biped_spec(_urdf_with(p, f'<mass value="{FOOT_MASS}"/>',
                                                                '<mass value="nan"/>'))),
                      "robot", ["link 'left_foot_link'", "nan"]),
    "negative mass in a model": (lambda m, p: build(_solo8_spec(_with_mass(m, "FL_KFE", -0.2))),
                                 "robot", ["joint 'FL_KFE'", "FL_LOWER_LEG", "-0.2"]),
    "nan mass in a model": (lambda m, p: build(_solo8_spec(_with_mass(m, "HR_HFE", float("nan")))),
                            "robot", ["joint 'HR_HFE'", "nan"]),
    "zero total mass": (lambda m, p: build(_biped_spec(_write(p / "massless.urdf", re.sub(
        r'<mass value="[^"]*"/>', '<mass value="0"/>', BIPED_URDF)))), "robot", ["total mass is 0", "positive"]),
    "reversed joint limits": (lambda m, p: build(_biped_spec(_urdf_with(p, 'lower="-1.5" upper="1.5"',
                                                                        'lower="1.5" upper="-1.5"'))),
                              "robot", ["joint 'left_hip'", "lower limit 1.5", "upper limit -1.5", "ranges.limits"]),
}


def _urdf_with(path, old, new):
    """The biped's URDF with the first ``old`` (its left leg's) written ``new``."""
    assert old in BIPED_URDF
    return _write(path / "edited.urdf", BIPED_URDF.replace(old, new, 1))


def _with_mass(model, joint, mass):
    """``model`` with the body of ``joint`` given ``mass`` (its centre and rotational inertia kept)."""
    jid = model.getJointId(joint)
    Y = model.inertias[jid]
    model.inertias[jid] = pin.Inertia(mass, Y.lever, Y.inertia)
    return model


def _write(path, text):
    path.write_text(text)
    return path


@pytest.mark.parametrize("case", list(BAD_SPECS))
def test_bad_spec_is_refused_by_field(case, solo8_model, tmp_path):
    make, field, words = BAD_SPECS[case]
    with pytest.raises(InputError) as excinfo:
        make(pin.Model(solo8_model), tmp_path)
    assert excinfo.value.field == field
    message = str(excinfo.value)
    assert message.startswith(f"{field}: ")
    for word in words:
        assert word in message, message


# ---- the drift's derivatives against finite differences, contacts active ------------------------

@pytest.fixture(scope="module")
def solo8_ground(solo8_model):
    """solo8 on the ground, its knees' ranges narrowed so that their springs act standing."""
    knees = {j: (-1.2, -0.05) for j in SOLO8_JOINTS if j.endswith("KFE")}
    spec = LeggedSpec(name="solo8_ground", robot=solo8_model, base=Base("planar"),
                      contacts=tuple(ContactPoint(f, f) for f in SOLO8_FEET), ranges=Ranges(limits=knees),
                      N=40, period=0.5)
    return build(spec)


def test_drift_jacobian_matches_central_differences(solo8_ground):
    legged = solo8_ground
    problem = legged.problem
    n = problem.n
    xs = ca.SX.sym("x", n)
    jac = ca.Function("drift_jacobian", [xs], [ca.jacobian(problem.drift(xs), xs)])
    rng = np.random.default_rng(7)
    step = 1e-6
    for k in range(3):
        x = legged.standing.copy()
        x[0] -= 0.003 * (k + 1)  # the base a little low: the feet pressed into the ground
        x[1] += rng.normal(scale=0.005)
        x[2:10] += rng.normal(scale=0.05, size=8)  # joints near standing
        x[10:21] = rng.normal(scale=0.05, size=11)
        x[21:] = rng.normal(scale=0.05, size=8)
        forces = legged.contact_forces(x[None])[0]
        assert np.all(forces[:, 1] > 0.5)  # every foot pushed on: the contact model is in the Jacobian
        J = np.asarray(jac(x))
        fd = central_jacobian(lambda y: problem.eval_drift(y[None])[0], x, step)
        # central differences: truncation ~ step^2 |f'''| / 6, rounding ~ 1e-16 |f| / step (|f|
        # up to 1e3 here); measured 1e-9 to 6e-9 of each row's largest entry at this step, and
        # falling as step^2 (5e-5, 5e-7, 5e-9 at 1e-4, 1e-5, 1e-6): 1e-7 per row leaves 15x
        assert np.all(np.isfinite(J))
        rows = np.maximum(1.0, np.abs(J).max(axis=1, keepdims=True))
        assert (np.abs(J - fd) / rows).max() <= 1e-7, (np.abs(J - fd) / rows).max()
        assert abs(J[11, 0]) > 1e3  # d vz_dot / d z: the ground's stiffness is in it


# ---- the mirror closure's matrix ------------------------------------------------------------------

def _mirrored(name: str) -> str:
    for a, b in SOLO8_MIRROR:
        if a in name:
            return name.replace(a, b)
        if b in name:
            return name.replace(b, a)
    return name


def test_mirror_matrix_swaps_left_and_right_legs(solo8_air):
    robot = solo8_air.robot
    names = (("z", "pitch") + SOLO8_JOINTS + ("vx", "vz", "pitch_rate") + tuple(f"{j}_rate" for j in SOLO8_JOINTS)
             + tuple(f"c_{j}" for j in SOLO8_JOINTS))
    assert robot.state_names == names
    P = robot.mirror_matrix()
    assert np.array_equal(P, solo8_air.problem.closure_P)
    assert set(np.unique(P)) == {0.0, 1.0}
    assert np.array_equal(P.sum(axis=0), np.ones(29)) and np.array_equal(P.sum(axis=1), np.ones(29))
    assert np.array_equal(P @ P, np.eye(29))
    x = np.arange(29.0)
    y = P @ x
    for i, name in enumerate(names):
        assert y[i] == x[names.index(_mirrored(name))], name
    for a, b in (("FL_HFE", "FR_HFE"), ("FL_HFE_rate", "FR_HFE_rate"), ("c_FL_HFE", "c_FR_HFE")):
        assert y[names.index(a)] == x[names.index(b)] and y[names.index(b)] == x[names.index(a)]
    for base in ("z", "pitch", "vx", "vz", "pitch_rate"):
        assert y[names.index(base)] == x[names.index(base)]


def test_a_urdf_without_a_floating_joint_gets_a_free_flyer(tmp_path, biped):
    """A legged robot's URDF is usually its body's tree alone: the builder gives its root a free
    flyer (pinocchio would fix it to the world), so it builds the same planar state and the same
    dynamics as the URDF with an explicit floating joint."""
    plain = BIPED_URDF.replace('  <link name="world"/>\n', "").replace(
        '  <joint name="floating_base" type="floating"><parent link="world"/><child link="torso"/></joint>\n', "")
    assert "floating" not in plain
    path = _write(tmp_path / "plain.urdf", plain)
    legged = build(dataclasses.replace(_biped_spec(path), robot=str(path)))
    assert legged.robot.state_names == biped.robot.state_names
    x = biped.standing + 0.01 * np.arange(len(biped.standing))
    np.testing.assert_allclose(np.asarray(legged.problem.drift(x)), np.asarray(biped.problem.drift(x)), rtol=1e-12, atol=1e-12)


def test_a_contact_name_may_name_the_height_frame(biped_path):
    """``Height`` and ``Fall`` take a contact point's name as well as a model frame: the height of
    the contact named "left_foot" is that of its frame "left_foot_link"."""
    spec = _biped_spec(biped_path)
    by_name = build(dataclasses.replace(spec, cost=dataclasses.replace(spec.cost, height=Height("left_foot", 1.0, target=0.0)),
                                        fall=Fall(frame="left_foot")))
    by_frame = build(dataclasses.replace(spec, cost=dataclasses.replace(spec.cost, height=Height("left_foot_link", 1.0,
                                                                                                target=0.0))))
    x = by_frame.standing.copy()
    x[0] += 0.05
    assert float(by_name.problem.cost(x)) == float(by_frame.problem.cost(x))
    assert by_name.fall_frame == "left_foot_link"


# ---- the friction-work cost term ---------------------------------------------------------------

@pytest.fixture(scope="module")
def walker_pair():
    """The walker without and with the friction-work term (the same spec otherwise)."""
    from periodic_ocp.problems.walker import walker_spec
    return build(walker_spec()), build(walker_spec(friction_work=0.5))


def _sliding_stance(standing):
    """The walker standing with both feet sliding forward at 1 m/s (base and all)."""
    x = standing.copy()
    x[8] = 1.0
    return x


def test_friction_work_is_coulombs_sliding_power(walker_pair):
    """cost(w) - cost(0) = w sum_k mu F_n,k (sqrt(vbar_k^2 + eps^2) - eps), with the points'
    mid-step tangential velocities from pinocchio's frame Jacobians (before the step J v, after
    it J (v + h vdot), vdot the drift's), and the normal forces of the contact model."""
    plain, working = walker_pair
    robot, spec = working.robot, working.spec
    model, data = robot.model, robot.model.createData()
    h = spec.period / spec.N
    mu, eps = spec.ground.friction, spec.ground.friction_smoothing
    for x in (working.standing, _sliding_stance(working.standing)):
        q, v = robot.configuration(x[:robot.npos]), x[robot.npos:robot.npos + model.nv]
        vdot = np.asarray(working.problem.drift(x)).ravel()[robot.npos:robot.npos + model.nv]
        pin.computeJointJacobians(model, data, q)
        pin.updateFramePlacements(model, data)
        Fn = working.contact_forces(x[None])[0, :, 1]
        power = 0.0
        for k, frame in enumerate(robot.contact_frames):
            J = pin.getFrameJacobian(model, data, model.getFrameId(frame), pin.LOCAL_WORLD_ALIGNED)[0]
            vbar = (J @ v + J @ (v + h * vdot)) / 2
            power += mu * Fn[k] * (math.sqrt(vbar ** 2 + eps ** 2) - eps)
        extra = float(working.problem.cost(x)) - float(plain.problem.cost(x))
        assert extra == pytest.approx(0.5 * power, rel=1e-9, abs=1e-12)
    # standing still costs (almost) nothing; sliding on loaded feet costs about mu W |v|
    still = float(working.problem.cost(working.standing)) - float(plain.problem.cost(working.standing))
    slide_x = _sliding_stance(working.standing)
    slide = float(working.problem.cost(slide_x)) - float(plain.problem.cost(slide_x))
    assert 0 <= still < 1e-3 * slide
    assert slide > 0.5 * 0.3 * working.weight   # the feet carry the weight while they slide


def test_friction_work_gradient_matches_central_differences(walker_pair):
    """The cost's gradient with the friction-work term against central differences, at a
    sliding stance (contacts loaded, the term active)."""
    working = walker_pair[1]
    f = working.problem.cost
    # single support (the right leg lifted), the left sole a little into the ground: its heel and
    # toe loaded (double support is the next test's)
    x0 = _sliding_stance(working.standing)
    x0[[5, 6]] = -0.5, -1.0
    x0[0] -= 0.004
    xs = ca.SX.sym("x", len(x0))
    grad = ca.Function("g", [xs], [ca.gradient(f(xs), xs)])
    g = np.asarray(grad(x0)).ravel()
    step = 1e-6
    fd = central_jacobian(lambda y: float(f(y)), x0, step)[0]
    np.testing.assert_allclose(g, fd, rtol=1e-5, atol=1e-6 * np.abs(g).max())


def test_double_support_forces_are_symmetric_and_smooth(walker_pair):
    """Both flat feet side by side under straight legs, pressed 4 mm in and sliding: the normal
    rows of the contact Jacobian are dependent there, so rigid contact leaves the split between
    the feet undetermined (the solve's forces jumped 170 N under 1e-5 rad). With the default
    normal compliance the mirror-symmetric state gets mirror-symmetric forces, they move by less
    than 1 N under 1e-5 rad of a hip (measured 0.05 N), linearly to 1e-3 N (measured 1e-4), and
    the drift's Jacobian matches central differences."""
    legged = walker_pair[0]
    assert legged.spec.ground.compliance > 0
    x0 = _sliding_stance(legged.standing)
    x0[0] -= 0.004
    F = legged.contact_forces(x0[None])[0]   # (4, 2): left heel, left toe, right heel, right toe
    assert np.all(F[:, 1] > 1.0)
    np.testing.assert_allclose(F[:2], F[2:], rtol=1e-9, atol=1e-9)
    hips = np.linspace(-1e-5, 1e-5, 9)
    Fs = np.array([legged.contact_forces((x0 + t * np.eye(len(x0))[2])[None])[0][:, 1] for t in hips])
    assert np.ptp(Fs, axis=0).max() < 1.0
    slope = (Fs[-1] - Fs[0]) / (hips[-1] - hips[0])
    assert np.abs(Fs - (Fs[4] + hips[:, None] * slope)).max() < 1e-3
    problem = legged.problem
    xs = ca.SX.sym("x", problem.n)
    J = np.asarray(ca.Function("j", [xs], [ca.jacobian(problem.drift(xs), xs)])(x0))
    fd = central_jacobian(lambda y: problem.eval_drift(y[None])[0], x0, 1e-6)
    rows = np.maximum(1.0, np.abs(J).max(axis=1, keepdims=True))
    assert (np.abs(J - fd) / rows).max() <= 1e-6, (np.abs(J - fd) / rows).max()


def test_clearance_term_against_pinocchio_kinematics():
    """cost(clearance) - cost(none) = w sum_k sigmoid((c - z_k) / width) (vx_k^2 + a vz_k^2),
    heights and velocities from pinocchio's frame placements and Jacobians: zero standing still,
    about w K v^2 for feet sliding at v on the ground, nothing a metre up, and (with a) the
    vertical speed of a foot coming down near the ground."""
    from periodic_ocp.problems.walker import walker_spec
    plain = build(walker_spec(clearance_weight=0.0))  # the walker's default has a clearance term of its own
    cl = Clearance(weight=0.5, height=0.03, width=0.01, vertical=2.0)
    spec = dataclasses.replace(plain.spec, cost=dataclasses.replace(plain.spec.cost, clearance=cl))
    clear = build(spec)
    robot = clear.robot
    model, data = robot.model, robot.model.createData()
    standing = plain.standing
    sliding = _sliding_stance(standing)
    up = sliding.copy()
    up[0] += 1.0
    landing = standing.copy()
    landing[0] += 0.02
    landing[9] = -0.7
    extras = []
    for x in (standing, sliding, up, landing):
        q, v = robot.configuration(x[:robot.npos]), x[robot.npos:robot.npos + model.nv]
        pin.computeJointJacobians(model, data, q)
        pin.updateFramePlacements(model, data)
        expected = 0.0
        for frame in robot.contact_frames:
            fid = model.getFrameId(frame)
            z = data.oMf[fid].translation[2]
            vx, _, vz = pin.getFrameJacobian(model, data, fid, pin.LOCAL_WORLD_ALIGNED)[:3] @ v
            expected += cl.weight / (1 + math.exp((z - cl.height) / cl.width)) * (vx ** 2 + cl.vertical * vz ** 2)
        extra = float(clear.problem.cost(x)) - float(plain.problem.cost(x))
        assert extra == pytest.approx(expected, rel=1e-9, abs=1e-12)
        extras.append(extra)
    assert extras[0] == pytest.approx(0.0, abs=1e-12)
    assert extras[1] == pytest.approx(0.5 * 4 * 1.0 ** 2, rel=0.05)   # four points on the ground at 1 m/s
    assert extras[2] < 1e-12
    assert extras[3] > 0.1


def test_the_clearance_term_measures_from_a_raised_ground():
    """The ground at 0.1 and every state raised by 0.1 with it: the clearance term is the one of
    the ground at 0 (heights from the ground, not from zero), about w K v^2 for four points
    sliding at 1 m/s on it."""
    from periodic_ocp.problems.walker import walker_spec
    cl = Clearance(weight=0.5, height=0.03, width=0.01, vertical=2.0)

    def pair(height):
        plain = build(walker_spec(clearance_weight=0.0))
        ground = dataclasses.replace(plain.spec.ground, height=height)
        plain = build(dataclasses.replace(plain.spec, ground=ground))
        clear = build(dataclasses.replace(plain.spec, cost=dataclasses.replace(plain.spec.cost, clearance=cl)))
        return plain, clear

    flat, raised = pair(0.0), pair(0.1)
    sliding = _sliding_stance(flat[0].standing)
    lifted = sliding.copy()
    lifted[0] += 0.1

    def extra(legs, x):
        return float(legs[1].problem.cost(x)) - float(legs[0].problem.cost(x))

    on_flat, on_raised = extra(flat, sliding), extra(raised, lifted)
    assert on_flat == pytest.approx(0.5 * 4 * 1.0 ** 2, rel=0.05)
    assert on_raised == pytest.approx(on_flat, rel=1e-9)


def test_the_loaded_slide_counts_a_point_above_its_share_of_the_total_load():
    """``loaded`` is a normal force above ``share`` of the cycle's mean *total* normal force (the
    weight for a walk), not of the mean force per point: with four points sharing a load of 100,
    a point at 1.5 is unloaded at the 2 % share (the threshold is 2) and one at 2.5 is loaded, and
    only the loaded node's slide counts."""
    from periodic_ocp.legged.metrics import loaded_slide
    Fn = np.array([[97.5, 0.5, 1.5, 0.5],
                   [96.5, 0.5, 0.5, 2.5]])     # total 100 at both nodes
    vx = np.array([[0.0, 1.0, 2.0, 3.0],
                   [0.0, 1.0, 2.0, 3.0]])
    slide, loaded = loaded_slide(Fn, vx, 0.1)
    assert loaded.tolist() == [[True, False, False, False], [True, False, False, True]]
    np.testing.assert_allclose(slide, [0.0, 0.0, 0.0, 0.3], atol=1e-15)


def test_the_angle_step_includes_the_planar_base_pitch_rate(walker_problem):
    """``max_angle_step`` is h times the largest angular rate, the planar base's pitch rate
    included (the base's two linear rates are not angles): a pitch rate of 200 at h = 1/80."""
    from periodic_ocp.legged.metrics import gait_metrics
    from periodic_ocp.problems.walker import legged_of
    legged = legged_of(walker_problem)
    X = np.tile(legged.standing, (walker_problem.N, 1))
    npos = legged.robot.npos
    X[:, npos] = 50.0                 # forward speed, m/s: not an angle
    X[:, npos + 2] = 200.0            # the trunk's pitch rate, rad/s
    m = gait_metrics(legged, X, walker_problem)
    assert m["max_angle_step"] == pytest.approx(200.0 * walker_problem.period / walker_problem.N)


def test_the_problem_carries_its_gait_metrics_and_solve_prints_them(biped_solved):
    """``Problem.metrics`` of a built robot is the builder's gait metrics at the cycle (what the
    command line's ``solve`` prints and puts in its JSON as ``gait``), and its summary states
    them: speed against the target, slide, penetration, peak force, each foot's duty factor and
    clearance."""
    from periodic_ocp.cli.solve import gait_text
    legged, result, _ = biped_solved
    X = np.asarray(result.means)
    gait = legged.problem.metrics(legged.problem, X, result.period)
    assert gait == legged.metrics(X, legged.problem, period=result.period)
    text = gait_text(gait, BIPED_SPEED)
    assert f"speed {gait['com_speed_mean']:.4g} (target {BIPED_SPEED:g})" in text
    assert f"penetration {gait['max_penetration_over_leg_length']:.2%} of the leg" in text
    for foot in legged.robot.contact_frames:
        assert f"{foot} duty {gait['duty_factor'][foot]:.0%}, clearance {gait['swing_clearance'][foot]:.3g}" in text
