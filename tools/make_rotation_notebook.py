"""Writes notebooks/rotation.ipynb (run from the repository root). The notebook is the source
of truth for users; this script only keeps its cells reviewable as plain Python."""
import nbformat as nbf

nb = nbf.v4.new_notebook()
cells = []
md = lambda s: cells.append(nbf.v4.new_markdown_cell(s))  # noqa: E731
code = lambda s: cells.append(nbf.v4.new_code_cell(s))  # noqa: E731
md("""# Rotations: a winding angle and a free period

`pendulum_rotation`: a damped pendulum, `theta'' = -sin(theta) - 0.3 theta' + u + noise`, whose cost
`(omega - 2)^2` asks it to keep turning. The angle is declared winding (`winding={"theta": 2 pi}`),
the ring closes with one whole turn per period, and everything that compares a state with the ring
takes the angle modulo the turn. This notebook solves the ring, runs its laws under the model's noise
(the angle wrapped in the figures, unwrapped in the simulation so that turns add up), compares them
with the grid optimum on the cylinder, and lets the period choose itself. It runs headless in the
test suite, on reduced budgets; `docs/rotation.md` has the benchmark's full numbers.""")
code("""import os
import numpy as np
import matplotlib
if not os.environ.get("DISPLAY"):
    matplotlib.use("Agg")
import matplotlib.pyplot as plt
from IPython.display import Image, display

from periodic_ocp import load_problem, solve
from periodic_ocp.baselines.lmdp import solve_lmdp
from periodic_ocp.studies.period_search import free_period
from periodic_ocp.plotting import plot_cycle, plot_period_search, wrapped_path
from periodic_ocp.control.factory import make_policy
from periodic_ocp.simulation.simulate import simulate, simulate_result

FIG_DIR = os.environ.get("PERIODIC_OCP_FIG_DIR", "figures")
os.makedirs(FIG_DIR, exist_ok=True)
problem = load_problem("pendulum_rotation")
print(problem.name, "winding:", problem.winding, "closure_c:", problem.closure_c, "N =", problem.N, "T =", problem.period)""")
md("## The ring")
code("""result = solve(problem, seed=0)
print(result.status.value, "-", result.message)
print(f"{result.iterations} iterations, {result.solve_seconds * 1e3:.1f} ms; mean-cycle cost rate {result.mean_cycle_rate:.4f}")
print(f"omega on the cycle: {result.means[:, 1].min():.3f} (over the top) to {result.means[:, 1].max():.3f}")
assert result.converged""")
md("## The closed loop under the model's noise, the angle wrapped")
code("""roll = simulate_result(result, problem, "nearest", steps=3000, rollouts=4, seed=1, keep_states=True)
print(f"nearest law: cost rate {roll.closed_loop_rate:.4f} +- {roll.closed_loop_stderr:.3f}, fates {roll.summary()['fates']}")
print(f"theta winds at {roll.rotation_rate['theta']:.4f} rad per unit time "
      f"({roll.rotation_rate['theta'] / (2 * np.pi):.4f} turns); the cycle's own: {2 * np.pi / result.period:.4f}")
print(f"the unwrapped angle at the end: {roll.states[-1, :, 0].round(1)} (about {roll.states[-1, 0, 0] / (2 * np.pi):.0f} turns)")
fig, ax = plt.subplots(1, 2, figsize=(11, 4))
plot_cycle(result, ax=ax[0])
turns = problem.turns
for r in range(2):
    path = wrapped_path(roll.states[:600, r], turns)
    ax[1].plot(path[:, 0], path[:, 1], lw=0.6, alpha=0.8, label=f"rollout {r}")
cyc = wrapped_path(np.vstack([result.means, result.means[:1] + problem.closure_c]), turns)
ax[1].plot(cyc[:, 0], cyc[:, 1], "r-", lw=2, label="the cycle")
ax[1].set_xlim(0, 2 * np.pi); ax[1].set_xlabel("theta (wrapped)"); ax[1].set_ylabel("omega")
ax[1].set_title("closed loop, 600 steps, noise of the model", fontsize=10); ax[1].legend(fontsize=7)
fig.tight_layout()
path = os.path.join(FIG_DIR, "rotation_cycle.png")
fig.savefig(path, dpi=90); plt.close(fig)
display(Image(filename=path))""")
md("""## Against the grid optimum on the cylinder

The grid LMDP puts the winding angle on a circle with no boundary (`bounds` are omega's), at the ring's
step. The laws run with the same seeds (common random numbers).""")
code("""grid = solve_lmdp(problem, grid=151, bounds=(-0.5, 4.5), dt=result.h)
print(f"grid 151 x 151 on the cylinder: optimal cost rate {grid.cost_rate:.5f} ({grid.eig_seconds:.1f} s)")
rows = [("grid optimal policy (simulated)", lambda X, k: grid.policy(X))]
rows += [(f"{kind}, {gains} gains", make_policy(result, problem, kind, gains))
         for kind, gains in (("nearest", "chain"), ("nearest", "riccati"), ("nearest", "ring"),
                             ("mixture", "chain"), ("clock", "chain"))]
for name, pol in rows:
    r = simulate(problem, pol, result.means[0], steps=6000, h=result.h, rollouts=6, seed=7, burn_in=result.N)
    print(f"{name:34s} {r.closed_loop_rate:.4f} +- {r.closed_loop_stderr:.4f} ({100 * (r.closed_loop_rate / grid.cost_rate - 1):+.1f} %), "
          f"turning at {r.rotation_rate['theta']:.3f}")""")
