"""The README is a manual whose Python runs as written.

Its ``python`` blocks are executed in order, in one namespace, in a temporary working directory,
as a reader would paste them; a block whose fence says ``python no-run`` is skipped (the README
says which and why). The rest of the README's promises are checked as text: its length, its
Architecture section, its set-up commands, and that its results table quotes the benchmarks.
"""

import re
from pathlib import Path


ROOT = Path(__file__).resolve().parent.parent
README = ROOT / "README.md"
FENCE = re.compile(r"^```([^\n`]*)\n(.*?)^```\s*$", re.S | re.M)


def readme_blocks():
    """(info string, code) of every fenced block of the README, in order."""
    return [(m.group(1).strip(), m.group(2)) for m in FENCE.finditer(README.read_text())]


def python_blocks():
    """The README's Python blocks as (runnable, code)."""
    return [(info.split()[1:] != ["no-run"], code) for info, code in readme_blocks()
            if info.split()[:1] == ["python"]]


def test_readme_python_blocks_run(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("MPLBACKEND", "Agg")
    blocks = python_blocks()
    runnable = [code for run, code in blocks if run]
    assert len(runnable) >= 2
    namespace = {"__name__": "__readme__"}
    for k, code in enumerate(runnable):
        exec(compile(code, f"README.md python block {k + 1}", "exec"), namespace)
    assert namespace["result"].converged and namespace["mine"].converged
    assert (tmp_path / "osc.npz").exists()


def test_readme_skips_only_what_it_says():
    text = README.read_text()
    skipped = [code for run, code in python_blocks() if not run]
    if skipped:
        assert "no-run" in FENCE.sub("", text), "the README must say which blocks do not run"
    infos = {info for info, _ in readme_blocks() if info.startswith("python")}
    assert infos <= {"python", "python no-run"}


def test_readme_is_a_manual():
    text = README.read_text()
    lines = text.splitlines()
    assert len(lines) <= 250
    assert "## Architecture" in text
    architecture = text.split("## Architecture", 1)[1].split("\n## ", 1)[0]
    for stage in ("problem", "ring", "mean", "posterior", "gains", "policy", "simulation"):
        assert stage in architecture
    assert "| part |" in architecture and "Adding a problem" in architecture
    assert not re.search(r"\b20\d\d-[01]\d-[0-3]\d\b", text), "no dates in the README"


def test_readme_setup_commands_are_what_ci_runs():
    text = README.read_text()
    test_command = 'python3 -m pip install ".[test]" && python3 -m pytest'
    assert test_command in text
    assert test_command in (ROOT / ".ci" / "run").read_text()
    assert 'python3 -m pip install ".[notebooks]" && periodic-ocp solve oscillator' in text
    assert "python3 -m sphinx -W --keep-going -b html docs docs/_build/html" in text


def test_readme_results_quote_the_benchmarks():
    text = README.read_text()
    table = text.split("<!-- results:start -->", 1)[1].split("<!-- results:end -->", 1)[0]
    rows = [line for line in table.strip().splitlines() if line.startswith("|")]
    assert len(rows) > 3
    summary = (ROOT / "benchmarks" / "results" / "summary.md").read_text().splitlines()
    for row in rows:
        assert row in summary, f"not in benchmarks/results/summary.md: {row}"
