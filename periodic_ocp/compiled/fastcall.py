"""Low-overhead numeric calls of CasADi Functions through their buffer interface.

Calling a ``casadi.Function`` with numpy arrays converts every output to a DM and then back to
numpy, which costs more than evaluating the ring itself (measured on the oscillator's mapped edge
Function, N = 150: 165 us call + 130 us conversions against 64 us through the buffer). The Newton
loop calls the same Functions with the same shapes every iteration, so it evaluates them into
preallocated arrays instead.
"""

from __future__ import annotations

import casadi as ca
import numpy as np


class BufferedFunction:
    """Evaluate ``f`` into fixed numpy buffers. All inputs and outputs must be dense.

    ``__call__(*inputs)`` takes arrays of each input's shape (copied in) and returns the output
    arrays with each output's shape, column-major like CasADi. The returned arrays are the
    buffers themselves: the next call overwrites them, so copy what you keep.
    """

    def __init__(self, f: ca.Function):
        for i in range(f.n_out()):
            if f.nnz_out(i) != f.numel_out(i):
                raise ValueError(f"{f.name()}: output {i} must be dense for buffered evaluation")
        for i in range(f.n_in()):
            if f.nnz_in(i) != f.numel_in(i):
                raise ValueError(f"{f.name()}: input {i} must be dense for buffered evaluation")
        self.function = f
        self._buf, self._eval = f.buffer()
        self._in = [np.zeros(f.nnz_in(i)) for i in range(f.n_in())]
        self._out = [np.zeros(f.nnz_out(i)) for i in range(f.n_out())]
        for i, a in enumerate(self._in):
            self._buf.set_arg(i, memoryview(a))
        for i, a in enumerate(self._out):
            self._buf.set_res(i, memoryview(a))
        self._out_views = [a.reshape(f.size_out(i), order="F") for i, a in enumerate(self._out)]

    def __call__(self, *inputs):
        for dst, src in zip(self._in, inputs):
            # CasADi's storage is column-major: flatten the way it reads
            np.copyto(dst, np.ravel(src, order="F"))
        self._eval()
        if self._buf.ret() != 0:
            raise FloatingPointError(f"{self.function.name()}: evaluation failed")
        return self._out_views