md("""## A free period

The period is one turn, so it fixes the ring's mean rate; the best rate is not the cost's target. The
search minimises the closed-loop cost rate over T at fixed N (RK4 at h / 4, common random numbers;
collapsed or twice-round rings disqualified), here on a reduced budget, beside a few fixed periods
solved by hand and rated the same way.""")
code("""search = free_period(problem, (2.5, 6.0), max_solves=9, coarse=5, rollouts=4, periods=10, log=print)
print(f"free period: T = {search.period:.4f} in {len(search.evaluations)} ring solves (found: {search.found})")

def criterion(T):
    r = solve(problem, problem.N, T, seed=0)
    roll = simulate_result(r, problem, "nearest", steps=10 * r.N, rollouts=4, seed=2024, burn_in=r.N,
                           integrator="rk4", substeps=4)
    return T, roll.closed_loop_rate, r.mean_cycle_rate

scan = [criterion(float(T)) for T in np.geomspace(2.5, 6.0, 6)]
for T, closed, cycle in scan:
    print(f"scan T = {T:.3f}: closed-loop {closed:.4f}, mean cycle {cycle:.4f}")
path = os.path.join(FIG_DIR, "rotation_free_period.png")
plot_period_search(search, path, scan=scan)
display(Image(filename=path))""")
md("""## The double pendulum from example-robot-data

`double_pendulum`: the URDF through the Pinocchio-to-CasADi bridge, both joints driven through
first-order motor filters that take the noise, the cost asking the first link to turn at 4 pi rad/s;
both angles wind, and the closure turns the first once per period. Solved by its plan (Ipopt on the
exact singular-noise ring). The default seed finds the cycle with the elbow folded back.""")
code("""from periodic_ocp import load_plan
from periodic_ocp.studies.robustness import perturbation_study

dp = load_problem("double_pendulum")
dp_result = solve(dp, seed=0, plan=load_plan("double_pendulum"))
print(dp_result.status.value, f"{dp_result.iterations} iterations; state {dp.state_names}, winding {sorted(dp.winding)}")
q2 = dp_result.means[:, 1]
print(f"elbow q2 on the cycle: {q2.min():.2f} to {q2.max():.2f}; v1 {dp_result.means[:, 2].min():.2f} to {dp_result.means[:, 2].max():.2f}")
assert dp_result.converged
for integrator, substeps in (("euler", 1), ("rk4", 4)):
    roll = simulate_result(dp_result, dp, "nearest", steps=2000, rollouts=6, seed=2024,
                           integrator=integrator, substeps=substeps)
    print(f"{integrator} / {substeps}: fates {roll.summary()['fates']}, cost rate {roll.closed_loop_rate:.2f}, "
          f"q1 at {roll.rotation_rate['q1']:.2f} rad/s (the ring's {2 * np.pi / dp_result.period:.2f}), "
          f"q2 at {roll.rotation_rate['q2']:.3f}")
study = perturbation_study(dp_result, dp, magnitudes=[0.3, 1.0], runs=6, periods=3, integrators=(("euler", 1),))
for row in study.table():
    print(f"perturbed {row['magnitude']:.1f} spreads: feedback back {row['feedback/euler recovered']:.2f}, "
          f"feed-forward back {row['feedforward/euler recovered']:.2f}")
fig, ax = plt.subplots(1, 2, figsize=(11, 4))
plot_cycle(dp_result, ax=ax[0], dims=(0, 1))
plot_cycle(dp_result, ax=ax[1], dims=(0, 2))
fig.tight_layout()
path = os.path.join(FIG_DIR, "rotation_double_pendulum.png")
fig.savefig(path, dpi=90); plt.close(fig)
display(Image(filename=path))""")
md("""## Reading it
* The laws that choose their node by the state (nearest, mixture) keep the pendulum's own phase and run
  within a few percent of the cylinder's optimum with the chain or riccati gains, as close as the grid's
  own policy simulated on these few rollouts (the benchmark's 20 x 20,000 steps: 0.8 % and 0.5 %); the
  ring's bridge gains cost more, and the clock law, which holds the pendulum to the ring's clock, far more.
* The closed-loop rate has its valley where the ring turns at the optimum's own rate, under the cost's
  target of 2 rad per unit time; the mean cycle's rate is lowest near there too.
* The double pendulum keeps turning under its noise with both integrators, the angles unwrapped in the
  simulation and compared modulo the turn by the laws and the perturbation study; its folded cycle is
  unstable open-loop, so feed-forward does not bring a perturbed start back, and feedback does.""")
nb["cells"] = cells
nb["metadata"]["kernelspec"] = {"name": "python3", "display_name": "Python 3", "language": "python"}
nbf.write(nb, "notebooks/rotation.ipynb")
