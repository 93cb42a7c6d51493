"""Problem-definition modules, each a pure factory ``make_problem(**params) -> Problem``.

Loadable by name with :func:`periodic_ocp.load_problem` (``load_problem("oscillator")``).
"""
