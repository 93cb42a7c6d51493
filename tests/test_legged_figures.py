"""The figures of a legged result (periodic_ocp.legged.figures, ``periodic-ocp plot``), the
convergence of every recipe stage, the controls by name, and the gait in ``simulate --json``:
on the stored Solo-8 result of notebooks/legged_figures.ipynb (nothing is solved)."""

import dataclasses
from pathlib import Path

import numpy as np
import pytest
from conftest import one_json, run_cli

pin = pytest.importorskip("pinocchio")
pytest.importorskip("example_robot_data")
matplotlib = pytest.importorskip("matplotlib")
matplotlib.use("Agg")

from periodic_ocp import RingResult, load_problem  # noqa: E402
from periodic_ocp.errors import ResultFileError  # noqa: E402
from periodic_ocp.legged import Legged  # noqa: E402
from periodic_ocp.legged import figures  # noqa: E402
from periodic_ocp.legged.metrics import kinematics  # noqa: E402
from periodic_ocp.plotting import control_names, plot_controls, plot_convergence  # noqa: E402
from periodic_ocp.results.provenance import problem_for_result  # noqa: E402
from periodic_ocp.results.status import Status  # noqa: E402

SOLO = Path(__file__).resolve().parent.parent / "notebooks" / "data" / "solo8_result.npz"
LEGS = ("FL", "FR", "HL", "HR")
JOINTS = tuple(f"{leg}_{j}" for leg in LEGS for j in ("HFE", "KFE"))
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def result():
    return RingResult.load(SOLO)


@pytest.fixture(scope="module")
def problem(result):
    return problem_for_result(result)


@pytest.fixture(scope="module")
def legged(problem):
    return figures.legged_of(problem)


@pytest.fixture
def fig():
    import matplotlib.pyplot as plt
    f = plt.figure(figsize=(9, 9))
    yield f
    plt.close(f)


def _drawn_figures(monkeypatch):
    """The figures that are closed, kept to look at."""
    import matplotlib.pyplot as plt
    kept, close = [], plt.close
    monkeypatch.setattr(plt, "close", lambda f: (kept.append(f), close(f)))
    return kept


def _fast_gif(monkeypatch):
    """A GIF written without rendering its frames (they cost seconds)."""
    from matplotlib import animation
    monkeypatch.setattr(animation.PillowWriter, "grab_frame", lambda self: None)
    monkeypatch.setattr(animation.PillowWriter, "finish", lambda self: Path(self.outfile).write_bytes(b"GIF89a"))


def test_the_legged_of_a_problem_is_the_builders(problem, legged):
    assert isinstance(legged, Legged)
    assert legged.robot.contact_frames == tuple(f"{leg}_FOOT" for leg in LEGS)
    assert legged.problem.state_names == problem.state_names
    assert figures.legged_of(load_problem("oscillator")) is None


def test_the_strip_has_axes_in_metres_the_ground_and_legs_in_its_legend(legged, result, problem, tmp_path,
                                                                        monkeypatch):
    kept = _drawn_figures(monkeypatch)
    png = tmp_path / "strip.png"
    legged.draw(result.means, png=png, frames=4, problem=problem, period=result.period)
    assert png.read_bytes()[:8] == PNG_MAGIC
    (strip,) = kept
    panels = [ax for ax in strip.axes if ax.lines]
    assert len(panels) == 4
    for ax in panels:
        assert ax.get_xlabel() == "x (m), forward" and ax.get_ylabel() == "z (m), up"
        ground = [line for line in ax.lines if np.all(np.asarray(line.get_ydata()) == legged.spec.ground.height)]
        assert ground, "no ground line"
        lo, hi = ax.get_ylim()
        assert lo < legged.spec.ground.height < hi
    (legend,) = strip.legends
    labels = [t.get_text() for t in legend.get_texts()]
    assert labels[:4] == [f"{leg} leg ({leg}_FOOT)" for leg in LEGS]
    assert not any("HFE" in label for label in labels)
    assert "contact force" in labels[-1] and "body weight" in labels[-1]
    # the panels' clock runs over two rings of the result's period
    assert panels[-1].get_title() == f"t = {(2 * result.N - 1) * result.h:.3f} s"


