"""Writes notebooks/walker.ipynb (run from the repository root). The notebook is the source of
truth for users; this script only keeps its cells reviewable as plain Python."""
import nbformat as nbf

nb = nbf.v4.new_notebook()
cells = []
md = lambda s: cells.append(nbf.v4.new_markdown_cell(s))  # noqa: E731
code = lambda s: cells.append(nbf.v4.new_code_cell(s))  # noqa: E731
md("""# The paper's planar walker (Tassa, Erez and Todorov, section 5.2, Figs. 3-4)

A 23-dimensional walker: planar base (height and pitch; the horizontal position is dropped),
hips, knees and ankles on both legs, their velocities, and six first-order activation filters
driven by the controls (B has rank 6). Rigid-body dynamics come from a Pinocchio model turned into
CasADi expressions (`periodic_ocp.dynamics.RigidBodyDynamics`), ground contact at heel and toe
from smoothed stochastic complementarity. Cost (eq. 11): `(v_x - 2)^2 - 0.1 h_T + 0.01 |c|^2`.
One *step* per ring (N = 80, h = 1/80), closed by the mirror map: after a step the state is the
previous one with the legs swapped.

The full solve from a kinematic walking guess (the recipe of the walker's plan, run by
`periodic_ocp.solver.recipe.solve_recipe(problem, plan)` or `periodic-ocp solve walker`: Ipopt on the
exact problem along a homotopy in the contact smoothing, s = 12, 6, 3, 1.73, 1, 0.55 and the
problem's own 0.3, then a last Newton stage) takes 238 iterations and about 15 s of solves once
its C is compiled (`python -m benchmarks.bench_walker`, `benchmarks/results/walker.json`; a first
run on an empty cache compiles for a few minutes, once, cached on disk). The contacts are
slightly compliant and the cost has a foot-clearance term (`docs/walker.md`). To run headless in the
test suite without a compiler this notebook starts from the last Ipopt stage's KKT point, saved
by that recipe in `notebooks/data/walker_kkt_means.npz`, and runs the last stage itself: the
floor-mode Newton at eps = 1e-6, then the posterior and the feedback law.""")
code("""import os, time
import numpy as np
import matplotlib
if not os.environ.get("DISPLAY"):
    matplotlib.use("Agg")
import matplotlib.pyplot as plt
from IPython.display import Image, display

from periodic_ocp import build_ring, solve
from periodic_ocp.control.factory import make_policy
from periodic_ocp.control.law import FeedbackLaw
from periodic_ocp.simulation.simulate import simulate
from periodic_ocp.studies.robustness import floquet_multipliers, perturbation_study
from periodic_ocp.plotting import plot_robustness
from periodic_ocp.problems import walker

FIG_DIR = os.environ.get("PERIODIC_OCP_FIG_DIR", "figures")
os.makedirs(FIG_DIR, exist_ok=True)
problem = walker.make_problem(guess="gait")
plan = walker.solve_plan(guess="gait")  # the walker's solver defaults (riccati gains), recipe, comparison settings
print(problem.name, "n =", problem.n, "m =", problem.m, "N =", problem.N, "T =", problem.period)""")
md("## The model: Pinocchio's numbers against the CasADi expressions")
code("""import pinocchio as pin
from periodic_ocp.problems.walker import model as wm
model = wm.build_model()
print(model)
x = np.zeros(23); x[:8] = wm.standing_configuration()[1:]
print("standing: trunk tip at", walker.trunk_tip_height(x[None])[0], "(segments 2 + 2 + 2)")""")
md("## The last stage of the recipe: Newton at noise floor 1e-6 from the saved KKT point")
code("""start = np.load(os.path.join("data", "walker_kkt_means.npz"))["means"]
# CasADi's virtual machine here (compile=False): no C compiler needed, and a few iterations are cheap;
# the recipe itself uses compiled C (compile=True, cached on disk)
opts = dict(continuation="none", noise_floor=1e-6, max_iter=200, compile=False)
ring = build_ring(problem, options=opts, plan=plan)
result = solve(problem, X0=start, ring=ring, plan=plan, **opts)
print(result.status.value, "-", result.message)
print(f"{result.iterations} Newton iterations in {result.solve_seconds:.2f} s; posterior {result.posterior_seconds:.2f} s")
print(f"cost {result.cost:.8f}; Hessian {result.hessian_shape} with {result.hessian_nnz} nonzeros")
assert result.converged""")
md("## The gait (Fig. 3): physical measures and frames over two steps")
code("""m = walker.gait_metrics(result.means, problem.period, problem=problem)
print(f"centre-of-mass speed {m['com_speed_mean']:.3f} (target 2), trunk tip at {100 * m['tip_height_ratio']:.1f}% of standing")
print(f"largest penetration {100 * m['max_penetration_over_leg_length']:.2f}% of the leg length")
print("stance fraction per contact:", {k: round(v, 2) for k, v in m["stance_fraction"].items()})
print("slip over the step length:", {k: round(v, 3) for k, v in m["slip_over_step_length"].items()})
print("slip while carrying >= 10% of the weight:", {k: round(v, 3) for k, v in m["loaded_slip_over_step_length"].items()})
print(f"peak normal force {m['peak_normal_force_over_weight']:.2f} body weights; "
      f"largest force at a distance (above 1 cm) {m['max_force_at_a_distance_over_weight']:.2f}")
walker.draw_gait(result.means, problem.period, png=os.path.join(FIG_DIR, "walker_gait.png"), frames=10,
                 problem=problem)
display(Image(filename=os.path.join(FIG_DIR, "walker_gait.png")))""")
md("""## The feedback law

The law is unfolded over the mirror closure (two rings make the stride), so the time-invariant
policies find the state's node on either step. Unperturbed, the closed loop stays on the cycle.""")
code("""law = FeedbackLaw.from_result(result, problem)
print("law nodes:", law.N, "(two mirrored copies of the ring)")
pol = make_policy(result, problem, "mixture")
roll = simulate(problem, pol, result.means[0], steps=4 * problem.N, h=result.h, noise_scale=0.0)
print("largest distance to the cycle over 4 steps:", np.abs(roll.states[:, 0] - np.vstack([law.means] * 2 + [law.means[:1]])).max())""")
md("""## Robustness (Fig. 4), reduced budget

Locally, the Floquet multipliers of the closed loop over a stride (the Euler step linearised
around the cycle) say whether small pushes die out: the clock law (node i's law at step i) against
the open-loop controls alone.""")
code("""for pol in ("clock", "feedforward"):
    mult = floquet_multipliers(result, problem, policy=pol)
    print(f"{pol}: largest |multiplier| over a stride {np.abs(mult[0]):.3g}")""")
