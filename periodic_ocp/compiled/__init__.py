"""Compiled code: C generation of CasADi Functions, compiled once and cached on disk (their
provenance, integrity records and build directories), the compile queue and its worker
processes, the checks that a loaded library computes the Function it stands for, and fast
buffer calls of CasADi Functions. The rings and controlled models built on this layer are in
:mod:`periodic_ocp.ring`.

Modules: :mod:`~periodic_ocp.compiled.codegen` (C generation, the cache, background compiles),
:mod:`~periodic_ocp.compiled.keys` (cache directory, compiler, provenance),
:mod:`~periodic_ocp.compiled.integrity` (digests), :mod:`~periodic_ocp.compiled.pool` (the queue),
:mod:`~periodic_ocp.compiled.worker` (one compile in a process of its own),
:mod:`~periodic_ocp.compiled.tmpdirs` (build directories), :mod:`~periodic_ocp.compiled.checks`
(checks of a loaded library), :mod:`~periodic_ocp.compiled.fastcall` (buffer calls).
"""