def test_the_feet_figure_draws_heights_in_mm_and_forces_in_weights_and_newtons(legged, result, problem, fig):
    axes = figures.plot_feet(fig, legged, result, problem)
    t, X = figures.stride(legged, result)
    assert len(t) == 2 * result.N + 1 and np.allclose(X[-1], X[0])  # a mirrored stride closes
    height = (kinematics(legged, X)["z"] - legged.spec.ground.height) * 1e3
    F = legged.contact_forces(X, problem) / legged.weight
    assert "(mm)" in axes[0].get_ylabel()
    assert "body weights" in axes[2].get_ylabel() and "body weights" in axes[3].get_ylabel()
    for ax, expect in ((axes[0], height), (axes[2], F[:, :, 1]), (axes[3], F[:, :, 0])):
        lines = [line for line in ax.lines if len(line.get_xdata()) == len(t)]
        assert len(lines) == 4
        for j, line in enumerate(lines):
            np.testing.assert_allclose(line.get_ydata(), expect[:, j], rtol=0, atol=1e-12)
    assert [t_.get_text() for t_ in axes[0].get_legend().get_texts()] == list(legged.robot.contact_frames)
    newtons = [c for c in axes[2].child_axes if c.get_ylabel() == "N"]
    assert newtons, "no axis in newtons"
    assert [t_.get_text() for t_ in axes[1].get_yticklabels()] == list(legged.robot.contact_frames)


def test_the_joints_figure_draws_angles_and_torques_by_joint_name(legged, result, fig):
    axes = figures.plot_joints(fig, legged, result)
    t, X = figures.stride(legged, result)
    assert axes[0].get_ylabel() == "joint angle (rad)" and "N m" in axes[1].get_ylabel()
    for ax in axes:
        assert [t_.get_text() for t_ in ax.get_legend().get_texts()] == list(JOINTS)
    first = legged.robot.npos - len(JOINTS)
    for j, line in enumerate(axes[0].lines[:8]):
        np.testing.assert_array_equal(line.get_ydata(), X[:, first + j])
    activations = X[:, -8:]
    for k, line in enumerate(line for line in axes[1].lines if len(line.get_xdata()) == len(t)):
        np.testing.assert_allclose(line.get_ydata(), 2.5 * activations[:, k], rtol=1e-15)  # solo8's gain 2.5 N m


def test_the_control_gains_are_the_activations_law(legged, result, problem):
    """An activation c' = (u - c) / tau: the law's control is u = c + tau ((K - I) d / h + ...), so
    du / dx is tau (K - I) / h on the activation's row plus 1 on its own column."""
    L = figures.control_gains(problem, result)
    K, tau, h = result.gains, 0.025, result.h
    act = np.arange(result.n - 8, result.n)
    expected = tau / h * (K - np.eye(result.n))[:, act, :]
    expected[:, np.arange(8), act] += 1.0
    np.testing.assert_allclose(L, expected, rtol=1e-5, atol=1e-6 * np.abs(expected).max())


def test_the_gains_figure_has_a_row_per_actuated_joint(legged, result, problem):
    import matplotlib.pyplot as plt
    f = plt.figure(figsize=(15, 5.5))
    try:
        axes = figures.plot_gains(f, legged, result, problem)
        (image,) = axes[0].get_images()
        groups = figures.gain_groups(legged)
        assert image.get_array().shape == (8, len(groups))
        assert [t.get_text() for t in axes[0].get_yticklabels()] == list(JOINTS)
        assert [t.get_text() for t in axes[0].get_xticklabels()] == [label for label, _ in groups]
        assert [label for label, _ in groups][:2] == ["base pose", "base velocity"]
        assert sorted(np.concatenate([idx for _, idx in groups]).tolist()) == list(range(result.n))
        assert len(axes[1].lines) == len(axes[2].lines) == 8 + 1  # a line per joint, and zero
        assert len(axes[0].texts) == 8 * len(groups)  # each cell's value written in it
        ungained = figures.plot_gains(plt.figure(), legged, dataclasses.replace(result, gains_riccati=None), problem)
        assert "no gains" in ungained[0].texts[0].get_text()
    finally:
        plt.close("all")


def test_the_result_file_keeps_every_recipe_stage(result, tmp_path):
    assert [st["stage"] for st in result.recipe] == [f"contact s = {s}, Ipopt" for s in ("3", "1.73", "1", "0.55", "0.3")] \
        + ["noise floor 1e-6, Newton"]
    assert [st["backend"] for st in result.recipe] == ["ipopt"] * 5 + ["newton"]
    assert result.recipe[-1]["history"] == result.history  # the last stage's is the result's own
    assert all(len(st["history"]) >= st["iterations"] for st in result.recipe)
    again = RingResult.load(result.save(tmp_path / "again.npz"))
    for a, b in zip(again.recipe, result.recipe, strict=True):
        assert {k: v for k, v in a.items() if k != "history"} == {k: v for k, v in b.items() if k != "history"}
        assert [list(h) for h in a["history"]] == [list(h) for h in b["history"]]
        np.testing.assert_array_equal([list(h.values()) for h in a["history"]],
                                      [list(h.values()) for h in b["history"]])  # NaN where Ipopt has no step
    plain = RingResult.load(dataclasses.replace(result, recipe=()).save(tmp_path / "plain.npz"))
    assert plain.recipe == () and plain.stage_histories() == [("solo8", "converged", result.history)]


