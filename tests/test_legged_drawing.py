"""periodic_ocp.legged.drawing: the generic stick figure against the hand-written walker's
drawing and closed-form kinematics, the unfolding, the files written, and a fixed base."""

import os

import numpy as np
import pytest

pin = pytest.importorskip("pinocchio")

from periodic_ocp.errors import InputError  # noqa: E402
from periodic_ocp.legged import Actuation, Base, ContactPoint, Cost, Ground, Height, LeggedSpec, Ranges, build  # noqa: E402
from periodic_ocp.legged import drawing  # noqa: E402

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
SOLO_FEET = ("FL_FOOT", "FR_FOOT", "HL_FOOT", "HR_FOOT")


@pytest.fixture(scope="module")
def walker():
    from periodic_ocp.problems import walker
    return walker


@pytest.fixture(scope="module")
def walker_legged(walker):
    from periodic_ocp.problems.walker import model as wm
    spec = LeggedSpec(
        name="walker", robot=wm.build_model(),
        contacts=tuple(ContactPoint(f, f) for f in walker.CONTACT_FRAMES),
        actuation=Actuation(gain=20.0, tau=0.025, damping=0.5, sigma=3.0),
        ground=Ground(friction=1.0, smoothing=0.3, friction_smoothing=0.02),
        ranges=Ranges(limits={f"{leg}_{j}": walker.JOINT_RANGES[j] for leg in ("left", "right")
                              for j in ("hip", "knee", "ankle")}),
        cost=Cost(speed=2.0, height=Height("trunk_tip", 0.1, cap=6.25, width=0.1), effort=0.01),
        mirror=(("left_", "right_"),), N=80, period=1.0)
    return build(spec)


@pytest.fixture(scope="module")
def X(walker):
    return walker.gait_guess(80, 1.0, 2.0)


@pytest.fixture(scope="module")
def solo():
    pytest.importorskip("example_robot_data")
    spec = LeggedSpec(name="solo8_fixed", robot="solo8", contacts=tuple(ContactPoint(f, f) for f in SOLO_FEET),
                      base=Base(kind="fixed", height=5.0), cost=Cost(speed_weight=0.0, height=None), N=10)
    return build(spec)


def _swap_by_name(names, X):
    """X with every left_* column and its right_* twin exchanged, by the state's names."""
    out = X.copy()
    for i, name in enumerate(names):
        for a, b in (("left_", "right_"), ("right_", "left_")):
            if a in name:
                out[:, names.index(name.replace(a, b))] = X[:, i]
    return out


def test_unfold_mirrors_each_next_ring(walker_legged, walker, X):
    U = drawing.unfold(walker_legged, X, 3)
    assert U.shape == (240, X.shape[1])
    names = list(walker_legged.robot.state_names)
    np.testing.assert_array_equal(U[:80], X)
    np.testing.assert_array_equal(U[80:160], _swap_by_name(names, X))
    np.testing.assert_array_equal(U[160:], X)  # swapping twice is no swap
    assert not np.allclose(U[80:160], X)
    np.testing.assert_array_equal(drawing.unfold(walker_legged, X, 2), walker.unfold(X, 2))
    np.testing.assert_array_equal(drawing.unfold(walker_legged, X, 1), X)
    for bad in (0, 1.5, True):
        with pytest.raises(InputError) as e:
            drawing.unfold(walker_legged, X, bad)
        assert e.value.field == "cycles"
    with pytest.raises(InputError) as e:
        drawing.unfold(walker_legged, X[:, :-1])
    assert e.value.field == "X"


def _walker_closed_form(X, period):
    """The walker's points from its geometry (model.py: trunk 2 up, thigh and shin 2 down, the
    foot 1 forward, heel 0.25 behind and toe 0.75 in front of the ankle; RY turns +z to +x),
    with no pinocchio: the independent reference."""
    h = period / len(X)
    x = np.concatenate([[0.0], np.cumsum(X[:-1, 8]) * h])
    z, pitch = X[:, 0], X[:, 1]
    down = lambda a: np.stack([-np.sin(a), -np.cos(a)], axis=1)  # noqa: E731
    hip = np.stack([x, z], axis=1)
    out = {"base": hip, "trunk_tip": hip + 2 * np.stack([np.sin(pitch), np.cos(pitch)], axis=1)}
    for leg, k in (("left", 2), ("right", 5)):
        a1 = pitch + X[:, k]
        a2 = a1 + X[:, k + 1]
        a3 = a2 + X[:, k + 2]
        knee = hip + 2 * down(a1)
        ankle = knee + 2 * down(a2)
        forward = np.stack([np.cos(a3), -np.sin(a3)], axis=1)
        out.update({f"{leg}_hip": hip, f"{leg}_knee": knee, f"{leg}_ankle": ankle,
                    f"{leg}_heel": ankle - 0.25 * forward, f"{leg}_toe": ankle + 0.75 * forward})
    return out


