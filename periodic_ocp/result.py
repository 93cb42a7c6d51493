"""The result object of a solve, and its file format (``.npz`` without pickle, JSON metadata).

File format, version 2: a numpy ``.npz`` archive holding the arrays below plus ``metadata``, a
0-d unicode array with a JSON object: ``format`` ("periodic_ocp.result"), ``version``, the scalar
fields, the problem's name, parameters, state names and source (``problem_source``: a registered
name, or a file path with the SHA-256 of its source), the options, the SHA-256 of every array
(dtype, shape and bytes) and ``metadata_sha256``, the SHA-256 of the rest of the metadata
(:func:`metadata_digest`), so a truncated or edited file is refused rather than half-read. The
checksums prove integrity, not trust: loading a file never runs code, and the problem it names is
rebuilt by :func:`periodic_ocp.loading.problem_for_result`. ``problem_fingerprint`` (optional:
files written before it existed leave it out, and load with ``{}``) is what that rebuild is
checked against: the problem's a(x), B(x), q(x) and sigma at a few of the cycle's nodes
(:func:`problem_fingerprint`), so that a result is not used with a problem edited since its solve
(:func:`fingerprint_difference`). Files are written to a temporary name
unique to the writer (``.NAME.<pid>.<random>.tmp`` in the same directory) and renamed over the
target, so a failed save never leaves a partial file, two concurrent writers never collide, and a
concurrent reader always loads one complete file or the other. :func:`check_out_path` validates a
target before any work; :func:`save_with_fallback` keeps a result whose target fails at write time.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
import secrets
import tempfile
from pathlib import Path
from typing import Any, Optional

import numpy as np

from .errors import InputError, ResultFileError
from .result_types import Status
from .winding import validate as validate_winding

FORMAT = "periodic_ocp.result"
VERSION = 2
HISTORY_KEYS = ("iter", "cost", "grad_inf", "step_inf", "alpha", "reg", "cons_inf", "time", "stage", "period")
ARRAY_FIELDS = ("means", "controls", "cov", "cov_next", "gains_ring", "gains_chain", "gains_riccati", "multipliers",
           "closure_P", "closure_c")
SCALAR_FIELDS = ("message", "iterations", "cost", "cost_rate", "N", "period", "n", "m", "problem_name",
            "problem_params", "state_names", "options", "continuation_periods", "continuation_floors",
            "problem_spec", "hessian_nnz",
            "hessian_shape", "build_seconds", "solve_seconds", "posterior_seconds", "compile_seconds",
            "ridge_shift")


@dataclasses.dataclass(frozen=True)
class RingResult:
    """Everything a solve produced. Arrays are read-only.

    status: :class:`Status`; ``converged`` is True only for ``Status.CONVERGED``.
    means: (N, n) the limit cycle (posterior means). controls: (N, m) feed-forward controls.
    cov: (N, n, n) marginals ``S_i``; cov_next: (N, n, n) ``S_{i+1,i} = cov(x_{i+1}, x_i)`` (node
    N's coordinates are node 0's, before the closure). gains_ring, gains_chain: (N, n, n) feedback
    gains (ring conditional / unrolled chain), already mapped through the closure. These four are
    None unless converged. multipliers: (N, r) in the exact singular-noise mode, else None.
    history: one dict per Newton/Ipopt iteration (keys ``HISTORY_KEYS``).
    cost: l at the means; cost_rate: ``cost / period`` (the mean cycle's rate, *not* the
    stochastic average cost, which comes from :mod:`periodic_ocp.simulate`).
    problem_spec: the name or path the problem was loaded by, if known. problem_source: where the
    problem came from (:func:`periodic_ocp.loading.problem_source`: a registered name, or a file
    and the SHA-256 of its source), what :func:`periodic_ocp.loading.problem_for_result` rebuilds
    it from. problem_fingerprint: the problem's drift, noise, cost and sigma at a few of the
    means (:func:`problem_fingerprint`), what the rebuilt problem is checked against; ``{}``
    when not recorded (a file written before it existed).
    """

    status: Status
    message: str
    iterations: int
    history: tuple
    means: np.ndarray
    controls: np.ndarray
    cost: float
    cost_rate: float
    N: int
    period: float
    n: int
    m: int
    problem_name: str
    problem_params: dict  # problem_spec (below): the name or path it was loaded by, if known
    state_names: tuple
    options: dict
    closure_P: np.ndarray
    closure_c: np.ndarray
    continuation_periods: tuple = ()
    continuation_floors: tuple = ()
    problem_spec: str = ""
    hessian_nnz: int = 0
    hessian_shape: tuple = (0, 0)
    build_seconds: float = 0.0
    solve_seconds: float = 0.0
    posterior_seconds: float = 0.0
    compile_seconds: float = 0.0  # part of build_seconds spent compiling C (0: from the cache)
    ridge_shift: float = 0.0
    runtime_params: dict = dataclasses.field(default_factory=dict)  # Problem.runtime_params' values
    # where the problem came from (periodic_ocp.loading.problem_source); {}: not recorded
    problem_source: dict = dataclasses.field(default_factory=dict)
    # the problem's values at a few nodes of the cycle (problem_fingerprint); {}: not recorded
    problem_fingerprint: dict = dataclasses.field(default_factory=dict)
    # the free period's search that chose this period (periodic_ocp.period_search); {}: none
    period_search: dict = dataclasses.field(default_factory=dict)
    # the problem's winding coordinates {name: turn} (Problem.winding), for plots; {}: none
    winding: dict = dataclasses.field(default_factory=dict)
    multipliers: Optional[np.ndarray] = None
    cov: Optional[np.ndarray] = None
    cov_next: Optional[np.ndarray] = None
    gains_ring: Optional[np.ndarray] = None
    gains_chain: Optional[np.ndarray] = None
    gains_riccati: Optional[np.ndarray] = None  # floor mode only

    def __post_init__(self):
        object.__setattr__(self, "status", Status(self.status))
        for name in ARRAY_FIELDS:
            a = getattr(self, name)
            if a is not None:
                a = np.array(a, dtype=float)
                a.setflags(write=False)
                object.__setattr__(self, name, a)
        object.__setattr__(self, "state_names", tuple(self.state_names))
        object.__setattr__(self, "hessian_shape", tuple(int(s) for s in self.hessian_shape))
        object.__setattr__(self, "continuation_periods", tuple(float(t) for t in self.continuation_periods))
        object.__setattr__(self, "continuation_floors", tuple(float(t) for t in self.continuation_floors))

    # ---- derived ------------------------------------------------------------------------------
    @property
    def converged(self) -> bool:
        return self.status is Status.CONVERGED

    @property
    def h(self) -> float:
        return self.period / self.N

    @property
    def next_means(self) -> np.ndarray:
        """Successor means (N, n): ``xbar_{i+1}``, with ``P xbar_0 + c`` after the last node."""
        nxt = np.roll(self.means, -1, axis=0)
        nxt[-1] = self.closure_P @ self.means[0] + self.closure_c
        return nxt

    @property
    def gains(self) -> Optional[np.ndarray]:
        """The default gains (``options["gains"]``), (N, n, n)."""
        return {"ring": self.gains_ring, "chain": self.gains_chain,
                "riccati": self.gains_riccati}[self.options.get("gains", "chain")]

    def history_array(self, key: str) -> np.ndarray:
        """One history column over iterations: (iterations,)."""
        return np.array([h[key] for h in self.history], dtype=float)

    def summary(self) -> dict[str, Any]:
        """JSON-able scalars, as ``periodic-ocp solve --json`` prints them."""
        return dict(
            status=self.status.value, converged=self.converged, message=self.message,
            iterations=self.iterations, solve_seconds=self.solve_seconds,
            build_seconds=self.build_seconds, compile_seconds=self.compile_seconds,
            posterior_seconds=self.posterior_seconds,
            cost=self.cost, cost_rate=self.cost_rate, period=self.period, N=self.N, n=self.n,
            m=self.m, h=self.h, hessian_nnz=self.hessian_nnz, hessian_shape=list(self.hessian_shape),
            problem=self.problem_name, backend=self.options.get("backend"),
            hessian=self.options.get("hessian"), singular_noise=self.options.get("singular_noise"),
            continuation_periods=list(self.continuation_periods),
        )

    # ---- files --------------------------------------------------------------------------------
    def save(self, path) -> Path:
        """Write to ``path`` (``.npz``); returns the path. Atomic: all or nothing."""
        path = Path(path)
        arrays = {k: getattr(self, k) for k in ARRAY_FIELDS if getattr(self, k) is not None}
        hist = np.array([[float(h.get(k, np.nan)) for k in HISTORY_KEYS] for h in self.history],
                        dtype=float).reshape(len(self.history), len(HISTORY_KEYS))
        arrays["history"] = hist
        meta = {k: _jsonable(getattr(self, k)) for k in SCALAR_FIELDS}
        meta["runtime_params"] = {k: float(v) for k, v in self.runtime_params.items()}
        meta["problem_source"] = _jsonable(dict(self.problem_source))
        meta["problem_fingerprint"] = _jsonable(dict(self.problem_fingerprint))
        meta["period_search"] = _jsonable(dict(self.period_search))
        meta["winding"] = {str(k): float(v) for k, v in self.winding.items()}
        meta.update(format=FORMAT, version=VERSION, status=self.status.value,
                    history_keys=list(HISTORY_KEYS),
                    checksums={k: _digest(v) for k, v in arrays.items()})
        meta["metadata_sha256"] = metadata_digest(meta)
        arrays["metadata"] = np.array(json.dumps(meta))
        _atomic_write(path, arrays)
        return path

    @classmethod
    def load(cls, path) -> "RingResult":
        """Read a file written by :meth:`save`; raises :class:`ResultFileError` if it is not one."""
        path = Path(path)
        if not path.is_file():
            raise ResultFileError(path, "no such result file")
        _check_archive(path)
        try:
            with np.load(path, allow_pickle=False) as data:
                arrays = {k: data[k] for k in data.files}
        except Exception as exc:  # noqa: BLE001 -- a damaged archive fails in zipfile, zlib or numpy's
            # header parser (ValueError, BadZipFile, zlib.error, SyntaxError, tokenize.TokenError, ...):
            # every one of them means the same thing here
            raise ResultFileError(path, "not a readable .npz result file: not a periodic_ocp result file "
                                        f"(a damaged archive: {exc.__class__.__name__})") from None
        if "metadata" not in arrays:
            raise ResultFileError(path, "no 'metadata' entry: not a periodic_ocp result file")
        try:
            meta = json.loads(str(arrays.pop("metadata")))
        except (json.JSONDecodeError, TypeError) as exc:
            raise ResultFileError(path, f"metadata is not valid JSON ({exc})") from None
        if not isinstance(meta, dict) or meta.get("format") != FORMAT:
            raise ResultFileError(path, f"metadata 'format' is {meta.get('format') if isinstance(meta, dict) else None!r}, "
                                        f"expected {FORMAT!r}")
        if meta.get("version") != VERSION:
            raise ResultFileError(path, f"unknown format version {meta.get('version')!r}; this periodic_ocp "
                                        f"reads version {VERSION}: re-solve or upgrade periodic_ocp")
        if meta.pop("metadata_sha256", None) != metadata_digest(meta):
            raise ResultFileError(path, "metadata fails its checksum: file edited or corrupt")
        sums = meta.get("checksums")
        if not isinstance(sums, dict) or set(sums) != set(arrays):
            raise ResultFileError(path, "array list does not match the metadata's checksums: file tampered with")
        for k, v in arrays.items():
            if _digest(v) != sums[k]:
                raise ResultFileError(path, f"array {k!r} fails its checksum: file corrupt or tampered with")
        missing = [k for k in SCALAR_FIELDS + ("status",) if k not in meta]
        if missing or "means" not in arrays:
            raise ResultFileError(path, f"missing fields: {', '.join(missing or ['means'])}")
        try:
            status = Status(meta["status"])
        except ValueError:
            raise ResultFileError(path, f"unknown status {meta['status']!r}") from None
        hist = arrays.pop("history", np.zeros((0, len(HISTORY_KEYS))))
        keys = meta.get("history_keys", list(HISTORY_KEYS))
        history = tuple(dict(zip(keys, (float(v) for v in row))) for row in hist)
        fields = {k: meta[k] for k in SCALAR_FIELDS}
        # optional: a file of a problem without runtime parameters may leave the entry out
        runtime = meta.get("runtime_params", {})
        if not isinstance(runtime, dict) or not all(isinstance(v, (int, float)) for v in runtime.values()):
            raise ResultFileError(path, f"'runtime_params' must map names to numbers, got {runtime!r}")
        fields["runtime_params"] = dict(runtime)
        fields["problem_source"] = _source(path, meta.get("problem_source"))
        fields["problem_fingerprint"] = meta.get("problem_fingerprint", {})
        search = meta.get("period_search", {})
        if not isinstance(search, dict):
            raise ResultFileError(path, f"'period_search' must be a mapping, got {type(search).__name__}")
        fields["period_search"] = search
        try:  # the problem's own check of a winding declaration
            fields["winding"] = validate_winding(meta.get("winding", {}), tuple(meta["state_names"]))
        except InputError as exc:
            raise ResultFileError(path, f"'winding' is not a valid declaration: {exc}") from None
        fields["hessian_shape"] = tuple(fields["hessian_shape"])
        fields["continuation_periods"] = tuple(fields["continuation_periods"])
        fields["continuation_floors"] = tuple(fields["continuation_floors"])
        fields.update({k: arrays.get(k) for k in ARRAY_FIELDS})
        res = cls(status=status, history=history, **fields)
        N, n = res.N, res.n
        expect = {"means": (N, n), "controls": (N, res.m), "cov": (N, n, n), "cov_next": (N, n, n),
                  "gains_ring": (N, n, n), "gains_chain": (N, n, n), "gains_riccati": (N, n, n), "closure_P": (n, n), "closure_c": (n,)}
        for k, shape in expect.items():
            a = getattr(res, k)
            if a is not None and a.shape != shape:
                raise ResultFileError(path, f"array {k!r} has shape {a.shape}, expected {shape}")
        if res.converged and res.cov is None:
            raise ResultFileError(path, "status is converged but the covariance blocks are missing")
        # optional: files written before the fingerprint existed leave it out ({}: not checked)
        _check_fingerprint(path, res.problem_fingerprint, res.N, res.n, res.m)
        return res


ZIP_MAGIC = (b"PK\x03\x04", b"PK\x05\x06")  # an .npz archive: a zip file, with entries or empty


def _check_archive(path: Path) -> None:
    """Refuse a file that is not a zip archive before numpy guesses at it (as ``.npy`` or pickle)."""
    try:
        with open(path, "rb") as fh:
            head = fh.read(4)
    except OSError as exc:
        raise ResultFileError(path, f"cannot be read ({exc.strerror or exc})") from None
    if head not in ZIP_MAGIC:
        raise ResultFileError(path, "not a readable .npz result file: not a periodic_ocp result file "
                                    "(not a zip archive; result files are written by periodic-ocp "
                                    "solve --out or RingResult.save)")


def check_out_path(path, field: str = "out") -> Path:
    """Validate a result file's target before any work: a non-empty path, not a directory, in an
    existing directory that this process can create files in (checked by creating and removing
    a probe file there). Returns it as a Path; raises :class:`InputError` naming ``field``."""
    if path is None or str(path).strip() == "":
        raise InputError(field, "is empty; give a file path such as result.npz")
    path = Path(path)
    if path.is_dir():
        raise InputError(field, f"{str(path)!r} is a directory; give a file path such as "
                                f"{str(path / 'result.npz')!r}")
    parent = path.parent
    if not parent.is_dir():
        raise InputError(field, f"the directory {str(parent)!r} does not exist; create it first "
                                "(mkdir -p) or choose another path")
    try:
        fd, probe = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".probe", dir=parent)
    except OSError as exc:
        raise InputError(field, f"cannot create files in {str(parent)!r} ({exc.strerror or exc}); "
                                "choose a writable directory") from None
    os.close(fd)
    os.unlink(probe)
    return path


def save_with_fallback(result: "RingResult", path) -> tuple[Path, Optional[str]]:
    """Save ``result`` to ``path``; if that fails (OSError), save it to a fallback file with a
    unique name, in the current directory or else the temporary directory, so that the work is
    not lost. Returns ``(the path written, None)``, or ``(the fallback path, why path failed)``;
    raises the first OSError when no fallback can be written either."""
    path = Path(path)
    try:
        return result.save(path), None
    except OSError as exc:
        first = exc
    why = f"{first.strerror or first} ({first.__class__.__name__})"
    for folder in (Path.cwd(), Path(tempfile.gettempdir())):
        try:
            fd, name = tempfile.mkstemp(prefix=f"{path.stem or 'result'}.fallback.", suffix=".npz", dir=folder)
        except OSError:
            continue
        os.close(fd)
        try:
            return result.save(name), why
        except OSError:
            Path(name).unlink(missing_ok=True)
    raise first


def _atomic_write(path: Path, arrays: dict) -> None:
    """``np.savez`` to a temporary name unique to this writer in ``path``'s directory, then
    renamed over ``path``; the temporary file is removed if anything fails."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.{secrets.token_hex(6)}.tmp")
    try:
        with open(tmp, "xb") as fh:
            np.savez(fh, **arrays)
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


