"""Problem-definition modules, installed as the package ``periodic_ocp.problems``.

Each module (or subpackage) exports a pure factory ``make_problem(**params) -> Problem`` and, when
it has advice on solving it, ``solve_plan(**params) -> SolvePlan`` with the same parameters. They
are loadable by name with :func:`periodic_ocp.load_problem` (``load_problem("oscillator")``) and
:func:`periodic_ocp.load_plan`.

Registered here: ``oscillator`` (the paper's 2-D oscillator), ``coupled_oscillators`` (k coupled
copies of it, n = 2k: the scaling-in-n family of ``benchmarks/bench_scaling.py``), ``walker``
(the paper's 23-D planar walker, a subpackage), ``solo8`` (example-robot-data's Solo-8
trotting in the sagittal plane, 29-D), ``pendulum_rotation`` (a damped pendulum driven to keep
turning: a winding angle, 2-D) and ``double_pendulum`` (example-robot-data's double pendulum, its
first link kept turning: two winding angles and two motor filters, 6-D). A module in this directory is registered by
being here (:func:`periodic_ocp.available_problems` lists it); a subpackage must also be named in
``setup.cfg``'s ``packages``.
"""