@pytest.mark.parametrize("noise", [0.0, 0.2])
def test_stick_points_are_the_walkers(walker_legged, walker, X, noise):
    # the guess moves at a constant speed: the noise makes vx vary, so that the integration's
    # every index counts
    X = X + noise * np.random.default_rng(2).standard_normal(X.shape)
    U = drawing.unfold(walker_legged, X, 2)
    assert walker_legged.robot.position_names[:5] == ("z", "pitch", "left_hip", "left_knee", "left_ankle")
    assert walker_legged.robot.velocity_names[0] == "vx"
    pts = drawing.stick_points(walker_legged, U, 2.0)
    assert set(pts) == {"base", "trunk_tip"} | {f"{leg}_{p}" for leg in ("left", "right")
                                                for p in ("hip", "knee", "ankle", "heel", "toe")}
    assert all(v.shape == (160, 2) for v in pts.values())
    ref = _walker_closed_form(U, 2.0)
    for key in pts:
        np.testing.assert_allclose(pts[key], ref[key], rtol=0, atol=1e-12, err_msg=key)
    old = walker.stick_points(walker.unfold(X, 2), 2.0)
    old["base"] = old.pop("hip")
    old["left_hip"] = old["right_hip"] = old["base"]
    for key in pts:
        np.testing.assert_allclose(pts[key], old[key], rtol=0, atol=1e-12, err_msg=key)
    # the forward position: 0 first, then h times the speeds before, h = period / K
    assert pts["base"][0, 0] == 0.0
    np.testing.assert_allclose(pts["base"][1:, 0], np.cumsum(U[:-1, 8]) * (2.0 / 160), rtol=0, atol=1e-12)


def test_segments_follow_the_tree_one_colour_per_leg(walker_legged):
    lines, chains = drawing._segments(walker_legged)
    pairs = {(a, b): c for a, b, c, _ in lines}
    for leg in ("left", "right"):
        assert (f"{leg}_hip", f"{leg}_knee") in pairs and (f"{leg}_knee", f"{leg}_ankle") in pairs
        assert ("base", f"{leg}_hip") in pairs and (f"{leg}_ankle", f"{leg}_heel") in pairs
        assert (f"{leg}_heel", f"{leg}_toe") in pairs  # the sole
        assert len({c for (a, b), c in pairs.items() if leg in b}) == 1
    assert pairs[("base", "trunk_tip")] == "k"
    # the legend names the legs and the contact points they carry, not their first joints
    assert [leg.label for leg in chains] == ["left leg (left_heel, left_toe)", "right leg (right_heel, right_toe)"]
    assert [leg.root for leg in chains] == ["left_hip", "right_hip"]
    assert chains[0].colour != chains[1].colour
    assert {pairs[("left_hip", "left_knee")], pairs[("right_hip", "right_knee")]} == {c.colour for c in chains}


def test_draw_gait_writes_a_png_strip_and_an_animated_gif(walker_legged, X, tmp_path):
    png, gif = tmp_path / "gait.png", tmp_path / "gait.gif"
    # a coarse ring keeps the GIF short; the drawing does not care how fine the ring is
    Xc = X[::16]
    written = drawing.draw_gait(walker_legged, Xc, png=png, gif=gif, frames=5, problem=walker_legged.problem)
    assert written == [str(png), str(gif)]
    assert png.read_bytes()[:8] == PNG_MAGIC and png.stat().st_size > 1000
    assert gif.read_bytes()[:6] == b"GIF89a"
    assert sorted(os.listdir(tmp_path)) == ["gait.gif", "gait.png"]  # no temporary file left
    Image = pytest.importorskip("PIL.Image")
    with Image.open(gif) as im:
        assert im.n_frames == 10
    with Image.open(png) as im:  # five snapshots: two rows of panels
        width, height = im.size
        assert width > 1000 and 500 < height < width
    assert drawing.draw_gait(walker_legged, Xc) == []


