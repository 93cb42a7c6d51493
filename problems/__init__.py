"""Problem-definition modules, installed as the package ``periodic_ocp.problems``.

Each module (or subpackage) exports a pure factory ``make_problem(**params) -> Problem`` and, when
it has advice on solving it, ``solve_plan(**params) -> SolvePlan`` with the same parameters. They
are loadable by name with :func:`periodic_ocp.load_problem` (``load_problem("oscillator")``) and
:func:`periodic_ocp.load_plan`.
"""
