"""A user's legged spec file by path, from the command line: a recipe stage that runs out of
iterations stops the recipe and is named (exit 1), a start out of the legs' reach is refused
naming the gait (exit 2), and a result round-trips through simulate and plot (issue 31).

The robot is tests/test_legged.py's biped (a URDF written here), solved in CasADi's virtual
machine (no compile: seconds)."""

import textwrap

import pytest

pytest.importorskip("pinocchio")

from conftest import one_json, run_cli  # noqa: E402
from test_legged import BIPED_URDF  # noqa: E402

SPEC_FILE = textwrap.dedent('''
    from pathlib import Path

    from periodic_ocp.legged import (Base, ContactPoint, Cost, Gait, Ground, Height, LeggedSpec,
                                     problem_module)

    SPEC = LeggedSpec(
        name="my_biped", robot=str(Path(__file__).with_name("biped.urdf")), base=Base("planar"),
        contacts=(ContactPoint("left_foot", "left_foot_link"), ContactPoint("right_foot", "right_foot_link")),
        ground=Ground(compliance=0.0),
        cost=Cost(speed=0.3, speed_weight=10.0, height=Height("torso", weight=10.0, target="standing"),
                  posture=dict(pitch=0.0), posture_weight=1.0),
        mirror=(("left_", "right_"),), gait=Gait("walk"),
        standing=dict(left_hip=0.3, left_knee=-0.6, right_hip=0.3, right_knee=-0.6), N=40, period=0.5)

    make_problem, solve_plan = problem_module(SPEC)
''')
# the round trip's own plan: a short homotopy (s = 3, 1, 0.3), seconds in the virtual machine
SHORT_PLAN = textwrap.dedent('''

    import dataclasses
    from periodic_ocp.legged import contact_recipe


    def solve_plan():
        return dataclasses.replace(problem_module(SPEC)[1](), recipe=contact_recipe(0.3, first_s=3.0, steps=(1.0,)))
''')


def _spec_file(tmp_path_factory, source):
    folder = tmp_path_factory.mktemp("my_biped")
    (folder / "biped.urdf").write_text(BIPED_URDF)
    path = folder / "my_biped.py"
    path.write_text(source)
    return path


@pytest.fixture(scope="module")
def spec_file(tmp_path_factory):
    return _spec_file(tmp_path_factory, SPEC_FILE)


def test_a_stage_out_of_iterations_ends_the_recipe_named_and_exits_1(spec_file):
    proc = run_cli("solve", spec_file, "--compile", "off", "--threads", "1", "--max-iter", "3", "--json")
    assert proc.returncode == 1, proc.stderr
    payload = one_json(proc)
    assert payload["status"] == "max_iterations" and not payload["converged"]
    assert "stage 1/8 'contact s = 12, Ipopt' ended max_iterations" in payload["message"]
    assert [s["status"] for s in payload["recipe"]] == ["max_iterations"]  # no stage after it ran


def test_a_target_speed_out_of_the_legs_reach_is_refused_naming_the_gait(spec_file):
    proc = run_cli("solve", spec_file, "--param", "speed=3.0", "--compile", "off")
    assert proc.returncode == 2
    assert "gait" in proc.stderr and "reach" in proc.stderr and "speed" in proc.stderr


def test_solve_simulate_and_plot_a_spec_file_by_path(tmp_path_factory):
    """The result file records the spec file and no parameters (problem_module's factory takes
    none it was not given): simulate --problem and plot --problem rebuild it from the file."""
    path = _spec_file(tmp_path_factory, SPEC_FILE + SHORT_PLAN)
    out = path.with_name("gait.npz")
    solved = one_json(run_cli("solve", path, "--compile", "off", "--threads", "1", "--out", out, "--json"))
    assert solved["status"] == "converged" and solved["gait"]["com_speed_mean"] > 0.25
    runs = run_cli("simulate", out, "--problem", path, "--rollouts", "2", "--steps", "40", "--burn-in", "0",
                   "--noise-scale", "0", "--json")
    assert runs.returncode == 0, runs.stderr
    # without noise the law runs the ring's own cycle: its cost rate is the mean cycle's
    assert one_json(runs)["closed_loop_rate"] == pytest.approx(solved["mean_cycle_rate"], rel=1e-3)
    figures = run_cli("plot", out, "--problem", path, "--out-dir", path.parent / "figures", "--no-gif")
    assert figures.returncode == 0, figures.stderr
    written = sorted(p.name for p in (path.parent / "figures").iterdir())
    assert written == ["gait_convergence.png", "gait_feet.png", "gait_gains.png", "gait_joints.png",
                       "gait_robot.png"]  # the robot's figures, without its GIF (--no-gif)
