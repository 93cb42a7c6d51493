"""periodic_ocp: optimal limit-cycle control recast as Gaussian inference on a ring.

Tassa, Erez and Todorov's method: N states around one period, Euler-discretised passive dynamics
as pairwise potentials and the state cost as evidence; Newton's method finds the posterior mean
(the limit cycle), selected inversion of the Hessian the covariance blocks, and their pairwise
conditionals the feedback law.
"""

from .errors import InputError, PeriodicOCPError, ProblemNotFoundError, ResultFileError
from .problem import Problem, available_problems, load_problem, problem_from_expressions

__all__ = [
    "InputError", "PeriodicOCPError", "ProblemNotFoundError", "ResultFileError",
    "Problem", "available_problems", "load_problem", "problem_from_expressions",
]
__version__ = "0.1.0"
