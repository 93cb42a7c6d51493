"""The legged builder's default start (periodic_ocp.legged.gait_start): foot paths from a gait
pattern, joints by inverse kinematics, activations by inverse dynamics.

References are Pinocchio's own algorithms on example-robot-data's free-flyer model (not the
planar model the builder rebuilds) and the ring problem's drift."""

import math

import numpy as np
import pytest

pin = pytest.importorskip("pinocchio")
erd = pytest.importorskip("example_robot_data")

from periodic_ocp.errors import InputError  # noqa: E402
from periodic_ocp.legged import (Base, ContactPoint, Cost, Gait, Ground, LeggedSpec, Ranges, build,  # noqa: E402
                                 problem_module)

FEET = ("FL_FOOT", "FR_FOOT", "HL_FOOT", "HR_FOOT")
JOINTS = ("FL_HFE", "FL_KFE", "FR_HFE", "FR_KFE", "HL_HFE", "HL_KFE", "HR_HFE", "HR_KFE")
STANDING = {"FL_HFE": 0.8, "FL_KFE": -1.6, "FR_HFE": 0.8, "FR_KFE": -1.6,
            "HL_HFE": -0.8, "HL_KFE": 1.6, "HR_HFE": -0.8, "HR_KFE": 1.6}
KNEES = {"FL_KFE": (-3.0, -0.15), "FR_KFE": (-3.0, -0.15), "HL_KFE": (0.15, 3.0), "HR_KFE": (0.15, 3.0)}
SPEED, PERIOD, N = 0.4, 0.25, 40


def _spec(**fields) -> LeggedSpec:
    base = dict(name="solo8_start", robot="solo8", base=Base("planar"),
                contacts=tuple(ContactPoint(f, f) for f in FEET), ranges=Ranges(limits=KNEES, from_model=False),
                cost=Cost(speed=SPEED), mirror=(("FL_", "FR_"), ("HL_", "HR_")), standing=STANDING, N=N,
                period=PERIOD)
    base.update(fields)
    return LeggedSpec(**base)


@pytest.fixture(scope="module")
def trot():
    legged = build(_spec())
    return legged, legged.problem.initial_guess(N, PERIOD, np.random.default_rng(0))


def _feet_world(X: np.ndarray, h: float) -> np.ndarray:
    """(N, 4, 3) the feet's world positions by Pinocchio on the free-flyer model, the base at
    x = speed t, height z and pitch from the planar state."""
    model = erd.load("solo8").model
    data = model.createData()
    out = []
    for k, x in enumerate(X):
        z, pitch, joints = x[0], x[1], x[2:10]
        quat = [0.0, math.sin(pitch / 2), 0.0, math.cos(pitch / 2)]
        q = np.concatenate([[SPEED * k * h, 0.0, z], quat, joints])
        pin.framesForwardKinematics(model, data, q)
        out.append([data.oMf[model.getFrameId(f)].translation.copy() for f in FEET])
    return np.array(out)


def test_the_trot_puts_the_diagonal_pairs_down_in_turn_still_on_the_ground(trot):
    legged, X = trot
    assert X.shape == (N, legged.problem.n)
    feet = _feet_world(X, PERIOD / N)
    ground = feet[:, :, 2] < 1e-6
    # a trot: FL with HR, FR with HL, each pair down for half the stride; the ring is half a
    # stride, so FL and HR stand through it while FR and HL swing (lifting off at node 0)
    assert np.array_equal(ground[:, 0], ground[:, 3]) and np.array_equal(ground[:, 1], ground[:, 2])
    assert ground[:, 0].all() and np.flatnonzero(ground[:, 1]).tolist() == [0]
    for foot in range(4):  # a stance foot stays put in the world (to the IK's tolerance)
        down = np.flatnonzero(ground[:, foot])
        runs = np.split(down, np.flatnonzero(np.diff(down) > 1) + 1)
        for run in runs:
            assert np.ptp(feet[run, foot, 0]) < 1e-6
            assert np.abs(feet[run, foot, 2]).max() < 1e-6
    # the swing foot lifts by 15 % of the leg (the default lift) at mid-swing
    assert feet[:, :, 2].max() == pytest.approx(0.15 * legged.leg_length, rel=0.02)


def test_the_start_keeps_the_knees_bent_their_way_inside_the_ranges_and_the_base_level(trot):
    legged, X = trot
    names = legged.robot.position_names
    for joint, (lo, hi) in KNEES.items():
        column = X[:, names.index(joint)]
        assert np.all(column >= lo) and np.all(column <= hi)
        assert np.all(np.sign(column) == np.sign(STANDING[joint]))
    assert np.allclose(X[:, 0], legged.standing[0]) and np.allclose(X[:, 1], 0.0)
    assert np.allclose(X[:, legged.robot.state_names.index("vx")], SPEED)


