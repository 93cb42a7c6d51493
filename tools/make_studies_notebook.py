"""Writes notebooks/studies.ipynb (run from the repository root). The notebook is the source of
truth for users; this script only keeps its cells reviewable as plain Python.

``python3 tools/make_studies_notebook.py --data STUDY_DIR`` also stores the table of a finished
walker speed sweep (``periodic-ocp sweep walker --param speed=1.6:2.4:9 --chain speed --out
STUDY_DIR``) as ``notebooks/data/walker_speed_sweep/``: its settings, table and progress, without
the nine result files (about 1.5 MB each), which the notebook does not read.
"""
import shutil
import sys
from pathlib import Path

import nbformat as nbf

SWEEP = Path("notebooks/data/walker_speed_sweep")


def store(source: str) -> Path:
    """Copy the settings, table and progress of the study at ``source`` to :data:`SWEEP`."""
    SWEEP.mkdir(parents=True, exist_ok=True)
    for name in ("study.json", "study.parquet", "study.csv", "progress.json"):
        shutil.copyfile(Path(source) / name, SWEEP / name)
    return SWEEP


nb = nbf.v4.new_notebook()
cells = []
md = lambda s: cells.append(nbf.v4.new_markdown_cell(s))  # noqa: E731
code = lambda s: cells.append(nbf.v4.new_code_cell(s))  # noqa: E731
md("""# Studies of many solves on Dask

A multistart and a sweep (`periodic_ocp.studies`; the how-to guide "Run a study of many solves on Dask"): task graphs
that Dask distributed runs on a local cluster of this machine's cores (the default), in this
process (`workers=1`), or on a running cluster (`scheduler="tcp://host:8786"`). Each solve lands
in the study's directory as it finishes, with a table (Parquet and CSV) and a figure.""")
code("""import os, tempfile, time
import matplotlib
if not os.environ.get("DISPLAY"):
    matplotlib.use("Agg")
import matplotlib.pyplot as plt
from IPython.display import Image, display

from periodic_ocp.cluster.store import read_table, study_progress
from periodic_ocp.studies.multistart import multistart
from periodic_ocp.studies.study_figures import save_cycles_figure

FIG_DIR = os.environ.get("PERIODIC_OCP_FIG_DIR", "figures")
os.makedirs(FIG_DIR, exist_ok=True)
WORK = tempfile.mkdtemp(prefix="studies_")  # the study directories of this notebook""")
md("""## The double pendulum's cycles: 16 starts on a local cluster

The guess of each seed turns the first link from hanging with a random wobble of both angles. The
converged rings are grouped into distinct cycles after aligning their phase (and their closure
and winding angles); each cycle gets its count, cost and closed-loop Floquet multipliers.""")
code("""t0 = time.perf_counter()
study = multistart("double_pendulum", 16, workers=2, out=os.path.join(WORK, "pendulum"), progress=False)
print(f"{study.status}: {study.computed} starts solved on a {study.engine} of {study.workers} workers "
      f"in {time.perf_counter() - t0:.1f} s (the cluster's start included)")
for c in study.extra["cycles"]:
    print(f"cycle {c['cycle']}: {c['count']} of 16 starts, seeds {c['seeds']}, cost {c['cost']:.6f}, "
          f"largest Floquet multiplier {c['largest_multiplier']:.3f}")
display(Image(filename=str(save_cycles_figure(study, os.path.join(FIG_DIR, "pendulum_cycles.png")))))""")
md("""The table has a row per start; `cycles.parquet` a row per cycle. A study run again with
`resume=True` on its directory solves nothing that is done:""")
code("""print(read_table(study.directory)[["seed", "status", "iterations", "cost", "cycle"]].to_string(index=False))
again = multistart("double_pendulum", 16, workers=1, out=study.directory, resume=True, progress=False)
print("resumed:", study_progress(study.directory))""")
md("""## The walker's speed sweep

Nine target speeds from 1.6 to 2.4 m/s, chained: the problem's own speed (2.0) is solved cold with
the walker's whole recipe (about 240 iterations), and each other speed starts from its converged
neighbour toward 2.0 with the plan's warm recipe (Ipopt on the problem, then Newton). The table
below is the study `periodic-ocp sweep walker --param speed=1.6:2.4:9 --chain speed` left in
`data/walker_speed_sweep` (a minute or two on two cores; the notebook reads its table and solves
nothing): each point's start, iterations, the speed reached and the worst slide of a loaded
contact.""")
code("""sweep_table = read_table(os.path.join("data", "walker_speed_sweep"))
columns = ["speed", "start", "status", "iterations", "mean_cycle_rate", "com_speed_mean",
           "worst_loaded_slide_over_step"]
print(sweep_table[columns].to_string(index=False))
print(f"converged: {int(sweep_table['converged'].sum())} of {len(sweep_table)}")
fig, axes = plt.subplots(3, 1, figsize=(6.4, 6.4), sharex=True)
axes[0].plot(sweep_table["speed"], sweep_table["com_speed_mean"], "o-", label="reached")
axes[0].plot(sweep_table["speed"], sweep_table["speed"], "k--", lw=0.8, label="target")
axes[0].set_ylabel("speed (m/s)")
axes[0].legend()
axes[1].plot(sweep_table["speed"], 100 * sweep_table["worst_loaded_slide_over_step"], "o-")
axes[1].set_ylabel("worst loaded slide\\n(% of a step)")
axes[2].plot(sweep_table["speed"], sweep_table["mean_cycle_rate"], "o-")
axes[2].set_ylabel("mean-cycle rate")
axes[2].set_xlabel("target speed (m/s)")
fig.tight_layout()
path = os.path.join(FIG_DIR, "walker_speed_sweep.png")
fig.savefig(path, dpi=100)
plt.close(fig)
display(Image(filename=path))""")
nb["cells"] = cells
nb.metadata["kernelspec"] = {"name": "python3", "display_name": "Python 3", "language": "python"}

if __name__ == "__main__":
    if sys.argv[1:2] == ["--data"]:
        print("stored", store(sys.argv[2]))
    nbf.write(nb, "notebooks/studies.ipynb")
    print("wrote notebooks/studies.ipynb")
