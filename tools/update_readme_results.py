"""Copy benchmarks/results/summary.md into README.md between the results markers.

Run after ``python -m benchmarks.run_all`` (from the repository root), so the README quotes the
measured numbers and nothing else.
"""

from pathlib import Path

root = Path(__file__).resolve().parent.parent
readme = root / "README.md"
summary = (root / "benchmarks" / "results" / "summary.md").read_text().strip()
text = readme.read_text()
start, end = "<!-- results:start -->", "<!-- results:end -->"
head, _, rest = text.partition(start)
_, _, tail = rest.partition(end)
readme.write_text(f"{head}{start}\n{summary}\n{end}{tail}")
print("README results updated")
