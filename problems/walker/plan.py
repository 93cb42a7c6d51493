"""How the walker is solved: its solver defaults, the staged recipe and the comparison settings
(:func:`solve_plan`, the plan :func:`periodic_ocp.load_plan` returns for ``"walker"``)."""

from __future__ import annotations

import inspect

from ...errors import InputError
from ...legged.contact_recipe import CONTACT_HOMOTOPY, SOLVER_DEFAULTS, contact_recipe
from ...problem.plan import SolvePlan
from .problem import make_problem
from ...validation import positive_float

# The recipe's homotopy, its Ipopt stages (without second-order corrections, which made the
# filter cycle here) and the final stage's solver defaults are the legged builder's
# (periodic_ocp.legged.contact_recipe, where the reasons are), measured on this walker.
# DDP from the ring's cycle with the exact backward pass: with compare()'s own defaults (a rollout
# of zero controls, 2000 iterations) DDP ran 725 iterations without converging on the walker,
# from the ring in 68 (benchmarks/bench_compare.py)
COMPARE_SETTINGS = dict(warm_start=True, ddp_hessian="exact")


def gait_recipe(contact_s: float = 0.3, homotopy: bool = True, first_s: float = 12.0) -> tuple:
    """The walker's staged solve (its plan's recipe, a tuple of :class:`RecipeStage`) for a
    problem with contact smoothing ``contact_s``: Ipopt on the exact singular-noise problem along
    a homotopy in the contact smoothing (``first_s``, then each :data:`CONTACT_HOMOTOPY` value
    below it and above ``contact_s``, then the problem itself), then a floor-mode Newton at
    eps = 1e-6 for the posterior. ``homotopy=False`` drops the homotopy: for a start that is
    already a gait of a neighbouring problem (a step of a sweep in speed, say), where Ipopt on the
    problem itself starts inside the gait's basin. Every Ipopt stage runs without second-order
    corrections (``max_soc=0``, see :data:`periodic_ocp.legged.contact_recipe.IPOPT_STAGE`).

    Why (docs, the walker, has the measurements): the coupled heel-toe contact makes the
    likelihood very stiff and multimodal at s = 0.3. Started there, Ipopt reached a different gait
    from each of five perturbed guesses (costs -0.5538 to -0.5818, with explicit range springs),
    and the floor-mode Newton loops only creep. A smoother contact (forces act through a wider
    band, so the impulse is a gentle function of the state) has fewer minima: of the kinematic
    guess and five perturbed ones, four distinct gaits came out of a first stage at s = 3, and two
    at s = 6, where five of the six starts meet. Geometric steps of about 1.8 in s then keep each
    stage on that gait's branch (a direct jump from s = 3 to 1 let the branches cross), so those
    five end on one gait. ``first_s=3`` is a cheaper recipe (169 iterations from the kinematic
    guess against 247 with ``first_s=6``) at the price of more minima. ``first_s=12`` is the
    default: the smoothing is a runtime parameter, so a first stage costs no compile; with
    ``first_s=6`` rounding sent the perturbed standing start that had reached the guess's gait
    elsewhere, and no standing or neutral start of 18 reached it; from s = 12 the guess takes 229
    iterations in all (251 from s = 6) to the lowest-cost gait found from it (-0.5746346 against
    -0.5729289), and six of the 18 starts meet there, two neutral ones among them. The exact
    mode's block LDL is unreliable at this conditioning, so the posterior is taken in the floor
    mode at eps = 1e-6 (an SPD factorisation), from the KKT point in a few steps. Warm-start
    stages find the mean only (no posterior).
    """
    return contact_recipe(contact_s, homotopy=homotopy, first_s=first_s, steps=CONTACT_HOMOTOPY)


GAIT_RECIPE = gait_recipe()


def solve_plan(**params) -> SolvePlan:
    """The walker's plan for ``make_problem(**params)`` (the same parameters): the solver
    defaults, :func:`gait_recipe` at the problem's contact smoothing, and the comparison settings
    that converge on the walker."""
    try:
        bound = inspect.signature(make_problem).bind(**params)
    except TypeError as exc:
        raise InputError("param", f"{exc}; solve_plan takes make_problem's parameters") from None
    contact_s = bound.arguments.get("contact_s")
    contact_s = positive_float("contact_s", 0.3 if contact_s is None else contact_s)
    return SolvePlan(options=SOLVER_DEFAULTS, recipe=gait_recipe(contact_s), warm_recipe=gait_recipe(contact_s, homotopy=False),
                     compare=COMPARE_SETTINGS, factory=make_problem)
