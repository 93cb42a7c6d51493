"""The documentation site builds with warnings as errors and shows what it promises.

The build is the README's command (``python3 -m sphinx -W --keep-going -b html docs OUT``) into a
temporary folder: the manual's pages in its four parts (tutorial, how-to guides, reference,
explanation), the notebooks with their committed figures, and the API reference generated from
the docstrings of every module of ``periodic_ocp``. The manual carries no history (no dated
lines outside the results page, whose rows name their machine and date), and the results page's
generated block is what ``tools/update_results.py`` makes from ``benchmarks/results/summary.md``.
"""

import importlib.util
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
NOTEBOOKS = ("oscillator", "walker", "solo8", "legged_figures", "rotation", "compare", "studies")
# the index's four toctree captions and the pages each lists
PARTS = {
    "Tutorial": ("tutorial",) + tuple(f"notebooks/{name}" for name in NOTEBOOKS),
    "How-to guides": ("write-a-problem", "runtime-parameters", "legged", "winding", "free-period", "studies", "recipes",
                      "compile-cache", "comparisons", "result-files"),
    "Reference": ("api", "cli", "options", "result-format", "statuses", "problems", "architecture", "results"),
    "Explanation": ("method", "gains", "policies", "singular-noise"),
}
# pages reached through another page's toctree: the shipped problems' own pages
CHILD_PAGES = ("walker", "solo8", "rotation")
# the one page whose rows carry their machine and date
DATED_PAGES = ("results.md",)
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
    pages = [page for part in PARTS.values() for page in part] + list(CHILD_PAGES)
    for page in pages:
        assert (site / f"{page}.html").exists(), page


def test_docs_index_has_the_four_parts():
    index = (DOCS / "index.md").read_text()
    trees = re.findall(r"```\{toctree\}\n(.*?)```", index, re.S)
    captions = {}
    for tree in trees:
        caption = re.search(r"^:caption: (.+)$", tree, re.M)
        entries = tuple(line.strip() for line in tree.splitlines() if line.strip() and not line.startswith(":"))
        captions[caption.group(1) if caption else None] = entries
    assert captions == PARTS


def test_docs_manual_pages_carry_no_history():
    dated = []
    for path in sorted(DOCS.rglob("*.md")):
        if path.name in DATED_PAGES or "_build" in path.parts:
            continue
        for k, line in enumerate(path.read_text().splitlines(), 1):
            if DATE.search(line):
                dated.append(f"{path.relative_to(ROOT)}:{k}")
    assert not dated, "history belongs in CHANGELOG.md, not in the manual: " + ", ".join(dated)


def test_docs_results_block_is_the_summary():
    spec = importlib.util.spec_from_file_location("update_results", ROOT / "tools" / "update_results.py")
    tool = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(tool)
    summary = (ROOT / "benchmarks" / "results" / "summary.md").read_text().strip()
    page = (DOCS / "results.md").read_text()
    block = page.split(tool.START, 1)[1].split(tool.END, 1)[0]
    assert block.strip() == tool.results_page_block(summary).strip(), "run python3 tools/update_results.py"
    rows = [line for line in block.splitlines() if line.startswith("|") and not set(line) <= set("|-")]
    assert len(rows) > 3
    for row in rows[1:]:
        if "benchmark | machine | date" in row:
            continue  # a table's header
        assert "`python -m benchmarks." in row and DATE.search(row), row


def test_docs_show_the_notebooks_with_figures(site):
    for name in NOTEBOOKS:
        page = (site / "notebooks" / f"{name}.html").read_text()
        assert "<img" in page, f"the {name} notebook is rendered without its figures"


def test_docs_api_reference_covers_the_package(site):
    """One page per package, every module of the package documented on it (its anchor there),
    each object on its defining module's section."""
    api = site / "api"
    package = ROOT / "periodic_ocp"
    missing = []
    for path in sorted(package.rglob("*.py")):
        parts = path.relative_to(ROOT).with_suffix("").parts
        if parts[-1] == "__main__":
            continue
        module = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
        page = api / (".".join(parts[:-1]) + ".html")
        if not page.exists() or f'id="module-{module}"' not in page.read_text():
            missing.append(module)
    assert not missing, missing
    solver = (api / "periodic_ocp.solver.html").read_text()
    assert 'id="periodic_ocp.solver.pipeline.solve"' in solver and 'id="periodic_ocp.front.solve"' in (
        api / "periodic_ocp.html").read_text()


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
