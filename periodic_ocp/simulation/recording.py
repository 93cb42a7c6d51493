"""Where a simulation's recorded states go: in memory (one (K, R, n) array, its size checked
first), to an ``.npy`` file chunk by chunk (the disk's free space checked first; a temporary file
renamed when the run ends, removed if it fails), or only to a callback, chunk by chunk.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from pathlib import Path
from typing import Callable, Optional

import numpy as np

from ..errors import InputError
from ..memory import available_bytes, format_bytes, require_memory
from ..outputs import check_out_path, replace_checked
from ..validation import integer

StatesCallback = Callable[[int, np.ndarray], None]

CHUNK_BYTES = 32 * 2 ** 20  # default size of one chunk of recorded states (chunk_records=None)


class StateRecorder:
    """Where the recorded states go: records 0 .. K-1 (K = steps // record_every + 1, record 0 =
    the start X (R, n)) are filled into a buffer of at most ``chunk`` records, and each filled
    chunk is handed on (written to the states file, given to ``on_states``).

    In memory the buffer is a window of the one (K, R, n) store (so the store is filled in place);
    otherwise it is one (chunk, R, n) array reused for every chunk, the only states held. Every
    size is checked before the run: the store or the buffer against the available memory, the
    file against the disk's free space.
    """

    def __init__(self, X: np.ndarray, steps: int, record_every: int, keep: bool, path, on_states,
                 chunk: Optional[int]):
        R, n = X.shape
        self.K = K = steps // record_every + 1
        row = R * n * X.itemsize
        if on_states is not None and not callable(on_states):
            raise InputError("on_states", f"must be a callable on_states(first, chunk), got {on_states!r}")
        if path is not None and not keep:
            raise InputError("states_path", "was given with keep_states=False; drop one of them "
                                            "(keep_states=False keeps no states anywhere)")
        self.path = self.tmp = self.fh = None
        self.store = self.buffer = None
        self.on_states = on_states
        if chunk is not None:
            self.chunk = min(integer("chunk_records", chunk, 1), K)
        elif path is None and on_states is None:
            self.chunk = K  # in memory only: the store is one window
        else:  # 32 MiB, or an eighth of the available memory if less
            have = available_bytes()
            size = CHUNK_BYTES if have is None else min(CHUNK_BYTES, have // 8)
            self.chunk = max(1, min(K, size // max(row, 1)))
        if keep and path is None:
            self.store = _state_store(X, steps, record_every)
        elif keep or on_states is not None:
            if path is not None:
                self.path = _states_target(path, K * row)
            require_memory("chunk_records", self.chunk * row,
                           f"a chunk of {self.chunk} x {R} x {n} recorded states",
                           "pass a smaller chunk_records")
            self.buffer = np.empty((self.chunk, R, n))
        self.active = self.store is not None or self.buffer is not None
        if not self.active:
            return
        if self.path is not None:
            self.fh, self.tmp = _open_npy(self.path, (K, R, n))
        self.first = 0      # the first record of the chunk being filled
        try:
            self._window()
            self.put(0, X)
        except BaseException:  # on_states refused the first chunk: no temporary file left
            self.close()
            raise

    def _window(self) -> None:
        size = min(self.chunk, self.K - self.first)
        self.window = (self.store[self.first:self.first + size] if self.store is not None
                       else self.buffer[:size])

    def put(self, j: int, X: np.ndarray) -> None:
        self.window[j - self.first] = X
        if j - self.first + 1 == len(self.window):
            self._hand_on()

    def record(self, j: int, X: np.ndarray) -> None:
        """Record j (the state after step ``j * record_every``), X (R, n)."""
        if self.active:
            self.put(j, X)

    def _hand_on(self) -> None:
        chunk = self.window
        if self.fh is not None:
            self.fh.write(np.ascontiguousarray(chunk).data)
        if self.on_states is not None:
            view = chunk.view()
            view.flags.writeable = False
            self.on_states(self.first, view)
        self.first += len(chunk)
        if self.first < self.K:
            self._window()

    def finish(self) -> tuple[Optional[np.ndarray], Optional[str]]:
        """After the last record: (Rollouts.states, Rollouts.states_path)."""
        if self.active and self.first != self.K:  # pragma: no cover -- every record is put
            raise RuntimeError(f"recorded {self.first} of {self.K} states")
        if self.fh is None:
            return self.store, None
        self.fh.close()
        self.fh = None
        replace_checked(self.tmp, self.path, "states_path")  # on failure close() removes the temporary file
        self.tmp = None
        return np.load(self.path, mmap_mode="r"), str(self.path)

    def close(self) -> None:
        """Remove the temporary states file of a run that did not finish."""
        if self.fh is not None:
            self.fh.close()
            self.fh = None
        if self.tmp is not None:
            try:
                os.unlink(self.tmp)
            except OSError:
                pass
            self.tmp = None


def _state_store(X: np.ndarray, steps: int, record_every: int) -> np.ndarray:
    """The (K, R, n) array of recorded states, K = steps // record_every + 1, with row 0 = X (R, n);
    InputError("record_every") before allocating when it would not fit in the available memory."""
    K = steps // record_every + 1
    needed = K * X.size * X.itemsize
    require_memory("record_every", needed, f"storing {K} x {X.shape[0]} x {X.shape[1]} states",
                   "record fewer states (a larger record_every, fewer steps or rollouts), write them "
                   "to disk with states_path=..., or pass keep_states=False to keep only the running "
                   "statistics")
    store = np.empty((K,) + X.shape)
    store[0] = X
    return store


def _states_target(path, needed: int) -> Path:
    """The states file ``path`` (.npy: new or a regular file, in an existing directory, as
    :func:`periodic_ocp.outputs.check_out_path` checks) after checking that the disk there has
    ``needed`` bytes free; InputError("states_path") otherwise."""
    text = str(path).strip() if path is not None else ""
    target = Path(text)
    if not text or target.suffix != ".npy" or target.is_dir():
        raise InputError("states_path", f"must be a file path ending in .npy, got {str(path)!r}")
    check_out_path(target, "states_path")
    free = shutil.disk_usage(target.parent).free
    if needed > free:
        raise InputError("states_path", f"the recorded states need about {format_bytes(needed)} "
                                        f"({needed} bytes) but {format_bytes(free)} ({free} bytes) is "
                                        f"free in {str(target.parent)!r}; record fewer states (a larger "
                                        "record_every) or choose another disk")
    return target


def _open_npy(path: Path, shape: tuple) -> tuple:
    """A temporary file beside ``path`` holding the .npy header of a C-ordered float64 array of
    ``shape``, open for appending its data: (file, temporary path)."""
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    fh = os.fdopen(fd, "wb")
    try:
        np.lib.format.write_array_header_1_0(fh, {"descr": np.lib.format.dtype_to_descr(np.dtype(float)),
                                                  "fortran_order": False, "shape": tuple(int(d) for d in shape)})
    except BaseException:
        fh.close()
        os.unlink(tmp)
        raise
    return fh, tmp