def _drawn_figures(monkeypatch):
    """The figures draw_gait closes, kept to look at."""
    import matplotlib.pyplot as plt
    kept, close = [], plt.close
    monkeypatch.setattr(plt, "close", lambda fig: (kept.append(fig), close(fig)))
    return kept


def test_the_strip_draws_the_points_and_the_forces(walker_legged, X, tmp_path, monkeypatch):
    from matplotlib.quiver import Quiver
    kept = _drawn_figures(monkeypatch)
    drawing.draw_gait(walker_legged, X, png=tmp_path / "a.png", frames=3, problem=walker_legged.problem,
                      force_scale=123.0)
    drawing.draw_gait(walker_legged, X, png=tmp_path / "b.png", frames=3)
    drawing.draw_gait(walker_legged, X, png=tmp_path / "c.png", frames=3, problem=walker_legged.problem)
    U = drawing.unfold(walker_legged, X, 2)
    pts = drawing.stick_points(walker_legged, U, 2.0)
    F = walker_legged.contact_forces(U, walker_legged.problem)
    feet = walker_legged.robot.contact_frames
    # one axes per snapshot (and one left blank in the row)
    panels, plain = [ax for ax in kept[0].axes if ax.lines], [ax for ax in kept[1].axes if ax.lines]
    assert len(panels) == len(plain) == 3
    arrows = [c for ax in panels for c in ax.collections if isinstance(c, Quiver)]
    assert len(arrows) == 3 and not [c for ax in plain for c in ax.collections if isinstance(c, Quiver)]
    trunks = [line for ax in panels for line in ax.lines if line.get_linewidth() == 3.0 and line.get_color() == "k"]
    for arrow, trunk, k in zip(arrows, trunks, (0, 79, 159)):
        np.testing.assert_allclose(arrow.get_offsets(), [pts[c][k] for c in feet], atol=1e-12)
        expected = np.where(np.hypot(*F[k].T)[:, None] < 0.02 * walker_legged.weight, 0.0, F[k] / 123.0)
        np.testing.assert_allclose(np.column_stack([arrow.U, arrow.V]), expected, atol=1e-12)
        np.testing.assert_allclose(np.column_stack(trunk.get_data()), [pts["base"][k], pts["trunk_tip"][k]])
    assert any(np.hypot(a.U, a.V).max() > 0 for a in arrows)
    assert any((np.hypot(*F[k].T) < 0.02 * walker_legged.weight).any() for k in (0, 79, 159))
    # the default scale is the weight per quarter leg length: the walker's (legs 4) weight per unit
    assert walker_legged.leg_length == pytest.approx(4.0)
    default = [c for ax in kept[2].axes for c in ax.collections if isinstance(c, Quiver)]
    for a, b in zip(default, arrows):
        np.testing.assert_allclose(np.column_stack([a.U, a.V]) * walker_legged.weight,
                                   np.column_stack([b.U, b.V]) * 123.0, rtol=1e-9, atol=1e-9)


def test_gif_frames_are_subsampled_to_about_120(walker_legged, X, tmp_path, monkeypatch):
    from matplotlib import animation
    titles = []

    def counting(self):  # the frame's title, without rendering it
        titles.append(self.fig.axes[0].get_title())
    monkeypatch.setattr(animation.PillowWriter, "grab_frame", counting)
    monkeypatch.setattr(animation.PillowWriter, "finish", lambda self: open(self.outfile, "wb").close())
    h = 1.0 / 80
    for cycles, stride in ((1, 1), (2, 2), (3, 2)):  # one frame per node, or every other one past 120
        titles.clear()
        drawing.draw_gait(walker_legged, X, gif=tmp_path / "a.gif", cycles=cycles)
        assert titles == [f"walker: t = {k * h:.3f} s" for k in range(0, 80 * cycles, stride)]


