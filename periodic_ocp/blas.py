"""One cached BLAS thread limiter for the loops of small-block linear algebra.

For 2 x 2 to 23 x 23 blocks a multi-threaded BLAS only adds synchronisation overhead. A fresh
``threadpool_limits`` costs about 1 ms here (it rescans the loaded libraries); a cached
``ThreadpoolController`` costs about 10 us per use.
"""

from __future__ import annotations

from threadpoolctl import ThreadpoolController

_controller = None


def single_blas_thread():
    """Context manager limiting BLAS to one thread."""
    global _controller
    if _controller is None:
        _controller = ThreadpoolController()  # at first use, after numpy/scipy are loaded: it sees their BLAS
    return _controller.limit(limits=1, user_api="blas")
