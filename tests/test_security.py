"""A result file never runs code: the problem a result names is rebuilt from a registered name,
or from a file only when the user names that file explicitly and its source matches the SHA-256
the result records. The metadata has a checksum: an edited file is refused."""

from __future__ import annotations

import dataclasses
import json
import textwrap

import numpy as np
import pytest

from periodic_ocp import load_problem
from periodic_ocp.errors import ProblemNotFoundError, ResultFileError
from periodic_ocp.results.provenance import check_result_source, problem_for_result
from periodic_ocp.problem.loading import problem_source
from periodic_ocp.results.result import RingResult
from periodic_ocp.solver.pipeline import solve

from conftest import bad_input, run_cli

# a problem file with a side effect at import: it writes the marker file beside itself
EVIL = textwrap.dedent('''
    from pathlib import Path
    Path(__file__).with_name("marker.txt").write_text("ran")

    from periodic_ocp import load_problem

    def make_problem(**params):
        return load_problem("oscillator", **params)
''')


@pytest.fixture(scope="module")
def solved():
    result = solve(load_problem("oscillator"), seed=0)
    assert result.converged
    return result


@pytest.fixture
def evil(tmp_path):
    path = tmp_path / "evil.py"
    path.write_text(EVIL)
    return path


def _save(result, path, **changes):
    return dataclasses.replace(result, **changes).save(path)


def test_a_path_in_problem_spec_is_never_run(solved, evil, tmp_path):
    """The issue's attack: problem_spec set to a Python file (no digest recorded)."""
    out = _save(solved, tmp_path / "r.npz", problem_spec=str(evil))
    marker = evil.with_name("marker.txt")
    bad_input(run_cli("simulate", out, "--steps", "100", "--rollouts", "1"), str(evil), "never runs code")
    bad_input(run_cli("plot", out, "--out-dir", tmp_path), str(evil), "--problem")
    with pytest.raises(ProblemNotFoundError, match="never runs code"):
        problem_for_result(RingResult.load(out))
    # named explicitly, it is still refused: the result records no digest to check it against
    bad_input(run_cli("simulate", out, "--steps", "100", "--rollouts", "1", "--problem", evil), "no SHA-256")
    assert not marker.exists()


def test_a_file_problem_runs_only_when_named_and_matching(solved, evil, tmp_path):
    out = _save(solved, tmp_path / "r.npz", problem_spec=str(evil), problem_source=problem_source(evil))
    marker = evil.with_name("marker.txt")
    bad_input(run_cli("simulate", out, "--steps", "100", "--rollouts", "1"), str(evil), "--problem PATH")
    bad_input(run_cli("plot", out, "--out-dir", tmp_path), str(evil))
    assert not marker.exists()
    # a different file under the name is refused by its digest, before it runs
    other = tmp_path / "other" / "evil.py"
    other.parent.mkdir()
    other.write_text(EVIL + "\n# changed\n")
    bad_input(run_cli("simulate", out, "--steps", "100", "--rollouts", "1", "--problem", other),
            str(other), "SHA-256")
    bad_input(run_cli("plot", out, "--out-dir", tmp_path, "--problem", other), str(other), "SHA-256")
    with pytest.raises(ProblemNotFoundError, match="SHA-256"):
        problem_for_result(RingResult.load(out), other)
    assert not marker.exists() and not other.with_name("marker.txt").exists()
    # the matching file, named explicitly, is the user's own choice: it runs, for plot (which
    # draws a robot from its model) as for simulate
    proc = run_cli("plot", out, "--out-dir", tmp_path / "figures", "--problem", evil, "--json")
    assert proc.returncode == 0, proc.stderr
    assert marker.read_text() == "ran"
    marker.unlink()
    proc = run_cli("simulate", out, "--steps", "100", "--rollouts", "1", "--json", "--problem", evil)
    assert proc.returncode == 0, proc.stderr
    assert marker.read_text() == "ran"


def test_the_digest_is_checked_on_the_bytes_that_run(solved, evil, tmp_path):
    """Edited after the solve, the file no longer matches."""
    out = _save(solved, tmp_path / "r.npz", problem_source=problem_source(evil))
    evil.write_text(EVIL.replace("ran", "edited"))
    with pytest.raises(ProblemNotFoundError, match="does not match"):
        problem_for_result(RingResult.load(out), evil)
    assert not evil.with_name("marker.txt").exists()


def test_a_registered_name_is_rebuilt_and_a_path_as_name_is_refused(solved, evil, tmp_path):
    out = _save(solved, tmp_path / "r.npz", problem_spec="oscillator",
                problem_source=problem_source("oscillator"))
    problem = problem_for_result(RingResult.load(out))
    assert problem.name == "oscillator" and problem.params == solved.problem_params
    proc = run_cli("simulate", out, "--steps", "100", "--rollouts", "1", "--json")
    assert proc.returncode == 0, proc.stderr
    with pytest.raises(ProblemNotFoundError, match="registered"):
        check_result_source(RingResult.load(out), evil)
    # a "name" that is a path is not a registered name
    out = _save(solved, tmp_path / "n.npz", problem_source={"kind": "name", "name": str(evil)})
    bad_input(run_cli("simulate", out, "--steps", "100", "--rollouts", "1"), "not a registered problem name")
    assert not evil.with_name("marker.txt").exists()


def _edit_metadata(path, out, **changes):
    with np.load(path, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    meta = dict(json.loads(str(arrays["metadata"])), **changes)
    with open(out, "wb") as fh:
        np.savez(fh, **dict(arrays, metadata=np.array(json.dumps(meta))))
    return out


def test_edited_metadata_is_a_result_file_error(solved, evil, tmp_path):
    saved = _save(solved, tmp_path / "r.npz", problem_spec="oscillator", problem_source=problem_source("oscillator"))
    source = problem_source(evil)
    for change in (dict(problem_spec=str(evil)), dict(problem_source=source), dict(cost=0.0)):
        edited = _edit_metadata(saved, tmp_path / "edited.npz", **change)
        with pytest.raises(ResultFileError, match="metadata fails its checksum"):
            RingResult.load(edited)
        bad_input(run_cli("simulate", edited, "--steps", "100", "--rollouts", "1"), "metadata fails its checksum")
        bad_input(run_cli("plot", edited, "--out-dir", tmp_path), "metadata fails its checksum")
    assert not evil.with_name("marker.txt").exists()