def metadata_digest(meta: dict) -> str:
    """SHA-256 (hex) of a metadata dict without its ``metadata_sha256`` entry, over its JSON
    with sorted keys."""
    rest = {k: v for k, v in meta.items() if k != "metadata_sha256"}
    return hashlib.sha256(json.dumps(rest, sort_keys=True).encode()).hexdigest()


def _source(path, source) -> dict:
    """The metadata's ``problem_source``, checked for its form (see the module docstring)."""
    if not isinstance(source, dict):
        raise ResultFileError(path, f"'problem_source' must be an object, got {source!r}")
    if not source:
        return {}
    text = all(isinstance(v, str) for v in source.values())
    if source.get("kind") == "name" and text and set(source) == {"kind", "name"}:
        return dict(source)
    if source.get("kind") == "file" and text and set(source) == {"kind", "path", "factory", "sha256"}:
        return dict(source)
    raise ResultFileError(path, f"'problem_source' is neither a registered name nor a file with its "
                                f"digest: {source!r}")


# ---- the problem fingerprint -------------------------------------------------------------------
FINGERPRINT_NODES = 8  # nodes of the cycle the fingerprint evaluates the problem at
FINGERPRINT_KEYS = ("nodes", "drift", "noise", "cost", "sigma")
# How close a rebuilt problem's values must be to the recorded ones. Both are the problem's own
# (uncompiled) CasADi Functions evaluated in double precision at the same inputs, the recorded
# means, which the file keeps bit for bit: on one machine and CasADi version they agree exactly.
# Across machines (libm's exp, sin, ... differ by an ulp) and CasADi versions (which may order or
# fold operations differently) they differ by a few ulps, amplified by cancellation inside an
# entry, or by an ill-conditioned solve inside a drift (a rigid body's mass matrix), to perhaps
# 1e-12 of the quantity's size. FINGERPRINT_RTOL leaves three orders of margin above that, and
# any edit that matters to the result changes these values far more (1e-9 relative is below
# the solve's own tolerances). The denominator of each entry's relative difference is floored
# at FINGERPRINT_FLOOR times the largest magnitude of that quantity over the nodes, i.e. an
# absolute tolerance of 1e-12 times the quantity's scale: an entry that is zero, or cancels to
# nearly zero, is compared against its quantity's scale, not its own rounding.
FINGERPRINT_RTOL = 1e-9
FINGERPRINT_FLOOR = 1e-3


