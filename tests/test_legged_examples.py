"""The template and the robots written from it (examples/legged/): each a file a user can copy
(at most 40 lines, absolute imports, no private names), loaded by path, whose default gait start
is drawn for its robot. Their solves are the benchmark's (benchmarks/bench_legged_robots.py)."""

import ast
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("pinocchio")
pytest.importorskip("example_robot_data")

from periodic_ocp import load_plan, load_problem  # noqa: E402

EXAMPLES = Path(__file__).resolve().parents[1] / "examples" / "legged"
ROBOTS = ("anymal", "hyq", "solo12", "bolt")


@pytest.mark.parametrize("name", ROBOTS + ("template",))
def test_a_spec_file_is_short_public_and_starts_on_its_feet(name):
    path = EXAMPLES / f"{name}.py"
    source = path.read_text()
    if name != "template":
        assert len(source.splitlines()) <= 40
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.ImportFrom):
            assert node.level == 0 and node.module.startswith("periodic_ocp")
            assert not any(alias.name.startswith("_") for alias in node.names)
    problem = load_problem(str(path))
    assert problem.params == {}
    plan = load_plan(str(path))
    assert plan.recipe and plan.recipe[-1].label.startswith("noise floor")
    legged = problem.metrics.legged
    X = problem.initial_guess(problem.N, problem.period, np.random.default_rng(0))
    gait = legged.metrics(X)
    # the start walks at the target speed, on the ground, nothing deep in it
    assert gait["com_speed_mean"] == pytest.approx(float(problem.theta[0]), rel=0.01)
    assert gait["max_penetration_over_leg_length"] < 1e-6
    assert min(gait["max_lift"].values()) < 1e-6 < max(gait["max_lift"].values())
