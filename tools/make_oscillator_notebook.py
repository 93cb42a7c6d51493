"""Writes notebooks/oscillator.ipynb (run from the repository root). The notebook is the source
of truth for users; this script only keeps its cells reviewable as plain Python."""
import nbformat as nbf
nb = nbf.v4.new_notebook()
cells = []
md = lambda s: cells.append(nbf.v4.new_markdown_cell(s))
code = lambda s: cells.append(nbf.v4.new_code_cell(s))
md("""# The paper's 2-D oscillator (Tassa, Erez and Todorov, section 5.1, Fig. 2)

The spring-damper `dx1 = x2 dt`, `dx2 = -(x1^3 + x2^3)/6 dt + (u dt + sigma dw)` with the state cost
`q = c_x (1 - exp(-(x2-2)^2) - exp(-(x2+2)^2))`, `c_x = 4`, `sigma^2 = 1/4`. The ring has N = 150 nodes
and period 7.5 (h = 0.05, our documented choice: the paper does not give its step).

This notebook reproduces Fig. 2 (a)-(i): the grid LMDP solution (z, r, mu, the optimal policy), the
ring's policy and marginals, the cost with the drift field, the means converging from a random start,
and the cost convergence over 15 random starts. It runs headless in the test suite.""")
code("""import os, time
import numpy as np
import matplotlib
if not os.environ.get("DISPLAY"):
    matplotlib.use("Agg")
import matplotlib.pyplot as plt
from IPython.display import Image, display

from periodic_ocp import build_ring, load_plan, load_problem, solve
from periodic_ocp.baselines.lmdp import solve_lmdp
from periodic_ocp.errors import InputError
from periodic_ocp.control.factory import make_policy
from periodic_ocp.control.law import FeedbackLaw
from periodic_ocp.simulation.simulate import simulate

FIG_DIR = os.environ.get("PERIODIC_OCP_FIG_DIR", "figures")
os.makedirs(FIG_DIR, exist_ok=True)
problem = load_problem("oscillator")
plan = load_plan("oscillator")  # the problem module's advice on solving it (none for the oscillator)
print(problem.name, "n =", problem.n, "m =", problem.m, "N =", problem.N, "T =", problem.period)""")
md("## The ring: solve from a random start, keeping every iterate (for panel h)")
code("""ring = build_ring(problem, plan=plan)
snapshots = []
t0 = time.perf_counter()
result = solve(problem, seed=0, ring=ring, plan=plan, callback=lambda info: snapshots.append(info["X"]))
print(result.status.value, "-", result.message)
print(f"{result.iterations} iterations in {result.solve_seconds * 1e3:.1f} ms "
      f"(continuation over periods {[round(t, 2) for t in result.continuation_periods]})")
print(f"cost {result.cost:.8f}, Hessian {result.hessian_shape} with {result.hessian_nnz} nonzeros")
assert result.converged""")
md("## The grid LMDP (panels a-d): 201 x 201 on [-4, 4]^2 at the same step")
code("""grid = solve_lmdp(problem, grid=201, bounds=(-4, 4), dt=result.h)
print(f"optimal average cost rate {grid.cost_rate:.5f}; eigensolve {grid.eig_seconds:.2f} s, {grid.nnz} nonzeros")""")
md("## Closed-loop trajectories and average cost rates")
code("""ring_policy = make_policy(result, problem, "nearest")
def grid_policy(X, k):
    return grid.policy(X)

x_start = np.array([[-3.0, 3.0]])
traj_grid = simulate(problem, grid_policy, x_start, steps=600, h=result.h, seed=5).states[:, 0]
traj_ring = simulate(problem, ring_policy, x_start, steps=600, h=result.h, seed=5).states[:, 0]
rates = {}
for name, pol in [("grid optimum (policy simulated)", grid_policy), ("ring, nearest mean", ring_policy),
                  ("ring, mixture", make_policy(result, problem, "mixture"))]:
    roll = simulate(problem, pol, result.means[0], steps=8000, h=result.h, rollouts=8, seed=1, burn_in=150)
    rates[name] = (roll.closed_loop_rate, roll.closed_loop_stderr)
print(f"grid optimum (eigenvalue): {grid.cost_rate:.4f}")
for name, (rate, err) in rates.items():
    print(f"{name:32s} {rate:.4f} +- {err:.4f}  ({100 * (rate / grid.cost_rate - 1):+.1f}% vs optimum)")""")