def test_the_velocities_are_the_differences_through_the_mirror_closure(trot):
    legged, X = trot
    P = legged.robot.mirror_matrix()
    npos, h = legged.robot.npos, PERIOD / N
    after = P @ X[0]  # the state after the last node: the first one with the legs swapped
    rates = X[:, npos + 3:npos + 11]
    ahead = np.vstack([X[1:, 2:10], after[None, 2:10]])
    behind = np.vstack([(P.T @ X[-1])[None, 2:10], X[:-1, 2:10]])
    assert np.allclose(rates, (ahead - behind) / (2 * h), atol=1e-9)
    # a continuous ring: the last node's joints one step from the swapped first node's
    assert np.abs(after[2:10] - X[-1, 2:10]).max() < 10 * h * np.abs(rates).max()


def test_the_activations_and_some_stance_forces_meet_the_free_flyers_inverse_dynamics(trot):
    """Newton-Euler on example-robot-data's free-flyer model (Pinocchio's rnea, 3D, not the
    planar model): at every node, ``rnea(q, v, a) + damping v = S^T gain c + J_stance^T f`` for
    some forces f on the stance feet (x and z), with a by differences through the closure; and
    those forces carry the robot's weight. Zero activations meet it nowhere."""
    legged, X = trot
    model = erd.load("solo8").model
    data = model.createData()
    P, h, npos = legged.robot.mirror_matrix(), PERIOD / N, legged.robot.npos
    V = X[:, npos:npos + 11]
    A = (np.vstack([V[1:], (P @ X[0])[None, npos:npos + 11]])
         - np.vstack([(P.T @ X[-1])[None, npos:npos + 11], V[:-1]])) / (2 * h)
    gain, damping = 20.0, 0.5  # Actuation's defaults
    feet = _feet_world(X, h)
    weight = sum(i.mass for i in model.inertias) * 9.81

    def sagittal(vec):  # the planar (vx, vz, pitch rate, joints) as the free flyer's velocity
        return np.concatenate([[vec[0], 0.0, vec[1], 0.0, vec[2], 0.0], vec[3:]])

    normal = []
    for k in range(N):
        z, pitch = X[k, 0], X[k, 1]
        q = np.concatenate([[0.0, 0.0, z], [0.0, math.sin(pitch / 2), 0.0, math.cos(pitch / 2)], X[k, 2:10]])
        rhs = pin.rnea(model, data, q, sagittal(V[k]), sagittal(A[k]))[[0, 2, 4] + list(range(6, 14))]
        rhs[3:] += damping * V[k, 3:]
        pin.computeJointJacobians(model, data, q)
        pin.updateFramePlacements(model, data)
        down = [i for i in range(4) if feet[k, i, 2] < 1e-6]
        J = np.hstack([pin.getFrameJacobian(model, data, model.getFrameId(FEET[i]), pin.LOCAL_WORLD_ALIGNED)
                       [[0, 2]][:, [0, 2, 4] + list(range(6, 14))].T for i in down])
        for c, ok in ((X[k, npos + 11:], True), (np.zeros(8), False)):
            need = rhs - np.concatenate([np.zeros(3), gain * c])
            f = np.linalg.lstsq(J, need, rcond=None)[0]
            residual = np.abs(J @ f - need).max()
            assert (residual < 1e-6) == ok, (k, residual)
            if ok:
                normal.append(f[1::2].sum())
    # over the ring the normal forces carry the weight (the momentum is periodic)
    assert np.mean(normal) == pytest.approx(weight, rel=0.02)


def test_a_biped_walk_alternates_the_legs_and_a_bound_needs_a_ring_of_one_stride():
    legged = build(_spec(gait=Gait("bound"), mirror=()))
    X = legged.problem.initial_guess(N, PERIOD, np.random.default_rng(0))
    feet = _feet_world(X, PERIOD / N)
    ground = feet[:, :, 2] < 1e-6
    assert np.array_equal(ground[:, 0], ground[:, 1]) and np.array_equal(ground[:, 2], ground[:, 3])
    assert not np.array_equal(ground[:, 0], ground[:, 2])
    with pytest.raises(InputError) as err:
        build(_spec(gait=Gait("bound"))).problem.initial_guess(N, PERIOD, np.random.default_rng(0))
    assert err.value.field == "gait" and "mirror=()" in str(err.value)


@pytest.mark.parametrize("gait, field, words", [
    (Gait(phases={"NO_FOOT": 0.0}), "gait.phases", ["NO_FOOT", "FL_FOOT"]),
    (Gait("run"), "gait.pattern", ["4 legs", "trot"]),
    (Gait(phases={"FL_FOOT": 0.0, "FR_FOOT": 0.5, "HL_FOOT": 0.5}), "gait.phases", ["HR_FOOT"]),
])
def test_a_gait_that_does_not_fit_the_robot_is_refused_by_name(gait, field, words):
    with pytest.raises(InputError) as err:
        build(_spec(gait=gait)).problem.initial_guess(N, PERIOD, np.random.default_rng(0))
    assert err.value.field == field
    for word in words:
        assert word in str(err.value)


def test_a_step_out_of_the_legs_reach_is_refused_naming_the_step():
    legged = build(_spec(cost=Cost(speed=2.5)))  # a 0.62 m step for a 0.22 m leg
    with pytest.raises(InputError) as err:
        legged.problem.initial_guess(N, PERIOD, np.random.default_rng(0))
    assert err.value.field == "gait" and "reach" in str(err.value) and "0.625 m" in str(err.value)


