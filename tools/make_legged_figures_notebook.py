"""Writes notebooks/legged_figures.ipynb (run from the repository root). The notebook is the
source of truth for users; this script only keeps its cells reviewable as plain Python.

``python3 tools/make_legged_figures_notebook.py --data RESULT.npz`` also stores a solved result
for the notebook as ``notebooks/data/<problem>_result.npz``: the result of ``periodic-ocp solve
<problem> --out RESULT.npz`` without the two gain sources and the lag covariances the figures do
not use (its ``options["gains"]`` source and marginals are kept), its arrays deflated, so that
the repository carries about 0.4 MB instead of 1.5 MB per robot.
"""
import dataclasses
import sys
import zipfile
from pathlib import Path

import nbformat as nbf

DATA = Path("notebooks/data")


def store(source: str) -> Path:
    """The trimmed, deflated copy of the result file ``source`` in :data:`DATA`; its path."""
    from periodic_ocp import RingResult

    result = RingResult.load(source)
    keep = result.gain_source()
    trimmed = dataclasses.replace(result, cov_next=None, **{f"gains_{s}": None for s in ("ring", "chain", "riccati")
                                                          if s != keep})
    target = DATA / f"{result.problem_name}_result.npz"
    plain = target.with_suffix(".plain.npz")
    trimmed.save(plain)
    # numpy reads deflated members as it reads stored ones; the checksums are of the arrays
    with zipfile.ZipFile(plain) as src, zipfile.ZipFile(target, "w", zipfile.ZIP_DEFLATED, compresslevel=9) as dst:
        for info in src.infolist():
            dst.writestr(info.filename, src.read(info))
    plain.unlink()
    RingResult.load(target)  # it reads back
    return target


nb = nbf.v4.new_notebook()
cells = []
md = lambda s: cells.append(nbf.v4.new_markdown_cell(s))  # noqa: E731
code = lambda s: cells.append(nbf.v4.new_code_cell(s))  # noqa: E731
md("""# Figures of legged robots

What `periodic-ocp plot RESULT.npz` draws for a robot made by the legged builder
(`periodic_ocp.legged`), here from saved result files, so that nothing is solved:

- **robot**: the stick figure in frames over one stride, in world metres (x forward, z up), the
  ground, the contact forces as arrows, the legs named by the contact points they carry (the
  command line writes a GIF beside it);
- **feet**: each contact point's height above the ground, the footfall diagram, the normal and
  tangential forces in body weights and newtons;
- **joints**: joint angles (rad) and motor torques (N m, gain x activation) by joint name;
- **gains**: the feedback law in the motors' torques: a map with one row per actuated joint and
  one column per state group, and each motor's stiffness and damping on its own joint over the
  ring;
- **convergence**: every stage of the recipe that solved it, one after another.

Each result file is listed in `RESULTS` with the problem file it was solved from (None for a
registered problem): Solo-8 (`problems/solo8.py`) and ANYmal, a spec file written from the
template (`examples/legged/anymal.py`). The files are `periodic-ocp solve <robot> --out FILE`
stored by `python3 tools/make_legged_figures_notebook.py --data FILE` (two of the three gain
sources and the lag covariances left out, which no figure uses).""")
code("""import os, time
import matplotlib
if not os.environ.get("DISPLAY"):
    matplotlib.use("Agg")
from IPython.display import Image, display

from periodic_ocp import RingResult
from periodic_ocp.results.provenance import problem_for_result
from periodic_ocp.legged.figures import legged_of, save_legged_figures
from periodic_ocp.cli.solve import gait_text

FIG_DIR = os.environ.get("PERIODIC_OCP_FIG_DIR", "figures")
os.makedirs(FIG_DIR, exist_ok=True)
# the spec files sit in the repository's examples/legged (data/ may be a link to notebooks/data)
EXAMPLES = os.path.join(os.path.dirname(os.path.dirname(os.path.realpath("data"))), "examples", "legged")
RESULTS = [(os.path.join("data", "solo8_result.npz"), None),
           (os.path.join("data", "anymal_result.npz"), os.path.join(EXAMPLES, "anymal.py"))]""")
md("""## The figures, robot after robot""")
code("""def draw(path, problem_file):
    t0 = time.perf_counter()
    result = RingResult.load(path)
    # rebuilt by name or from its file, and checked against the result's fingerprint
    problem = problem_for_result(result, problem_file)
    legged = legged_of(problem)
    status = "converged" if result.converged else f"NOT converged ({result.status.value})"
    print(f"{result.problem_name}: {status}, N = {result.N}, T = {result.period:g} s, "
          f"{sum(st['iterations'] for st in result.recipe) or result.iterations} iterations "
          f"over {len(result.recipe) or 1} stages")
    print(gait_text(problem.metrics(problem, result.means, result.period),
                    problem.runtime_params.get("speed")), end="")
    paths = save_legged_figures(legged, result, problem, FIG_DIR, prefix=result.problem_name, gif=False)
    print(f"{len(paths)} figures in {time.perf_counter() - t0:.1f} s")
    for p in paths:
        display(Image(filename=str(p)))


for path, problem_file in RESULTS:
    draw(path, problem_file)""")
nb["cells"] = cells
nb.metadata["kernelspec"] = {"name": "python3", "display_name": "Python 3", "language": "python"}

if __name__ == "__main__":
    if sys.argv[1:2] == ["--data"]:
        for source in sys.argv[2:]:
            print("stored", store(source))
    nbf.write(nb, "notebooks/legged_figures.ipynb")
    print("wrote notebooks/legged_figures.ipynb")