md("""## The receding-horizon policy (needs Crocoddyl)
At every step FDDP plans `horizon` steps of the ring's own model from the state, ending in the
ring's quadratic cost-to-go, and applies the first control (`periodic_ocp.control.receding`). It keeps the
clock's phase, as the clock law does, but re-plans from wherever the noise has put the state. A plan
per rollout per step is slow, so fewer, shorter rollouts here.""")
code("""try:
    receding = make_policy(result, problem, "receding", horizon=10, iterations=2)
except InputError as err:  # Crocoddyl is an optional extra
    print(err)
else:
    t0 = time.perf_counter()
    for name, pol in [("ring, clock law", make_policy(result, problem, "clock")), ("ring, receding horizon", receding)]:
        roll = simulate(problem, pol, result.means[0], steps=1000, h=result.h, rollouts=2, seed=1, burn_in=150)
        print(f"{name:24s} {roll.closed_loop_rate:.4f} +- {roll.closed_loop_stderr:.4f}  "
              f"({100 * (roll.closed_loop_rate / grid.cost_rate - 1):+.1f}% vs optimum)")
    print(f"{receding.solves} plans, {1e3 * receding.seconds / receding.solves:.1f} ms each")""")
md("## Cost convergence over 15 random starts (panel i)")
code("""runs = []
for seed in range(15):
    r = solve(problem, seed=seed, ring=ring, plan=plan)
    assert r.converged, (seed, r.message)
    runs.append(r.history_array("cost")[r.history_array("stage") == r.history_array("stage").max()])
best = min(r.min() for r in runs)
final_costs = np.array([r[-1] for r in runs])
print("15 of 15 converged; spread of final costs:", final_costs.max() - final_costs.min())""")
md("## Figure 2")
code("""x1, x2 = grid.x1, grid.x2
ext = [x1[0], x1[-1], x2[0], x2[-1]]
def show(ax, F, title, **kw):
    im = ax.imshow(F.T, origin="lower", extent=ext, aspect="auto", **kw)
    ax.set_title(title, fontsize=9)
    return im

fig, axes = plt.subplots(3, 3, figsize=(13, 12))
ax = axes.ravel()
show(ax[0], grid.z, "(a) z(x) = exp(-v(x))", cmap="viridis")
show(ax[1], grid.r, "(b) forward filtering density r(x)", cmap="viridis")
show(ax[2], grid.mu, "(c) stationary density mu ~ z r", cmap="viridis")

U_grid = grid.u[:, :, 0]
lim = np.percentile(np.abs(U_grid), 99)
show(ax[3], U_grid, "(d) grid policy u(x) and a controlled trajectory", cmap="RdBu_r", vmin=-lim, vmax=lim)
ax[3].plot(traj_grid[:, 0], traj_grid[:, 1], "k-", lw=0.8)

G1, G2 = np.meshgrid(x1[::2], x2[::2], indexing="ij")
P = np.column_stack([G1.ravel(), G2.ravel()])
U_ring = ring_policy(P).reshape(G1.shape)
show(ax[4], np.clip(U_ring, -lim, lim), "(e) ring policy (nearest mean), clipped to (d)", cmap="RdBu_r",
     vmin=-lim, vmax=lim)
ax[4].plot(traj_ring[:, 0], traj_ring[:, 1], "k-", lw=0.8)
ax[4].plot(result.means[:, 0], result.means[:, 1], "r-", lw=1)
ax[4].set_xlim(ext[:2]); ax[4].set_ylim(ext[2:])

# (f): for each pixel the marginal of the nearest (Euclidean) Gaussian; the tangent variance of
# S_i is the unbounded phase mode, so the density uses the phase-completed precision of the
# policy module (each node covers its own stretch of the cycle)
law = FeedbackLaw.from_result(result, problem)
Lam = law.selection_precisions()
D = P[:, None, :] - result.means[None]
near = np.argmin((D ** 2).sum(-1), axis=1)
dn = P - result.means[near]
dens = np.exp(-0.5 * np.einsum("ri,rij,rj->r", dn, Lam[near], dn)) * np.sqrt(np.linalg.det(Lam[near])) / (2 * np.pi)
show(ax[5], dens.reshape(G1.shape), "(f) ring marginals (nearest Gaussian)", cmap="viridis")

Q = problem.eval_cost(P).reshape(G1.shape)
show(ax[6], Q, "(g) cost q(x) and the passive drift", cmap="magma")
Gq1, Gq2 = np.meshgrid(np.linspace(-4, 4, 17), np.linspace(-4, 4, 17), indexing="ij")
A = problem.eval_drift(np.column_stack([Gq1.ravel(), Gq2.ravel()]))
ax[6].quiver(Gq1.ravel(), Gq2.ravel(), A[:, 0], A[:, 1], color="w", scale=60)
passive = [np.array([3.0, 0.0])]  # the deterministic passive flow, Euler at the ring's step
for _ in range(600):
    passive.append(passive[-1] + result.h * problem.eval_drift(passive[-1][None])[0])
passive = np.array(passive)
ax[6].plot(passive[:, 0], passive[:, 1], "c-", lw=1.5)
ax[6].set_xlim(ext[:2]); ax[6].set_ylim(ext[2:])

picks = np.unique(np.linspace(0, len(snapshots) - 1, 8).astype(int))
colors = plt.cm.plasma(np.linspace(0, 0.9, len(picks)))
for c, k in zip(colors, picks):
    X = snapshots[k]
    ax[7].plot(X[:, 0], X[:, 1], "x" if k == 0 else ".-", color="r" if k == 0 else c, ms=3, lw=0.6,
               label=f"iterate {k}")
ax[7].set_xlim(-4.5, 4.5); ax[7].set_ylim(-4.5, 4.5)
ax[7].set_title("(h) means converging from a random start (x: start)", fontsize=9)
ax[7].legend(fontsize=6)

L = max(len(r) for r in runs)
padded = np.array([np.concatenate([r, np.full(L - len(r), r[-1])]) for r in runs])
ax[8].semilogy(np.arange(1, L + 1), np.maximum(padded.mean(0) - best, 1e-15), "k-", lw=2, label="mean of 15")
for r in padded:
    ax[8].semilogy(np.arange(1, L + 1), np.maximum(r - best, 1e-15), "-", color="0.7", lw=0.6)
ax[8].set_xlabel("iteration (final period stage)")
ax[8].set_ylabel("cost - minimum")
ax[8].set_title("(i) cost convergence, 15 random starts", fontsize=9)
ax[8].legend(fontsize=7)
for a in ax[:7]:
    a.set_xlabel("x1"); a.set_ylabel("x2")
fig.tight_layout()
path = os.path.join(FIG_DIR, "oscillator_fig2.png")
fig.savefig(path, dpi=90)
plt.close(fig)
print("saved", path)
display(Image(filename=path))""")
md("""## Reading the figure
* (c) and (f) agree: the ring's Gaussians sit where the grid's stationary density is.
* (d) and (e) agree near the cycle; away from it the ring's linear laws extrapolate (the paper's
  remark that the ring policy is valid only close to the limit cycle).
* (i) ends quadratically: the last few iterations square the error.""")
nb["cells"] = cells
nb["metadata"]["kernelspec"] = {"name": "python3", "display_name": "Python 3", "language": "python"}
nbf.write(nb, "notebooks/oscillator.ipynb")
