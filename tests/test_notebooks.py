"""The notebooks run headless, top to bottom, as a user would run them, and are committed with
their outputs (the documentation shows them)."""

from pathlib import Path

import pytest

nbformat = pytest.importorskip("nbformat")
nbclient = pytest.importorskip("nbclient")

NOTEBOOKS = Path(__file__).resolve().parent.parent / "notebooks"


@pytest.mark.parametrize("name, expected", [
    ("oscillator.ipynb", "15 of 15 converged"),
    ("walker.ipynb", "converged - gradient"),
    ("solo8.ipynb", "converged - gradient"),
    ("compare.ipynb", "ddp-far: cycle distance"),
    ("rotation.ipynb", "free period: T ="),
    ("legged_figures.ipynb", "anymal: converged"),
    ("studies.ipynb", "cycle 1: 13 of 16 starts"),
])
def test_notebook_executes(name, expected, tmp_path, monkeypatch):
    nb = nbformat.read(NOTEBOOKS / name, as_version=4)
    monkeypatch.setenv("PERIODIC_OCP_FIG_DIR", str(tmp_path))
    monkeypatch.setenv("MPLBACKEND", "Agg")
    client = nbclient.NotebookClient(nb, timeout=900, kernel_name="python3",
                                     resources={"metadata": {"path": str(NOTEBOOKS)}})
    client.execute()
    errors = [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", [])
              if o.get("output_type") == "error"]
    assert not errors
    figures = list(tmp_path.glob("**/*.png"))
    assert figures and all(f.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" for f in figures)
    text = "".join(o.get("text", "") for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", []))
    assert expected in text


@pytest.mark.parametrize("name", ["oscillator.ipynb", "walker.ipynb", "solo8.ipynb", "compare.ipynb", "rotation.ipynb",
                                  "legged_figures.ipynb", "studies.ipynb"])
def test_committed_notebook_carries_its_figures(name):
    """The documentation renders the committed outputs (it executes nothing): each notebook is
    saved executed (``tools/run_notebooks.py``), with its figures and without errors."""
    nb = nbformat.read(NOTEBOOKS / name, as_version=4)
    code = [c for c in nb.cells if c.cell_type == "code"]
    outputs = [o for c in code for o in c.get("outputs", [])]
    assert all(c.get("execution_count") for c in code), f"{name} is saved unexecuted"
    assert not [o for o in outputs if o.get("output_type") == "error"]
    assert any("image/png" in o.get("data", {}) for o in outputs), f"{name} has no figure"
