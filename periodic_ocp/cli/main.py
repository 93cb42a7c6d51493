"""The ``periodic-ocp`` command's entry point: the parsed command run, its errors turned into
exit statuses (the package's docstring lists them)."""

from __future__ import annotations

import logging
import sys

from .commands import compare_command, lmdp_command, plot_command
from .common import EXIT_BAD_INPUT, EXIT_INTERRUPTED
from .parser import build_parser
from .simulate import simulate_command
from .solve import solve_command
from .studies import multistart_command, sweep_command
from ..compiled.codegen import cancel_compiles
from ..errors import PeriodicOCPError

COMMANDS = {"solve": solve_command, "simulate": simulate_command, "lmdp": lmdp_command,
            "plot": plot_command, "compare": compare_command, "sweep": sweep_command,
            "multistart": multistart_command}


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO if getattr(args, "verbose", False) else logging.WARNING,
                        format="%(message)s", stream=sys.stderr)
    logging.getLogger("periodic_ocp.codegen").setLevel(logging.INFO)  # one-time compiles: progress
    try:
        return COMMANDS[args.command](args)
    except PeriodicOCPError as exc:
        print(f"periodic-ocp {args.command}: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        cancel_compiles()  # background compilers would otherwise hold the exit until they finish
        print(f"periodic-ocp {args.command}: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED

