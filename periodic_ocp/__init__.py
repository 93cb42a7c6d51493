"""periodic_ocp: optimal limit-cycle control recast as Gaussian inference on a ring.

Tassa, Erez and Todorov's method: N states around one period, Euler-discretised passive dynamics
as pairwise potentials and the state cost as evidence; Newton's method finds the posterior mean
(the limit cycle), selected inversion of the Hessian the covariance blocks, and their pairwise
conditionals the feedback law.
"""

from .errors import InputError, PeriodicOCPError, ProblemNotFoundError, ResultFileError
from .loading import available_problems, load_plan, load_problem
from .options import Options
from .plan import RecipeStage, SolvePlan
from .problem import Problem, problem_from_expressions
from .recipe import solve_recipe
from .result import RingResult
from .result_types import Status
from .solver import build_ring, solve
from .loading import problems_package

# ``periodic_ocp.problems`` is importable in both layouts: installed (setup.cfg's package_dir) and
# in a source checkout, where ./problems sits beside ./periodic_ocp and is registered here
problems_package()

__all__ = [
    "InputError", "PeriodicOCPError", "ProblemNotFoundError", "ResultFileError",
    "Problem", "problem_from_expressions", "SolvePlan", "RecipeStage",
    "available_problems", "load_problem", "load_plan",
    "solve", "solve_recipe", "build_ring", "RingResult", "Options", "Status",
]
__version__ = "0.1.0"
