"""periodic_ocp: optimal limit-cycle control recast as Gaussian inference on a ring.

Tassa, Erez and Todorov's method: N states around one period, Euler-discretised passive dynamics
as pairwise potentials and the state cost as evidence; Newton's method finds the posterior mean
(the limit cycle), selected inversion of the Hessian the covariance blocks, and their pairwise
conditionals the feedback law.

The package follows the pipeline: :mod:`~periodic_ocp.problem` (what a problem is, how it is
found), :mod:`~periodic_ocp.ring` (its likelihood as CasADi Functions), :mod:`~periodic_ocp.solver`
(mean, posterior, gains), :mod:`~periodic_ocp.control` (the feedback law and its policies),
:mod:`~periodic_ocp.simulation` (closed loops under noise), :mod:`~periodic_ocp.studies` (many
solves or rollouts), :mod:`~periodic_ocp.results` (the result object and its file); below them
:mod:`~periodic_ocp.compiled`, :mod:`~periodic_ocp.linalg` and :mod:`~periodic_ocp.dynamics`, and
:mod:`~periodic_ocp.front` on top, the one call that picks a strategy.
"""

from .errors import InputError, PeriodicOCPError, ProblemNotFoundError, ResultFileError
from .front import solve
from .options import Options
from .problem.loading import available_problems, load_plan, load_problem, problems_package
from .problem.plan import RecipeStage, SolvePlan
from .problem.problem import Problem, problem_from_expressions
from .results.result import RingResult
from .results.status import Status
from .simulation.simulate import simulate_result
from .solver.pipeline import build_ring
from .solver.recipe import solve_recipe

# ``periodic_ocp.problems`` is importable in both layouts: installed (setup.cfg's package_dir) and
# in a source checkout, where ./problems sits beside ./periodic_ocp and is registered here
problems_package()

__all__ = [
    "InputError", "PeriodicOCPError", "ProblemNotFoundError", "ResultFileError",
    "Problem", "problem_from_expressions", "SolvePlan", "RecipeStage",
    "available_problems", "load_problem", "load_plan",
    "solve", "solve_recipe", "build_ring", "RingResult", "Options", "Status", "simulate_result",
]
__version__ = "0.1.0"
