"""What every command of ``periodic-ocp`` shares: exit codes, output, loading problems and the
problems of results, and errors in a user's own code reported as bad input.
"""

from __future__ import annotations

import json
import os
import sys
import sysconfig
import traceback
import warnings
from pathlib import Path

from ..errors import InputError, PeriodicOCPError
from ..problem.loading import load
from ..results.provenance import UncheckedResultWarning, problem_for_result
from ..results.result import RingResult
from ..results.strict_json import strict_json

EXIT_OK, EXIT_NOT_CONVERGED, EXIT_BAD_INPUT = 0, 1, 2
EXIT_INTERRUPTED = 130  # 128 + SIGINT, as a shell reports an interrupted command


def emit(args, payload: dict, text: str):
    if args.json:
        print(json.dumps(strict_json(payload), allow_nan=False))
    else:
        print(text)


def load_problem_spec(spec, params, loader=load):
    """``loader(spec, **params)``: the problem and its plan (and source) for a problem name or
    file; an error in the problem's own code is bad input (:func:`user_code_error`)."""
    try:
        return loader(spec, **params)
    except PeriodicOCPError:
        raise
    except TypeError as exc:
        if "make_problem" in str(exc) or "unexpected keyword" in str(exc):
            raise InputError("param", str(exc)) from None
        raise user_code_error(exc, params) from None
    except Exception as exc:  # noqa: BLE001 -- the user's module or factory: any error it raises
        raise user_code_error(exc, params) from None


LIBRARY_DIRS = tuple(str(Path(d).resolve()) + os.sep for d in {
    Path(__file__).resolve().parents[1], *(sysconfig.get_paths()[k] for k in ("stdlib", "purelib", "platlib"))})


def library_file(filename: str) -> bool:
    """True for a file of periodic_ocp, the standard library, installed packages or the import
    machinery: not the user's code."""
    return filename.startswith("<frozen") or str(Path(filename).resolve()).startswith(LIBRARY_DIRS)


def user_code_error(exc: BaseException, params: dict) -> InputError:
    """An error raised while running a problem module or its factory, as bad input naming the file
    and line where it was raised (the innermost frame outside periodic_ocp; for a SyntaxError, the
    line that does not parse). Labelled ``param`` when parameters were given (a factory refusing
    their values), else ``problem``."""
    if isinstance(exc, SyntaxError):
        where, exc = f"{exc.filename}, line {exc.lineno}", SyntaxError(exc.msg)
    else:
        frames = traceback.extract_tb(exc.__traceback__)
        own = [f for f in frames if not library_file(f.filename)]
        frame = (own or frames)[-1] if frames else None
        where = f"{frame.filename}, line {frame.lineno}, in {frame.name}" if frame else "unknown place"
    field = "param" if params else "problem"
    return InputError(field, f"{where}: {exc.__class__.__name__}: {exc}; fix the problem's code"
                             + (" or the --param values" if params else ""))


def portable_spec(spec: str, source: dict) -> str:
    """A problem file path made absolute (keeping any ``:factory``), so that the result names the
    file wherever it is read; names are kept as they are."""
    if source["kind"] == "name":
        return spec
    return source["path"] + (":" + source["factory"] if ".py:" in str(spec) else "")


def result_problem(result: RingResult, problem_path, command: str = "simulate"):
    """The problem of a result, rebuilt by registered name, or from the file the user named, and
    checked against the result's fingerprint; a result too old to have one is used with a
    one-line warning on stderr."""
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", UncheckedResultWarning)
            problem = problem_for_result(result, problem_path)
        for w in caught:
            if issubclass(w.category, UncheckedResultWarning):
                print(f"periodic-ocp {command}: warning: {w.message}", file=sys.stderr)
            else:
                warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
        return problem
    except PeriodicOCPError:
        raise
    except Exception as exc:  # noqa: BLE001 -- the problem's own code, as in load_problem_spec
        raise user_code_error(exc, dict(result.problem_params)) from None
