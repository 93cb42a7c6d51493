"""The ``periodic-ocp`` command: ``main`` (the console script), one module per command
(:mod:`periodic_ocp.cli.solve`, :mod:`periodic_ocp.cli.simulate`, :mod:`periodic_ocp.cli.commands`
for lmdp, plot and compare), the parser (:mod:`periodic_ocp.cli.parser`) and what the commands share
(:mod:`periodic_ocp.cli.common`).

Exit status: 0 when the work converged, 1 when a solve did not converge (the result file is still
written, with its status), 2 for bad usage or bad input (a message naming the field, no traceback).
``solve --out`` is validated before any work (exit 2 at once). If the write still fails after the
solve (the directory removed or made read-only meanwhile, the disk full), the result is saved to a
fallback file with a unique name in the current directory (else the temporary directory), stderr
says where, and the exit status is 2: the output the user asked for does not exist, so a script
must not take the run as a success, and 2 (a fault of the given path) keeps 1 meaning "did not
converge"; the fallback file holds the solve, so nothing is lost.
``--json`` prints exactly one JSON object on stdout; logs and progress go to stderr.
"""

from .main import main

__all__ = ["main"]
