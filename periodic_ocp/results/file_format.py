"""The result file format (``.npz`` without pickle, JSON metadata), its checks, and safe writes.

File format, version 2: a numpy ``.npz`` archive holding the arrays below plus ``metadata``, a
0-d unicode array with a JSON object: ``format`` ("periodic_ocp.result"), ``version``, the scalar
fields, the problem's name, parameters, state names and source (``problem_source``: a registered
name, or a file path with the SHA-256 of its source), the options, the SHA-256 of every array
(dtype, shape and bytes) and ``metadata_sha256``, the SHA-256 of the rest of the metadata
(:func:`metadata_digest`), so a truncated or edited file is refused rather than half-read. The
checksums prove integrity, not trust: loading a file never runs code, and the problem it names is
rebuilt by :func:`periodic_ocp.results.provenance.problem_for_result`. ``problem_fingerprint`` (optional:
files written before it existed leave it out, and load with ``{}``) is what that rebuild is
checked against: the problem's a(x), B(x), q(x) and sigma at a few of the cycle's nodes
(:func:`periodic_ocp.results.fingerprint.problem_fingerprint`), so that a result is not used with a problem edited since its solve
(:func:`periodic_ocp.results.fingerprint.fingerprint_difference`). A staged solve's file holds its
stages too (optional): ``recipe`` in the metadata, a row per stage (:data:`RECIPE_KEYS` and
``history_rows``), and the array ``recipe_history``, their iterations one after another, so that
the convergence of every stage can be drawn from the file. Files are written to a temporary name
unique to the writer (``.NAME.<pid>.<random>.tmp`` in the same directory) and renamed over the
target, so a failed save never leaves a partial file, two concurrent writers never collide, and a
concurrent reader always loads one complete file or the other; a target that is not a regular file
(a device, a FIFO, a directory) is refused, never replaced (:mod:`periodic_ocp.outputs`, whose
:func:`check_out_path` validates a target before any work, is the one place these rules live);
:func:`save_with_fallback` keeps a result whose target fails at write time.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import tempfile
import zipfile
from pathlib import Path
from typing import Optional

import numpy as np

from ..errors import InputError, ResultFileError
from ..memory import memory_shortfall
from ..outputs import check_out_path, write_atomically
from ..problem.winding import validate as validate_winding
from .fingerprint import check_fingerprint, check_step
from .schema import check_forms
from .status import Status

FORMAT = "periodic_ocp.result"
VERSION = 2
HISTORY_KEYS = ("iter", "cost", "grad_inf", "step_inf", "alpha", "reg", "cons_inf", "time", "stage", "period")
ARRAY_FIELDS = ("means", "controls", "cov", "cov_next", "gains_ring", "gains_chain", "gains_riccati", "multipliers",
                "closure_P", "closure_c")
SCALAR_FIELDS = ("message", "iterations", "cost", "mean_cycle_rate", "N", "period", "n", "m", "problem_name",
                 "problem_params", "state_names", "options", "continuation_periods", "continuation_floors",
                 "problem_spec", "hessian_nnz", "hessian_shape", "build_seconds", "solve_seconds",
                 "posterior_seconds", "compile_seconds", "ridge_shift")
# a recipe stage's entries in the metadata (periodic_ocp.solver.recipe.StageReport.record, less its history)
RECIPE_KEYS = ("stage", "params", "status", "iterations", "cost", "solve_s", "build_s", "compile_s", "evaluation",
               "backend")
# a field whose key in the metadata is another name: the format keeps the key a file was written with
METADATA_KEYS = {"mean_cycle_rate": "cost_rate"}


def write_result(result, path) -> Path:
    """Write a :class:`~periodic_ocp.results.result.RingResult` to ``path`` (``.npz``); returns the path.
    Atomic: all or nothing."""
    path = Path(path)
    arrays = {k: getattr(result, k) for k in ARRAY_FIELDS if getattr(result, k) is not None}
    arrays["history"] = _history_array(result.history)
    meta = {METADATA_KEYS.get(k, k): _jsonable(getattr(result, k)) for k in SCALAR_FIELDS}
    if result.recipe:  # the stages' rows in the metadata, their histories one array in stage order
        meta["recipe"] = [dict({k: _jsonable(st.get(k)) for k in RECIPE_KEYS}, history_rows=len(st["history"]))
                          for st in result.recipe]
        arrays["recipe_history"] = _history_array([h for st in result.recipe for h in st["history"]])
    meta["runtime_params"] = {k: float(v) for k, v in result.runtime_params.items()}
    meta["problem_source"] = _jsonable(dict(result.problem_source))
    meta["problem_fingerprint"] = _jsonable(dict(result.problem_fingerprint))
    meta["period_search"] = _jsonable(dict(result.period_search))
    meta["winding"] = {str(k): float(v) for k, v in result.winding.items()}
    meta.update(format=FORMAT, version=VERSION, status=result.status.value,
                history_keys=list(HISTORY_KEYS),
                checksums={k: _digest(v) for k, v in arrays.items()})
    meta["metadata_sha256"] = metadata_digest(meta)
    arrays["metadata"] = np.array(json.dumps(meta))
    _atomic_write(path, arrays)
    return path


def _history_array(history) -> np.ndarray:
    """Iteration records as an array (iterations, len(HISTORY_KEYS)), NaN where a key is missing."""
    return np.array([[float(h.get(k, np.nan)) for k in HISTORY_KEYS] for h in history],
                    dtype=float).reshape(len(history), len(HISTORY_KEYS))


def _recipe(path: Path, meta: dict, arrays: dict, keys: list) -> tuple:
    """The metadata's ``recipe`` rows with their histories (the rows of ``recipe_history`` in
    stage order, ``history_rows`` each), checked; () for a file without one."""
    rows, hist = meta.get("recipe", []), arrays.pop("recipe_history", np.zeros((0, len(keys))))
    counts = [r.get("history_rows") if isinstance(r, dict) else None for r in rows] if isinstance(rows, list) else None
    if counts is None or not all(isinstance(c, int) and not isinstance(c, bool) and c >= 0 for c in counts) \
            or not all(isinstance(r.get("stage"), str) and isinstance(r.get("status"), str) for r in rows):
        raise ResultFileError(path, "metadata 'recipe' must be a list of stages, each with a 'stage' label, a "
                                    "'status' and its 'history_rows' count")
    if hist.ndim != 2 or hist.shape != (sum(counts), len(keys)):
        raise ResultFileError(path, f"array 'recipe_history' has shape {hist.shape}, the recipe's stages "
                                    f"record {sum(counts)} iterations of {len(keys)} columns")
    out, start = [], 0
    for row, count in zip(rows, counts):
        history = tuple(dict(zip(keys, (float(v) for v in r))) for r in hist[start:start + count])
        out.append(dict({k: v for k, v in row.items() if k != "history_rows"}, history=history))
        start += count
    return tuple(out)


def _read_archive(path: Path) -> tuple[dict, dict]:
    """The metadata and arrays of a result file, checked: a zip archive, JSON metadata of this
    format and version, every checksum right."""
    if not path.is_file():
        raise ResultFileError(path, "no such result file")
    _check_archive(path)
    _check_member_sizes(path)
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
    except RecursionError:
        raise ResultFileError(path, "metadata is nested too deeply to be a result's") from None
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
    return meta, arrays


def read_fields(path) -> dict:
    """The fields of the result in a file written by :func:`write_result` (the keyword arguments of
    :class:`~periodic_ocp.results.result.RingResult`); raises :class:`ResultFileError` if it is not one."""
    path = Path(path)
    meta, arrays = _read_archive(path)
    missing = [METADATA_KEYS.get(k, k) for k in SCALAR_FIELDS + ("status",) if METADATA_KEYS.get(k, k) not in meta]
    if missing or "means" not in arrays:
        raise ResultFileError(path, f"missing fields: {', '.join(missing or ['means'])}")
    try:
        status = Status(meta["status"])
    except ValueError:
        raise ResultFileError(path, f"unknown status {meta['status']!r}") from None
    hist = arrays.pop("history", np.zeros((0, len(HISTORY_KEYS))))
    check_forms(path, meta, hist.shape[1] if hist.ndim == 2 else -1)
    keys = meta.get("history_keys", list(HISTORY_KEYS))
    history = tuple(dict(zip(keys, (float(v) for v in row))) for row in hist)
    recipe = _recipe(path, meta, arrays, keys)
    fields = {k: meta[METADATA_KEYS.get(k, k)] for k in SCALAR_FIELDS}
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
    return dict(status=status, history=history, recipe=recipe, **fields)


def check_result(res, path) -> None:
    """The checks a loaded result must pass beyond its fields' forms: the arrays' shapes, a
    converged result's covariance, the fingerprint's form, the period against the controls."""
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
    check_fingerprint(path, res.problem_fingerprint, res.N, res.n, res.m)
    check_step(path, res)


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


def _check_member_sizes(path: Path) -> None:
    """Refuse, before any array is read, a file whose arrays do not fit in the available memory,
    or with a member whose .npy header declares more data than the member holds.

    Loading holds every array and, while its checksum is taken, a copy of one (``_digest``): the
    need is their sum plus the largest. Each size is read without the data: an .npy member's
    from its header (numpy allocates the declared shape before it reads, so a header cannot be
    trusted beyond the member's uncompressed size in the zip directory, which bounds what a
    read yields), any other member's (read whole as bytes) from the directory."""
    try:
        with zipfile.ZipFile(path) as archive:
            sizes = []
            for info in archive.infolist():
                with archive.open(info) as fh:
                    sizes.append(_member_bytes(path, info, fh))
    except ResultFileError:
        raise
    except Exception as exc:  # noqa: BLE001 -- zipfile, zlib or numpy's header parser, as in _read_archive
        raise ResultFileError(path, "not a readable .npz result file: not a periodic_ocp result file "
                                    f"(a damaged archive: {exc.__class__.__name__})") from None
    short = memory_shortfall(sum(sizes) + max(sizes, default=0), f"reading its {len(sizes)} arrays",
                             "load it on a machine with more memory")
    if short is not None:
        raise ResultFileError(path, short)