def fingerprint_nodes(N: int, count: int = FINGERPRINT_NODES) -> list[int]:
    """``count`` evenly spaced node indices of a ring of N nodes (all N when N <= count)."""
    if N <= count:
        return list(range(N))
    return [(j * N) // count for j in range(count)]


def fingerprint_values(problem, X: np.ndarray) -> dict:
    """``{"drift": (k, n), "noise": (k, n, m), "cost": (k,), "sigma": float}`` as JSON lists: the
    problem's a, B and q at the rows of X (k, n) (:meth:`periodic_ocp.problem.Problem.evaluate`,
    at its runtime parameters' values), and its sigma. The controlled drift ``a(x) + B(x) u`` at
    the result's feed-forward controls is fixed by a and B."""
    return _values(problem, *problem.evaluate(np.asarray(X, dtype=float).reshape(-1, problem.n)))


def _values(problem, A: np.ndarray, B: np.ndarray, q: np.ndarray) -> dict:
    return {"drift": A.tolist(), "noise": B.tolist(), "cost": q.tolist(), "sigma": float(problem.sigma)}


def problem_fingerprint(problem, means: np.ndarray) -> dict:
    """The fingerprint a result records of its problem: :func:`fingerprint_values` at
    :func:`fingerprint_nodes` of ``means`` (N, n) (those whose state is finite), with the node
    indices. It evaluates the problem at all N means and keeps those nodes: in a solve the
    feed-forward controls have just evaluated it there, so this reuses their evaluator (about
    0.15 ms on the oscillator at N = 150)."""
    means = np.asarray(means, dtype=float)
    nodes = [i for i in fingerprint_nodes(means.shape[0]) if np.all(np.isfinite(means[i]))]
    A, B, q = problem.evaluate(means)
    return {"nodes": nodes, **_values(problem, A[nodes], B[nodes], q[nodes])}


def relative_difference(old, new) -> tuple[float, Optional[tuple]]:
    """The largest entrywise relative difference of two arrays of one shape, with the floor of
    :data:`FINGERPRINT_FLOOR` times ``old``'s largest magnitude on the denominator (see
    :data:`FINGERPRINT_RTOL`), and its index (None when they are equal). Equal non-finite
    entries count as equal, any other non-finite difference as inf; other shapes: inf."""
    old, new = np.asarray(old, dtype=float), np.asarray(new, dtype=float)
    if old.shape != new.shape:
        return math.inf, None
    if old.size == 0:
        return 0.0, None
    finite = np.isfinite(old)
    scale = float(np.max(np.abs(old[finite]))) if finite.any() else 0.0
    with np.errstate(invalid="ignore", over="ignore", divide="ignore"):
        denom = np.maximum(np.maximum(np.abs(old), np.abs(new)), FINGERPRINT_FLOOR * scale)
        rel = np.abs(new - old) / denom
    same = (old == new) | (np.isnan(old) & np.isnan(new))
    rel = np.where(same, 0.0, np.where(np.isfinite(rel), rel, math.inf))
    k = int(np.argmax(rel))
    worst = float(rel.reshape(-1)[k])
    return worst, (tuple(int(i) for i in np.unravel_index(k, rel.shape)) if worst > 0 else None)


def fingerprint_difference(recorded: dict, current: dict) -> tuple[float, str, Optional[int]]:
    """The largest relative difference (:func:`relative_difference`) between a recorded
    fingerprint and the values :func:`fingerprint_values` gives now at its nodes, and where:
    ``(difference, quantity, node index, or None for sigma or when they agree)``."""
    worst = (0.0, "drift", None)
    for key in ("drift", "noise", "cost", "sigma"):
        rel, index = relative_difference(recorded[key], current[key])
        if rel > worst[0]:
            node = recorded["nodes"][index[0]] if index and key != "sigma" else None
            worst = (rel, key, node)
    return worst


def _check_fingerprint(path, fp, N: int, n: int, m: int) -> None:
    """The metadata's ``problem_fingerprint``, checked for its form: ``{}``, or the keys
    :data:`FINGERPRINT_KEYS` with increasing node indices in [0, N) and values of their shapes."""
    if not isinstance(fp, dict):
        raise ResultFileError(path, f"'problem_fingerprint' must be an object, got {type(fp).__name__}")
    if not fp:
        return
    if set(fp) != set(FINGERPRINT_KEYS):
        raise ResultFileError(path, f"'problem_fingerprint' must have the entries {', '.join(FINGERPRINT_KEYS)}, "
                                    f"got {', '.join(sorted(map(str, fp)))}")
    nodes = fp["nodes"]
    if (not isinstance(nodes, list) or not all(isinstance(i, int) and not isinstance(i, bool) for i in nodes)
            or nodes != sorted(set(nodes)) or any(not 0 <= i < N for i in nodes)):
        raise ResultFileError(path, f"'problem_fingerprint' nodes must be increasing node indices in [0, {N}), "
                                    f"got {nodes!r}")
    k = len(nodes)
    for key, shape in (("drift", (k, n)), ("noise", (k, n, m)), ("cost", (k,)), ("sigma", ())):
        try:
            a = np.asarray(fp[key], dtype=float)
        except (TypeError, ValueError):
            a = None
        if a is None or a.shape != shape or not _numbers(fp[key]):
            raise ResultFileError(path, f"'problem_fingerprint' {key} must be numbers of shape {shape}")


def _numbers(v) -> bool:
    if isinstance(v, list):
        return all(_numbers(x) for x in v)
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _digest(a: np.ndarray) -> str:
    a = np.ascontiguousarray(a)
    h = hashlib.sha256()
    h.update(str(a.dtype).encode())
    h.update(str(a.shape).encode())
    h.update(a.tobytes())
    return h.hexdigest()


def _jsonable(v):
    if isinstance(v, dict):
        return {str(k): _jsonable(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_jsonable(x) for x in v]
    if isinstance(v, np.generic):
        return v.item()
    if isinstance(v, np.ndarray):
        return v.tolist()
    return v
