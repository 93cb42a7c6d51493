"""Execute the notebooks top to bottom and save them with their outputs, figures included.

Run from the repository root after regenerating them (``python3 tools/make_*_notebook.py``):
``python3 tools/run_notebooks.py [NAME ...]`` (default: every notebook in ``notebooks/``). The
documentation renders the committed outputs without executing anything, so a notebook whose
code changed is executed and saved again here. Each runs as a user would run it from
``notebooks/``, but in a temporary folder that links ``notebooks/data``, so that the figure files
it writes (``figures/``) do not land in the repository: the figures are in the saved outputs.
"""

import os
import sys
import tempfile
import time
from pathlib import Path

import nbclient
import nbformat

NOTEBOOKS = Path(__file__).resolve().parent.parent / "notebooks"


def run(path: Path, workdir: str, timeout: int = 1800) -> None:
    """Execute the notebook at ``path`` in ``workdir`` and write it back with its outputs."""
    nb = nbformat.read(path, as_version=4)
    t0 = time.perf_counter()
    nbclient.NotebookClient(nb, timeout=timeout, kernel_name="python3",
                            resources={"metadata": {"path": workdir}}).execute()
    nbformat.write(nb, path)
    print(f"executed {path.name} in {time.perf_counter() - t0:.0f} s")


def main(names) -> None:
    paths = [NOTEBOOKS / f"{name.removesuffix('.ipynb')}.ipynb" for name in names] or sorted(NOTEBOOKS.glob("*.ipynb"))
    for name in ("MPLBACKEND", "PERIODIC_OCP_FIG_DIR"):
        os.environ.pop(name, None)
    with tempfile.TemporaryDirectory() as workdir:
        os.symlink(NOTEBOOKS / "data", Path(workdir) / "data")
        for path in paths:
            run(path, workdir)


if __name__ == "__main__":
    main(sys.argv[1:])