@pytest.mark.parametrize("field", ["png", "gif"])
def test_a_missing_directory_is_refused_before_anything_is_drawn(walker_legged, X, tmp_path, field):
    paths = {"png": tmp_path / "strip.png", "gif": tmp_path / "anim.gif"}
    paths[field] = tmp_path / "missing" / f"out.{field}"
    with pytest.raises(InputError) as e:
        drawing.draw_gait(walker_legged, X, **paths)
    assert e.value.field == field and "does not exist" in str(e.value) and "missing" in str(e.value)
    assert os.listdir(tmp_path) == []


def test_a_failed_write_leaves_the_old_file_and_no_temporary(walker_legged, X, tmp_path, monkeypatch):
    gif = tmp_path / "anim.gif"
    gif.write_bytes(b"old")
    from matplotlib import animation

    def broken(self):
        raise RuntimeError("disk full")
    monkeypatch.setattr(animation.PillowWriter, "finish", broken)
    with pytest.raises(RuntimeError, match="disk full"):
        drawing.draw_gait(walker_legged, X[::40], gif=gif)
    assert gif.read_bytes() == b"old"
    assert os.listdir(tmp_path) == ["anim.gif"]


def test_fixed_base_points_are_pinocchios_and_do_not_move(solo, tmp_path):
    import example_robot_data as erd
    robot = solo.robot
    assert robot.nb == 0 and robot.contact_frames == SOLO_FEET
    rng = np.random.default_rng(1)
    Y = rng.normal(size=(6, len(robot.state_names)))
    Y[:, robot.npos] = 3.0  # a speed that a planar base would integrate
    pts = drawing.stick_points(solo, Y, 1.0)
    np.testing.assert_array_equal(drawing.unfold(solo, Y, 3), np.vstack([Y, Y, Y]))  # no mirror: repeats
    assert set(pts) == {"base", solo.fall_frame} | set(robot.joint_names) | set(SOLO_FEET)
    np.testing.assert_array_equal(pts["base"], np.tile([0.0, 5.0], (6, 1)))
    full = erd.load("solo8").model  # the free flyer held at (0, 0, 5), upright: the reference
    model, data, fdata = robot.model, robot.model.createData(), full.createData()
    for k in range(6):
        q = Y[k, :robot.npos]
        pin.framesForwardKinematics(model, data, q)
        pin.framesForwardKinematics(full, fdata, np.concatenate([[0, 0, 5, 0, 0, 0, 1], q]))
        for name in robot.joint_names:
            np.testing.assert_allclose(pts[name][k], data.oMi[model.getJointId(name)].translation[[0, 2]],
                                       rtol=0, atol=1e-12)
            np.testing.assert_allclose(pts[name][k], fdata.oMi[full.getJointId(name)].translation[[0, 2]],
                                       rtol=0, atol=1e-12)
        for name in SOLO_FEET:
            np.testing.assert_allclose(pts[name][k], fdata.oMf[full.getFrameId(name)].translation[[0, 2]],
                                       rtol=0, atol=1e-12)
    png = tmp_path / "solo.png"
    assert drawing.draw_gait(solo, Y, png=png, frames=3, cycles=1) == [str(png)]
    assert png.read_bytes()[:8] == PNG_MAGIC
    lines, chains = drawing._segments(solo)
    assert [leg.name for leg in chains] == ["FL", "FR", "HL", "HR"]
    assert [leg.label for leg in chains] == [f"{leg} leg ({leg}_FOOT)" for leg in ("FL", "FR", "HL", "HR")]
    assert [leg.joints for leg in chains] == [(f"{leg}_HFE", f"{leg}_KFE") for leg in ("FL", "FR", "HL", "HR")]
    assert ("base", "FL_HFE") in {(a, b) for a, b, _, _ in lines}


def test_legged_draw_is_draw_gait(walker_legged, X, tmp_path):
    png = tmp_path / "via_method.png"
    assert walker_legged.draw(X, png=png, frames=2) == [str(png)]
    assert png.read_bytes()[:8] == PNG_MAGIC
    for field, value in (("frames", 0), ("force_scale", -1.0)):
        with pytest.raises(InputError) as e:
            drawing.draw_gait(walker_legged, X, png=png, problem=walker_legged.problem, **{field: value})
        assert e.value.field == field