def test_a_recipe_whose_rows_do_not_match_its_history_is_refused(result, tmp_path):
    import json
    path = result.save(tmp_path / "r.npz")
    with np.load(path, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    from periodic_ocp.results.file_format import _digest, metadata_digest  # noqa: PLC2701 -- a forger's tools
    meta = json.loads(str(arrays["metadata"]))
    meta["recipe"][0]["history_rows"] += 1
    meta.pop("metadata_sha256")
    meta["metadata_sha256"] = metadata_digest(meta)
    arrays["metadata"] = np.array(json.dumps(meta))
    assert meta["checksums"]["recipe_history"] == _digest(arrays["recipe_history"])
    with open(tmp_path / "forged.npz", "wb") as fh:
        np.savez(fh, **arrays)
    with pytest.raises(ResultFileError, match="recipe_history"):
        RingResult.load(tmp_path / "forged.npz")


def test_the_convergence_figure_marks_every_stage_and_says_not_converged_when_not(result):
    import matplotlib.pyplot as plt
    ax = plot_convergence(result, ax=plt.figure(figsize=(9, 4.5)).add_subplot())
    spans = [p for p in ax.patches if p.get_label().startswith("_stage")]
    assert [p.get_label() for p in spans] == [f"_stage {k}" for k in range(1, 7)]
    lines = [line for line in ax.lines if len(line.get_xdata())]
    # every iteration of every stage is drawn, one after another
    total = sum(len(st["history"]) for st in result.recipe)
    assert max(line.get_xdata().max() for line in lines) == total
    listing = [t.get_text() for t in ax.texts if t.get_text().startswith("stages:")][0]
    for k, st in enumerate(result.recipe):
        assert f"{k + 1}. {st['stage']}: converged, {st['iterations']} it." in listing
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    assert "dual infeasibility (Ipopt)" in labels and "max |gradient| (Newton)" in labels
    assert ax.get_title().startswith("solo8: converged, 96 iterations over 6 stages")  # as solve counted them
    failed = dataclasses.replace(result, status=Status.MAX_ITERATIONS, message="too many")
    title = plot_convergence(failed, ax=plt.figure().add_subplot()).get_title()
    assert "NOT converged (max_iterations)" in title and ": converged" not in title
    plt.close("all")


def test_the_controls_are_named_by_the_states_they_drive(result, problem):
    import matplotlib.pyplot as plt
    names = control_names(problem, result.means[0])
    assert names == tuple(f"c_{j}" for j in JOINTS)
    assert control_names(load_problem("oscillator")) == ("x2",)
    ax = plot_controls(result, ax=plt.figure().add_subplot(), names=names)
    assert [t.get_text() for t in ax.get_legend().get_texts()] == list(names)
    plt.close("all")


def test_plot_of_a_legged_result_writes_the_robots_figures(result, tmp_path, monkeypatch):
    _fast_gif(monkeypatch)
    path = tmp_path / "solo.npz"
    path.write_bytes(SOLO.read_bytes())
    proc = run_cli("plot", path, "--out-dir", tmp_path / "figs", "--json")
    assert proc.returncode == 0, proc.stderr
    listed = one_json(proc)["figures"]
    expected = [str(tmp_path / "figs" / f"solo_{name}") for name in figures.LEGGED_FIGURES]
    assert listed == expected
    assert sorted(p.name for p in (tmp_path / "figs").iterdir()) == sorted(Path(p).name for p in expected)
    for p in listed:
        assert Path(p).read_bytes()[:6] in (PNG_MAGIC[:6], b"GIF89a"), p


def test_simulate_prints_the_cycles_gait_and_puts_it_in_its_json(result, problem, tmp_path):
    path = tmp_path / "solo.npz"
    path.write_bytes(SOLO.read_bytes())
    args = ("simulate", path, "--steps", "4", "--rollouts", "1", "--policy", "clock", "--noise-scale", "0")
    proc = run_cli(*args, "--json")
    assert proc.returncode == 0, proc.stderr
    gait = one_json(proc)["gait"]
    expected = problem.metrics(problem, result.means, result.period)
    assert set(gait) == set(expected)
    assert gait["com_speed_mean"] == pytest.approx(expected["com_speed_mean"], rel=1e-12)
    assert gait["worst_loaded_slide_over_step"] == pytest.approx(0.0313, abs=5e-4)
    text = run_cli(*args).stdout
    assert "gait of the ring's mean cycle" in text and "worst loaded slide 3.13% of the step" in text