def _member_bytes(path: Path, info: zipfile.ZipInfo, fh) -> int:
    """The bytes loading member ``info`` (open as ``fh``) allocates; ResultFileError for a header
    that declares more than the member holds."""
    try:
        version = np.lib.format.read_magic(fh)
    except ValueError:  # not an .npy: numpy reads it whole as bytes
        return info.file_size
    readers = {(1, 0): np.lib.format.read_array_header_1_0, (2, 0): np.lib.format.read_array_header_2_0}
    if version not in readers:
        raise ResultFileError(path, f"member {info.filename!r} is an .npy of version {version[0]}.{version[1]}, "
                                    "which result files are not written in: not a periodic_ocp result file")
    shape, _, dtype = readers[version](fh)
    declared = math.prod(shape) * dtype.itemsize
    holds = info.file_size - fh.tell()
    if declared > holds:
        raise ResultFileError(path, f"member {info.filename!r} declares {declared} bytes ({dtype} of shape "
                                    f"{shape}) but holds {holds}: damaged or forged")
    return declared


def save_with_fallback(result, path) -> tuple[Path, Optional[str]]:
    """Save ``result`` to ``path``; if that fails (OSError), save it to a fallback file with a
    unique name, in the current directory or else the temporary directory, so that the work is
    not lost. Returns ``(the path written, None)``, or ``(the fallback path, why path failed)``;
    raises the first error when no fallback can be written either. A target that has become
    something other than a regular file since it was checked (:class:`InputError`) falls back too."""
    path = Path(path)
    try:
        return result.save(path), None
    except InputError as exc:
        first, why = exc, str(exc)
    except OSError as exc:
        first, why = exc, f"{exc.strerror or exc} ({exc.__class__.__name__})"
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
    """``np.savez`` through :func:`periodic_ocp.outputs.write_atomically`: a target that is not
    a regular file is refused (InputError("path")), a failed write leaves no partial file."""
    def savez(tmp):
        with open(tmp, "xb") as fh:
            np.savez(fh, **arrays)

    write_atomically(path, savez, "path")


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
