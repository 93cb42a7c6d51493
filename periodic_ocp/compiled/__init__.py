"""The compiled-code layer: C generation of the ring's and the discrete models' CasADi Functions,
their on-disk cache and provenance records, loading and checking the libraries, and the rings and
controlled models built in this process.

Modules: :mod:`~periodic_ocp.compiled.codegen` (C generation, the cache, background compiles),
:mod:`~periodic_ocp.compiled.checks` (checks of a loaded library),
:mod:`~periodic_ocp.compiled.libraries` (a ring's libraries and its compiled evaluators),
:mod:`~periodic_ocp.compiled.models` (the compiled controlled models),
:mod:`~periodic_ocp.compiled.rings` (the in-process ring cache, rebinding, the gains' models).
"""

from .codegen import cancel_compiles
from .libraries import CompiledEvaluators, compiled_ring
from .models import compiled_model
from .rings import can_rebind, compile_seconds, gains_model, rebind, ring_for, start_compiles

__all__ = ["ring_for", "start_compiles", "gains_model", "compile_seconds", "rebind", "can_rebind",
           "compiled_ring", "compiled_model", "CompiledEvaluators", "cancel_compiles"]