def test_gait_fields_are_checked_when_made():
    for kwargs, field in ((dict(duty=1.0), "gait.duty"), (dict(lift=-0.1), "gait.lift"),
                          (dict(pattern="gallop"), "gait.pattern"), (dict(phases={"a": 1.0}), "gait.phases['a']")):
        with pytest.raises(InputError) as err:
            Gait(**kwargs)
        assert err.value.field == field


def test_problem_module_records_only_the_arguments_given():
    make_problem, solve_plan = problem_module(_spec())
    assert make_problem().params == {}
    problem = make_problem(speed=0.3)
    assert problem.params == {"speed": 0.3} and problem.theta[0] == 0.3
    plan = solve_plan()
    assert plan.factory is make_problem and plan.recipe[-1].label.startswith("noise floor")
    with pytest.raises(InputError) as err:
        make_problem(contact_s=-1.0)
    assert err.value.field == "contact_s"


def test_a_ground_of_its_own_height_carries_the_stance_feet():
    legged = build(_spec(ground=Ground(height=0.05)))
    X = legged.problem.initial_guess(N, PERIOD, np.random.default_rng(0))
    feet = _feet_world(X, PERIOD / N)
    assert feet[:, :, 2].min() == pytest.approx(0.05, abs=1e-6)


def test_the_walk_sets_the_feet_down_hind_left_front_left_hind_right_front_right():
    legged = build(_spec(gait=Gait("walk"), mirror=()))  # one ring, one stride
    X = legged.problem.initial_guess(N, PERIOD, np.random.default_rng(0))
    ground = _feet_world(X, PERIOD / N)[:, :, 2] < 1e-6
    assert np.allclose(ground.mean(axis=0), 0.75, atol=1.5 / N)  # the walk's duty factor
    touchdown = {FEET[i]: [k for k in range(N) if ground[k, i] and not ground[k - 1, i]] for i in range(4)}
    assert touchdown == {"HL_FOOT": [0], "FL_FOOT": [N // 4], "HR_FOOT": [N // 2], "FR_FOOT": [3 * N // 4]}


def test_a_joint_range_the_path_needs_to_leave_makes_the_start_out_of_reach():
    """The IK stays inside the ranges: with the front hips fenced near standing, the feet cannot
    follow a 10 cm step (an IK that left the range would reach it)."""
    limits = dict(KNEES, FL_HFE=(0.75, 0.85), FR_HFE=(0.75, 0.85))
    legged = build(_spec(ranges=Ranges(limits=limits, from_model=False)))
    with pytest.raises(InputError) as err:
        legged.problem.initial_guess(N, PERIOD, np.random.default_rng(0))
    assert err.value.field == "gait" and "reach" in str(err.value)


def test_a_standing_height_target_is_the_frames_height_in_the_standing_pose():
    """Pinocchio on the free-flyer model: the base at the height that puts the lowest foot on the
    ground in the standing pose."""
    from periodic_ocp.legged import Height
    legged = build(_spec(cost=Cost(speed=SPEED, height=Height("base_link", weight=1.0, target="standing"))))
    model = erd.load("solo8").model
    data = model.createData()
    q = np.concatenate([[0, 0, 0, 0, 0, 0, 1], [STANDING[j] for j in JOINTS]])
    pin.framesForwardKinematics(model, data, q)
    lowest = min(data.oMf[model.getFrameId(f)].translation[2] for f in FEET)
    base = data.oMf[model.getFrameId("base_link")].translation[2]
    assert legged.spec.cost.height.target == pytest.approx(base - lowest, abs=1e-12)
    with pytest.raises(InputError) as err:
        Height("base_link", target="sitting")
    assert err.value.field == "cost.height.target" and "'standing'" in str(err.value)


def test_the_duty_factor_is_over_a_stride_the_ring_and_its_mirror_image(trot):
    """A mirror ring is half a stride: a foot's duty factor is its loaded share of the ring and of
    its mirror image's (the foot it becomes in the next ring)."""
    legged, X = trot
    gait = legged.metrics(X)
    loaded = gait["loaded_fraction"]
    for a, b in (("FL_FOOT", "FR_FOOT"), ("HL_FOOT", "HR_FOOT")):
        for foot in (a, b):
            assert gait["duty_factor"][foot] == pytest.approx((loaded[a] + loaded[b]) / 2, abs=1e-12)
    assert 0.3 < gait["duty_factor"]["FL_FOOT"] < 0.7 and loaded["FL_FOOT"] > 0.9  # the start: duty 0.5
    lift = gait["max_lift"]
    for a, b in (("FL_FOOT", "FR_FOOT"), ("HL_FOOT", "HR_FOOT")):  # the stride's highest: either ring's
        assert gait["swing_clearance"][a] == pytest.approx(max(lift[a], lift[b]), abs=1e-12)
    assert gait["swing_clearance"]["FL_FOOT"] == pytest.approx(0.15 * legged.leg_length, rel=0.02)
