"""One cached BLAS thread limiter for the loops of small-block linear algebra.

For 2 x 2 to 23 x 23 blocks a multi-threaded BLAS only adds synchronisation overhead. A fresh
``threadpool_limits`` costs about 1 ms here (it rescans the loaded libraries); a cached
``ThreadpoolController`` costs about 10 us per use.
"""

from __future__ import annotations

import contextlib

from threadpoolctl import ThreadpoolController

_controller = None


def single_blas_thread(enabled: bool = True):
    """Context manager limiting BLAS to one thread (a no-op when ``enabled`` is false). The
    block loops do thousands of k x k products and solves; for such small blocks a
    multi-threaded BLAS only adds synchronisation overhead (measured: 2.7x to 3x faster at
    N = 1000 with one core busy, no difference on an idle machine)."""
    if not enabled:
        return contextlib.nullcontext()
    global _controller
    if _controller is None:
        _controller = ThreadpoolController()  # at first use, after numpy/scipy are loaded: it sees their BLAS
    return _controller.limit(limits=1, user_api="blas")
