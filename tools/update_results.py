"""Copy benchmarks/results/summary.md into the documentation's results page and the README.

Run from the repository root after ``python -m benchmarks.run_all``, so the documentation and the
README quote the measured numbers and nothing else:

* ``docs/results.md`` gets the summary's tables between its results markers, every row with the
  benchmark that makes it (``python -m benchmarks.NAME``), and that benchmark's machine and date
  as its ``benchmarks/results/NAME.json`` records them (:func:`results_page_block`);
* ``README.md`` gets the rows of the summary's first table whose quantity starts with one of
  :data:`README_ROWS`, under that table's header, between its own markers (no dates there).
"""

import json
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
RESULTS = ROOT / "benchmarks" / "results"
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

# which benchmark makes a row of the summary, by the start of its quantity (benchmarks/run_all.py
# writes the rows from these results files); the noise-floor table is bench_solve's
ROW_SOURCES = (
    (("oscillator, random starts", "median solve", "one-time build", "Hessian size", "Newton,", "Ipopt,",
      "Newton-SQP", "final-stage error", "noise floor eps", "1e-", "exact"), "solve"),
    (("grid optimum", "closed loop:", "paired difference"), "policy"),
    (("grid LMDP",), "lmdp"),
    (("selected inversion",), "posterior"),
    (("coupled oscillators", "per-iteration time"), "scaling"),
)
BENCHMARK_MODULES = {"solve": "bench_solve", "policy": "bench_policy", "lmdp": "bench_lmdp",
                     "posterior": "bench_posterior", "scaling": "bench_scaling"}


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


def row_source(row: str) -> str:
    """The benchmark (a key of BENCHMARK_MODULES) that makes a summary row or table header."""
    quantity = row.strip("| ").split("|", 1)[0].strip()
    for prefixes, name in ROW_SOURCES:
        if quantity.startswith(prefixes):
            return name
    raise SystemExit(f"no benchmark known for the summary row {row!r}: add its prefix to ROW_SOURCES")


def provenance(name: str) -> tuple[str, str, str]:
    """(command, machine, date) of a benchmark, from its results file."""
    record = json.loads((RESULTS / f"{name}.json").read_text())
    machine = record["machine"]
    return (f"`python -m benchmarks.{BENCHMARK_MODULES[name]}`", f"{machine['cpu']}, {machine['cores']} cores",
            record["date"][:10])


def results_page_block(summary: str) -> str:
    """The results page's block: the summary's text, every table row extended by the benchmark
    command that makes it and that benchmark's machine and date (from its results file)."""
    out, header = [], None
    for line in summary.splitlines():
        if not line.startswith("|"):
            header = None
            out.append(line)
        elif header is None:  # a table's header: the quantity column names the table's benchmark
            header = line
            out.append(line + " benchmark | machine | date |")
        elif set(line) <= set("|-"):  # the separator
            out.append(line + "---|---|---|")
        else:
            out.append(line + " {} | {} | {} |".format(*provenance(row_source(line))))
    return "\n".join(out)


def main() -> None:
    summary = (RESULTS / "summary.md").read_text().strip()
    for path, block in ((ROOT / "docs" / "results.md", results_page_block(summary)),
                        (ROOT / "README.md", readme_table(summary))):
        path.write_text(replace_between_markers(path.read_text(), block))
        print("updated", path.relative_to(ROOT))


if __name__ == "__main__":
    main()
