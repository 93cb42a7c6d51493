"""Writes notebooks/compare.ipynb (run from the repository root). The notebook is the source of
truth for users; this script only keeps its cells reviewable as plain Python."""
import nbformat as nbf

nb = nbf.v4.new_notebook()
cells = []
md = lambda s: cells.append(nbf.v4.new_markdown_cell(s))  # noqa: E731
code = lambda s: cells.append(nbf.v4.new_code_cell(s))  # noqa: E731
md("""# The ring against the tools you know: long-horizon DDP, attached ends, direct transcription

The paper validates its cycle against a finite-horizon method run over several periods with the
transients cut off, and explains why attaching the first and last states of a finite-horizon
problem leaves an asymmetry (section 2). `periodic_ocp.studies.compare` runs all of it on one problem in
one process, on the ring's own discrete model (`x' = x + h a(x) + h B(x) u`, stage cost
`h q(x) + h |u|^2 / (2 sigma^2)`):

* **ddp**: Crocoddyl's FDDP over K periods, from a state on the cycle and from a far one; the
  middle period is compared with the ring (`ddp_hessian="exact"` adds the dynamics' second
  derivatives to Crocoddyl's backward pass: full DDP);
* **attached**: one period with the ends attached, by a final cost `w/2 |x_T - x_0|^2` or by
  multipliers (an augmented-Lagrangian loop around the same DDP);
* **transcription**: the deterministic periodic problem, states and controls, with Ipopt.

The same call is `periodic-ocp compare PROBLEM --out DIR` on the command line.""")
code("""import os
import numpy as np
import matplotlib
if not os.environ.get("DISPLAY"):
    matplotlib.use("Agg")
from IPython.display import Image, Markdown, display

from periodic_ocp import load_problem
from periodic_ocp.studies.compare import compare
from periodic_ocp.studies.compare_report import markdown, write_report

FIG_DIR = os.environ.get("PERIODIC_OCP_FIG_DIR", "figures")
os.makedirs(FIG_DIR, exist_ok=True)""")
md("## The oscillator: every method, K = 5 periods")
code("""problem = load_problem("oscillator")
cmp = compare(problem, periods=5, seed=0, progress=print)
files = write_report(cmp, os.path.join(FIG_DIR, "oscillator_compare"))
display(Markdown(markdown(cmp).split("![cycles]")[0]))
for figure in files["figures"]:  # cycles, controls, gains against phase, objective against time
    display(Image(filename=figure))""")
md("""### What the numbers say

* The long horizon's middle period is the ring's cycle to well under 2 % of its amplitude, from
  both starts; DDP's own period is slightly shorter than the ring's 7.5 (the oscillator's phase is
  free, and the ring fixes the period).
* The transcription's optimum is the ring's mean (it is the ring in the exact singular-noise
  mode); the floor-mode ring differs from it by the floor's effect.
* Gains: DDP's feedback in the middle period is the ring's stationary law computed in control
  space (`riccati`: a backward pass around the cycle with the ring's own costates) to a few
  percent. The same law computed in state space (`chain`: the Hessian blocks unrolled into an
  open chain) agrees across the cycle but not along it, in the phase direction, where the
  chain's pinned ends and the ridge that pins the phase speak.
* Attaching the ends off the cycle leaves a jump in the state (final cost) or in the control
  (multipliers), many times the ring's largest step. Attached by multipliers at a state *on* the
  ring's cycle, the run is the ring's cycle, with no jump: the asymmetry comes from the attachment
  state being fixed, which a finite-horizon method cannot optimise (it is not Markov).""")
code("""m = cmp.measures
r = cmp.ring_measures
print(f"ring: {r['seconds']:.3f} s; DDP from the far start {m['ddp-far']['seconds']:.2f} s "
      f"({m['ddp-far']['seconds'] / r['seconds']:.0f} x slower)")
for k in ("ddp-on-cycle", "ddp-far"):
    g, gc = m[k]["gains_vs_riccati"], m[k]["gains_vs_chain"]
    print(f"{k}: cycle distance {m[k]['cycle_distance']:.2%}, own period {m[k]['own_period']:.4f}, "
          f"gains against the riccati law {g['relative_frobenius']:.1%} (chain law: across "
          f"{gc['across_cycle']:.1%}, along {gc['along_cycle']:.1%})")
for k in ("attached-final-cost-w100", "attached-constraint", "attached-constraint-on-cycle"):
    print(f"{k}: state jump {m[k]['state_jump']:.2e}, control jump {m[k]['control_jump_vs_ring_step']:.1f} x the ring's largest step")
assert m["ddp-far"]["cycle_distance"] < 0.02""")
md("""## The walker

The walker's full ring solve takes minutes (its recipe, `python -m benchmarks.bench_walker`), so
here the ring is the last stage of that recipe from its saved KKT point, in CasADi's virtual
machine. DDP runs over K = 3 steps of the mirrored gait from the cycle's first node, started
from the ring's cycle and controls (a rollout of zero controls falls at once), with the exact
backward pass (Crocoddyl's Gauss-Newton one does not converge here in 100 iterations);
`python -m benchmarks.bench_compare --walker` runs the full comparison, with the far start and
the attached ends, and the documentation's comparisons page reports it.""")
code("""from periodic_ocp import build_ring, solve
from periodic_ocp.problems import walker

wproblem, wplan = walker.make_problem(guess="gait"), walker.solve_plan(guess="gait")
start = np.load(os.path.join("data", "walker_kkt_means.npz"))["means"]
opts = dict(continuation="none", noise_floor=1e-6, max_iter=200, compile=False)
wring = solve(wproblem, X0=start, ring=build_ring(wproblem, options=opts, plan=wplan), plan=wplan, **opts)
print(wring.status.value, wring.iterations, "iterations")
wcmp = compare(wproblem, ["ddp"], periods=3, ring=wring, warm_start=True, ddp_starts=["on-cycle"],
               ddp_max_iter=200, progress=print)
wfiles = write_report(wcmp, os.path.join(FIG_DIR, "walker_compare"))
display(Markdown(markdown(wcmp).split("![cycles]")[0]))
for figure in wfiles["figures"]:
    display(Image(filename=figure))
wm = wcmp.measures["ddp-on-cycle"]
print(f"walker: DDP's middle step is {wm['cycle_distance']:.2%} of the gait's amplitude from the ring's; "
      f"gains {wm['gains_vs_riccati']['relative_frobenius']:.0%} from the riccati law (per-node median "
      f"{wm['gains_vs_riccati']['per_node_median']:.0%}), {wm['gains_vs_chain']['relative_frobenius']:.0%} from the chain law")""")
md("""With K = 3 the middle step is one step from the horizon's free end, where the walker is pulled
off the cycle (it dives for the height reward in the last step; the transient decays by about
2.3 times per step back from the end), so the distance and the gains here carry that transient.
The benchmark's K = 7 puts the middle step three steps from the end: 1.4 % from the ring's gait,
and DDP's gains within 7.5 % of the riccati law (the documentation's comparisons page).""")
nb["cells"] = cells
nb["metadata"]["kernelspec"] = {"name": "python3", "display_name": "Python 3", "language": "python"}
nbf.write(nb, "notebooks/compare.ipynb")
