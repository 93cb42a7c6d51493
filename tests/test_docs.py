"""The documentation site builds with warnings as errors and shows what it promises.

The build is the README's command (``python3 -m sphinx -W --keep-going -b html docs OUT``) into a
temporary folder: the pages, the three notebooks with their committed figures, and the API
reference generated from the docstrings of every module of ``periodic_ocp``.
"""

import re
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("sphinx")
pytest.importorskip("myst_nb")
pytest.importorskip("furo")

ROOT = Path(__file__).resolve().parent.parent
DOCS = ROOT / "docs"
NOTEBOOKS = ("oscillator", "walker", "compare")
DATE = re.compile(r"\b20\d\d-[01]\d-[0-3]\d\b")


@pytest.fixture(scope="module")
def site(tmp_path_factory):
    out = tmp_path_factory.mktemp("docs")
    html = out / "html"
    run = subprocess.run([sys.executable, "-m", "sphinx", "-W", "--keep-going", "-b", "html",
                          "-d", str(out / "doctrees"), str(DOCS), str(html)],
                         cwd=ROOT, capture_output=True, text=True, timeout=900)
    assert run.returncode == 0, run.stdout[-4000:] + run.stderr[-8000:]
    return html


def test_docs_build_without_warnings(site):
    assert (site / "index.html").exists()
    for page in ("guide", "architecture", "method", "results", "walker", "comparisons", "api"):
        assert (site / f"{page}.html").exists(), page


def test_docs_show_the_notebooks_with_figures(site):
    for name in NOTEBOOKS:
        page = (site / "notebooks" / f"{name}.html").read_text()
        assert "<img" in page, f"the {name} notebook is rendered without its figures"


def test_docs_api_reference_covers_the_package(site):
    import periodic_ocp.solver  # noqa: F401  (the reference is generated from imported modules)

    api = site / "api"
    for module in ("periodic_ocp", "periodic_ocp.solver", "periodic_ocp.ring",
                   "periodic_ocp.policy", "periodic_ocp.result"):
        assert (api / f"{module}.html").exists(), module
    assert "solve" in (api / "periodic_ocp.solver.html").read_text()


def test_no_dates_in_python_sources():
    skip = {".git", "build", "_build", "dist", "__pycache__"}
    dated = []
    for path in ROOT.rglob("*.py"):
        if skip & set(path.relative_to(ROOT).parts) or ".egg-info" in str(path):
            continue
        for k, line in enumerate(path.read_text(errors="replace").splitlines(), 1):
            if DATE.search(line):
                dated.append(f"{path.relative_to(ROOT)}:{k}")
    assert not dated, "dates belong in git and in docs/, not in code: " + ", ".join(dated)
