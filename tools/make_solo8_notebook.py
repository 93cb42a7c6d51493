"""Writes notebooks/solo8.ipynb (run from the repository root). The notebook is the source of
truth for users; this script only keeps its cells reviewable as plain Python."""
import nbformat as nbf

nb = nbf.v4.new_notebook()
cells = []
md = lambda s: cells.append(nbf.v4.new_markdown_cell(s))  # noqa: E731
code = lambda s: cells.append(nbf.v4.new_code_cell(s))  # noqa: E731
md("""# Solo-8 trotting in the sagittal plane

example-robot-data's Solo-8 quadruped, its free flyer replaced by a planar x-z-pitch base (the
forward position dropped from the state): 29 states (base height and pitch, eight joints, eleven
velocities, eight activation filters). The problem is a spec for the legged builder
(`periodic_ocp.legged`, `docs/legged.md`); `periodic_ocp.problems.solo8` holds it and the reasons
for its numbers. The gait is a trot: one ring is half a stride (N = 40 over 0.25 s), closed by the
mirror map that swaps the front legs and the hind legs, so the diagonal pairs FL+HR and FR+HL
alternate.

The whole solve (`periodic-ocp solve solo8`, or `python -m benchmarks.bench_solo8` with the
Fig. 4 study) runs the builder's recipe in compiled C: Ipopt on the exact problem along a homotopy
in the contact smoothing, then Newton for the posterior. To run headless without a compiler this
notebook starts from that recipe's last Ipopt point (`notebooks/data/solo8_kkt_means.npz`) and
runs the last stage itself in CasADi's virtual machine.""")
code("""import os, time
import numpy as np
import matplotlib
if not os.environ.get("DISPLAY"):
    matplotlib.use("Agg")
from IPython.display import Image, display

from periodic_ocp import build_ring, solve
from periodic_ocp.control.factory import make_policy
from periodic_ocp.simulation.simulate import simulate
from periodic_ocp.studies.robustness import perturbation_study
from periodic_ocp.plotting import plot_robustness
from periodic_ocp.problems import solo8

FIG_DIR = os.environ.get("PERIODIC_OCP_FIG_DIR", "figures")
os.makedirs(FIG_DIR, exist_ok=True)
problem, plan = solo8.make_problem(), solo8.solve_plan()
legged = solo8.legged_of(problem)
print(problem.name, "n =", problem.n, "m =", problem.m, "N =", problem.N, "T =", problem.period)
print("states:", problem.state_names[:10], "...")
print(f"mass {legged.weight / 9.81:.3f} kg, leg length {legged.leg_length:.3f} m, "
      f"target speed {problem.runtime_params['speed']} m/s")""")
md("## The last stage of the recipe: Newton at noise floor 1e-6 from the saved KKT point")
code("""start = np.load(os.path.join("data", "solo8_kkt_means.npz"))["means"]
opts = dict(plan.stage_options(plan.recipe[-1]), compile=False)
ring = build_ring(problem, options=opts, plan=plan)
result = solve(problem, X0=start, ring=ring, plan=plan, **opts)
print(result.status.value, "-", result.message)
print(f"{result.iterations} Newton iterations in {result.solve_seconds:.2f} s; posterior {result.posterior_seconds:.2f} s")
assert result.converged""")
md("""## The gait, measured with pinocchio's own kinematics

Speed, penetration and the loaded slide of each foot (the distance a foot slides while it
carries more than 2 % of the cycle's mean normal force, over the step length).""")
code("""m = legged.metrics(result.means, problem)
print(f"centre-of-mass speed {m['com_speed_mean']:.4f} m/s (target {problem.runtime_params['speed']})")
print(f"deepest penetration {100 * m['max_penetration_over_leg_length']:.2f} % of the leg")
print("loaded slide over the step:", {k: f"{100 * v:.2f} %" for k, v in m["loaded_slide_over_step"].items()})
legged.draw(result.means, png=os.path.join(FIG_DIR, "solo8_gait.png"), frames=8, problem=problem)
display(Image(filename=os.path.join(FIG_DIR, "solo8_gait.png")))""")
md("""## The feedback law under noise

The clock law (node k's law at step k) over 20 periods, 10 rollouts, at 1 % of the model's
noise, Euler at the ring's step. `benchmarks/bench_noise.py solo8` runs the whole table (1 to
100 %, the clock, nearest and mixture laws, Euler and RK4 at a quarter step).""")
code("""pol = make_policy(result, problem, "clock")
t0 = time.perf_counter()
runs = simulate(problem, pol, result.means[0], steps=20 * problem.N, h=result.h, rollouts=10, seed=3,
                noise_scale=0.01, keep_states=False)
print(f"{time.perf_counter() - t0:.1f} s:", runs.summary()["fates"])""")
md("""## Robustness (Fig. 4), reduced budget

Positions and velocities pushed off the cycle by m times their spread, the closed loop run
deterministically for 2 strides: the clock law against the feed-forward controls alone. The full
study (20 runs, 5 strides, the clock and mixture laws, Euler and RK4) is in
`benchmarks/bench_solo8.py`.""")
code("""mask = np.r_[np.ones(21, bool), np.zeros(8, bool)]
t0 = time.perf_counter()
study = perturbation_study(result, problem, magnitudes=[0.03, 0.3], runs=6, periods=2, feedback="clock",
                           integrators=(("euler", 1),), failure=problem.fall_test, mask=mask, distance_mask=mask,
                           tol=0.5, seed=0)
print(f"{time.perf_counter() - t0:.1f} s")
for row in study.table():
    print(row)
plot_robustness(study, os.path.join(FIG_DIR, "solo8_robustness.png"))
display(Image(filename=os.path.join(FIG_DIR, "solo8_robustness.png")))
print("feedback back", study.fraction("feedback/euler").tolist(), "feed-forward", study.fraction("feedforward/euler").tolist())""")
nb["cells"] = cells
nb.metadata["kernelspec"] = {"name": "python3", "display_name": "Python 3", "language": "python"}
nbf.write(nb, "notebooks/solo8.ipynb")
print("wrote notebooks/solo8.ipynb")
