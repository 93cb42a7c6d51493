"""Copy benchmarks/results/summary.md into the documentation's results page and the README.

Run from the repository root after ``python -m benchmarks.run_all``, so the documentation and the
README quote the measured numbers and nothing else:

* ``docs/results.md`` gets the whole summary (machines, dates, every table) between its results
  markers;
* ``README.md`` gets the rows of the summary's first table whose quantity starts with one of
  :data:`README_ROWS`, under that table's header, between its own markers (no dates there).
"""

from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
START, END = "<!-- results:start -->", "<!-- results:end -->"

# the quantities the README's short table quotes, in the summary's own order
README_ROWS = (
    "oscillator, random starts reaching the cycle",
    "median solve from a random start",
    "Hessian size, nonzeros",
    "Newton, exact Hessian:",
    "Newton, Gauss-Newton:",
    "grid optimum, average cost rate",
    "closed loop: mixture, chain gains",
    "grid LMDP 201 x 201",
    "selected inversion, k=20",
)


def replace_between_markers(text: str, block: str) -> str:
    """``text`` with what stands between the results markers replaced by ``block``."""
    head, found, rest = text.partition(START)
    _, found_end, tail = rest.partition(END)
    if not found or not found_end:
        raise SystemExit(f"the markers {START} ... {END} are missing")
    return f"{head}{START}\n{block}\n{END}{tail}"


def readme_table(summary: str) -> str:
    """The README's short table: the first table's header and its rows in README_ROWS."""
    lines = summary.splitlines()
    first = next(i for i, line in enumerate(lines) if line.startswith("|"))
    table = []
    for line in lines[first:]:
        if not line.startswith("|"):
            break
        table.append(line)
    header, rows = table[:2], table[2:]
    picked = [row for row in rows if row.strip("| ").startswith(README_ROWS)]
    return "\n".join(header + picked)


def main() -> None:
    summary = (ROOT / "benchmarks" / "results" / "summary.md").read_text().strip()
    for path, block in ((ROOT / "docs" / "results.md", summary),
                        (ROOT / "README.md", readme_table(summary))):
        path.write_text(replace_between_markers(path.read_text(), block))
        print("updated", path.relative_to(ROOT))


if __name__ == "__main__":
    main()
