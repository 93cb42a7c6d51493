"""How a legged problem is solved: Ipopt along a homotopy in the contact smoothing, then Newton
for the posterior (:func:`contact_recipe`, the plan :func:`periodic_ocp.legged.build` suggests).

Why this shape (measured on the paper's walker, docs/walker.md): with a coupled heel-toe contact
the likelihood is very stiff and has many minima at a sharp contact, and Newton loops creep on
it. A smooth contact (forces through a wide band, so the impulses are gentle functions of the
state) has few minima: the starts meet on one gait there, and geometric steps of about 1.8 in
the smoothing keep each stage on that gait's branch. The smoothing is a runtime parameter, so
every stage runs on one compiled library. The noiseless dynamics are constraints in Ipopt's
stages (``singular_noise="exact"``): with a noise floor a legged likelihood is unbounded below
(hovering violates the velocity dynamics by the same ``h g`` at any height). The posterior is
taken in the floor mode at 1e-6, an SPD factorisation, from the KKT point in a few steps.
"""

from __future__ import annotations

from ..errors import InputError
from ..problem.plan import RecipeStage
from ..validation import positive_float

# The smoothings of the homotopy below its first stage and above the problem's own.
CONTACT_HOMOTOPY = (6.0, 3.0, 1.73, 1.0, 0.55)
# max_soc=0: Ipopt's second-order corrections made the filter cycle on the walker's likelihood,
# so that a stage's iterations hung on rounding (a 1e-12 change of the guess: 305 iterations or
# 228; docs/results.md, the recipe's path). Without them every variation measured took the
# same path.
IPOPT_STAGE = dict(backend="ipopt", singular_noise="exact", continuation="none", max_iter=500,
                   ipopt={"print_level": 0, "max_soc": 0})
# the final stage's options (from a converged neighbour): Newton at the noise floor, and the
# control-space stationary law (the state-space chain needs a large ridge on a legged robot)
SOLVER_DEFAULTS = dict(continuation="none", noise_floor=1e-6, max_iter=200, gains="riccati")


def contact_recipe(contact_s: float = 0.3, homotopy: bool = True, first_s: float = 12.0,
                   steps: tuple = CONTACT_HOMOTOPY) -> tuple:
    """The staged solve (a tuple of :class:`RecipeStage`) for a problem with contact smoothing
    ``contact_s``: Ipopt on the exact singular-noise problem at ``first_s``, then at each of
    ``steps`` below it and above ``contact_s``, then at ``contact_s`` (the problem itself), then
    Newton at noise floor 1e-6 for the posterior. ``homotopy=False`` keeps the last two stages:
    for a start that is already a gait of a neighbouring problem (a step of a sweep in speed)."""
    def ipopt_stage():  # each stage its own options, nested Ipopt dict included
        return dict(IPOPT_STAGE, ipopt=dict(IPOPT_STAGE["ipopt"]))

    if not isinstance(homotopy, bool):
        raise InputError("homotopy", f"must be True or False, got {homotopy!r}")
    contact_s = positive_float("contact_s", contact_s)
    first_s = positive_float("first_s", first_s)
    smoothings = [first_s] + [s for s in steps if s < first_s * (1 - 1e-9)]
    stages = [RecipeStage(f"contact s = {s:g}, Ipopt", ipopt_stage(), dict(contact_s=s))
              for s in smoothings if homotopy and s > contact_s * (1 + 1e-9)]
    stages.append(RecipeStage(f"contact s = {contact_s:g}, Ipopt", ipopt_stage()))
    stages.append(RecipeStage("noise floor 1e-6, Newton", dict(continuation="none", noise_floor=1e-6, max_iter=200)))
    return tuple(stages)