md("""Then the study itself: positions and velocities pushed off the cycle by m times their spread
over the cycle, the closed loop simulated deterministically for 2 strides, feedback (the clock
law) against the feed-forward controls alone. A run is back when it ends within tol of the orbit
the same loop settles on unperturbed (the cycle itself under the ring's Euler step). The full
study (20 runs, 5 strides, the clock and the mixture law, Euler and RK4 at a quarter step) is in
`benchmarks/bench_walker.py`.""")
code("""mask = np.r_[np.ones(17, bool), np.zeros(6, bool)]
t0 = time.perf_counter()
study = perturbation_study(result, problem, magnitudes=[0.01, 0.1], runs=6, periods=2, feedback="clock",
                           integrators=(("euler", 1),), failure=walker.fallen, mask=mask, distance_mask=mask,
                           tol=0.5, seed=0)
print(f"{time.perf_counter() - t0:.1f} s; reference:", study.reference["feedback/euler"])
for row in study.table():
    print(row)
plot_robustness(study, os.path.join(FIG_DIR, "walker_robustness.png"))
display(Image(filename=os.path.join(FIG_DIR, "walker_robustness.png")))
print("feedback back", study.fraction("feedback/euler").tolist(), "feed-forward", study.fraction("feedforward/euler").tolist())""")
nb["cells"] = cells
nb.metadata["kernelspec"] = {"name": "python3", "display_name": "Python 3", "language": "python"}
nbf.write(nb, "notebooks/walker.ipynb")
print("wrote notebooks/walker.ipynb")
