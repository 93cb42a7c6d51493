"""Tests of RingResult and its file format: round trips, atomic saves, refused files."""

from __future__ import annotations

import dataclasses
import json
import math
import os
from pathlib import Path

import numpy as np
import pytest
from conftest import needs_permissions, read_only_dir

from periodic_ocp.errors import InputError, ResultFileError
from periodic_ocp.results.result import ARRAY_FIELDS, RingResult
from periodic_ocp.results.file_format import (HISTORY_KEYS, SCALAR_FIELDS, check_out_path, metadata_digest,
                                              save_with_fallback)
from periodic_ocp.results.status import Status
from periodic_ocp.solver.pipeline import solve


@pytest.fixture(scope="module")
def osc(oscillator):
    return oscillator  # the session's (conftest.py)


@pytest.fixture(scope="module")
def converged(oscillator_result):
    assert oscillator_result.status is Status.CONVERGED
    return oscillator_result


@pytest.fixture(scope="module")
def unconverged(osc):
    r = solve(osc, seed=0, max_iter=2, continuation="none")
    assert r.status is Status.MAX_ITERATIONS
    return r


@pytest.fixture(scope="module")
def saved(converged, tmp_path_factory):
    path = tmp_path_factory.mktemp("saved") / "osc.npz"
    assert converged.save(path) == path
    return path


def _arrays(path):
    with np.load(path, allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


def _rewrite(path, out, **changes):
    """Copy the npz at ``path`` to ``out`` with entries replaced (None deletes one)."""
    arrays = _arrays(path)
    for k, v in changes.items():
        if v is None:
            del arrays[k]
        else:
            arrays[k] = v
    with open(out, "wb") as fh:
        np.savez(fh, **arrays)
    return out


def _metadata(path):
    return json.loads(str(_arrays(path)["metadata"]))


def _resealed(meta: dict) -> np.ndarray:
    """Edited metadata with its checksum recomputed (what a deliberate forger would write): the
    checks after the checksum's must still refuse it."""
    meta = {k: v for k, v in meta.items() if k != "metadata_sha256"}
    return np.array(json.dumps(dict(meta, metadata_sha256=metadata_digest(meta))))


def _refused(path, *fragments):
    with pytest.raises(ResultFileError) as info:
        RingResult.load(path)
    msg = str(info.value)
    assert info.value.path == str(path)
    assert msg.startswith(str(path))
    for f in fragments:
        assert f in msg, msg
    return info.value


# ---- the in-memory object --------------------------------------------------------------------
def test_converged_result_shapes(converged):
    r = converged
    N, n, m = 150, 2, 1
    assert (r.N, r.n, r.m) == (N, n, m) and r.converged
    assert r.means.shape == (N, n) and r.controls.shape == (N, m)
    for k in ("cov", "cov_next", "gains_ring", "gains_chain"):
        assert getattr(r, k).shape == (N, n, n)
    assert r.multipliers is None
    assert r.h == pytest.approx(0.05, rel=1e-15)
    assert r.mean_cycle_rate == pytest.approx(r.cost / r.period, rel=1e-15)
    assert r.iterations == len(r.history)
    for k in ARRAY_FIELDS:
        a = getattr(r, k)
        if a is not None:
            assert not a.flags.writeable, k
    assert r.gains is r.gains_chain  # default options: gains = "chain"
    assert r.history_array("iter").shape == (r.iterations,)


def test_next_means_identity_closure(converged):
    nxt = converged.next_means
    assert np.array_equal(nxt[:-1], converged.means[1:])
    assert np.array_equal(nxt[-1], converged.means[0])


# ---- round trip ------------------------------------------------------------------------------
def test_round_trip_everything_equal(converged, saved):
    r2 = RingResult.load(saved)
    assert r2.status is converged.status is Status.CONVERGED
    for k in ARRAY_FIELDS:
        a, b = getattr(converged, k), getattr(r2, k)
        if a is None:
            assert b is None, k
        else:
            assert b.dtype == a.dtype and b.shape == a.shape, k
            assert np.array_equal(a, b), k
            assert not b.flags.writeable, k
    for k in SCALAR_FIELDS + ("runtime_params", "problem_source", "problem_fingerprint"):
        assert getattr(r2, k) == getattr(converged, k), k
    assert r2.summary() == converged.summary()
    assert r2.problem_fingerprint["nodes"]  # recorded by the solve (tests/test_stale_result.py)


def test_load_a_file_without_the_optional_entries(saved, tmp_path):
    """Version-2 files written before ``runtime_params`` or ``problem_fingerprint`` existed load,
    with neither recorded (the fingerprint's check is then skipped, see periodic_ocp.problem.loading)."""
    meta = {k: v for k, v in _metadata(saved).items() if k not in ("runtime_params", "problem_fingerprint")}
    path = _rewrite(saved, tmp_path / "old.npz", metadata=_resealed(meta))
    r = RingResult.load(path)
    assert r.runtime_params == {} and r.problem_fingerprint == {}


def test_round_trip_history(converged, saved):
    r2 = RingResult.load(saved)
    assert len(r2.history) == len(converged.history) == converged.iterations
    for h1, h2 in zip(converged.history, r2.history):
        assert set(h2) == set(HISTORY_KEYS)
        for k in HISTORY_KEYS:
            assert float(h1[k]) == h2[k] or (math.isnan(h2[k]) and math.isnan(float(h1[k]))), k
    for k in ("cost", "grad_inf", "stage", "period"):
        np.testing.assert_array_equal(r2.history_array(k), converged.history_array(k))
    assert sorted(set(r2.history_array("period"))) == sorted(converged.continuation_periods)


def test_round_trip_non_identity_closure(converged, tmp_path):
    P = np.array([[0.0, 1.0], [-1.0, 0.0]])
    c = np.array([0.25, -2.0])
    r = dataclasses.replace(converged, closure_P=P, closure_c=c)
    expect_last = P @ converged.means[0] + c
    np.testing.assert_allclose(r.next_means[-1], expect_last, rtol=1e-15, atol=1e-15)
    np.testing.assert_array_equal(r.next_means[:-1], converged.means[1:])
    r2 = RingResult.load(r.save(tmp_path / "closure.npz"))
    np.testing.assert_array_equal(r2.closure_P, P)
    np.testing.assert_array_equal(r2.closure_c, c)
    np.testing.assert_array_equal(r2.next_means, r.next_means)


def test_round_trip_unconverged(unconverged, tmp_path):
    path = unconverged.save(tmp_path / "unconverged.npz")
    r2 = RingResult.load(path)
    assert r2.status is Status.MAX_ITERATIONS and not r2.converged
    assert r2.cov is None and r2.cov_next is None and r2.gains_ring is None and r2.gains_chain is None
    assert r2.gains is None
    assert r2.iterations == 2 and len(r2.history) == 2
    np.testing.assert_array_equal(r2.means, unconverged.means)
    assert r2.message == unconverged.message
    assert r2.continuation_periods == (7.5,)
    assert set(_arrays(path)) == {"means", "controls", "closure_P", "closure_c", "history", "metadata"}


def test_round_trip_str_path_and_custom_suffix(converged, tmp_path):
    path = tmp_path / "result.data"
    converged.save(str(path))
    assert path.is_file() and not (tmp_path / "result.data.npz").exists()
    assert RingResult.load(str(path)).cost == converged.cost


def test_no_object_arrays(saved):
    arrays = _arrays(saved)  # allow_pickle=False: would raise on object arrays
    assert "metadata" in arrays and "means" in arrays and "history" in arrays
    for k, a in arrays.items():
        assert a.dtype.kind != "O", k
    assert arrays["metadata"].shape == () and arrays["metadata"].dtype.kind == "U"
    assert arrays["history"].shape == (RingResult.load(saved).iterations, len(HISTORY_KEYS))
    meta = _metadata(saved)
    assert meta["format"] == "periodic_ocp.result" and meta["version"] == 2
    assert meta["metadata_sha256"] == metadata_digest(meta)
    assert meta["status"] == "converged"
    assert set(meta["checksums"]) == set(arrays) - {"metadata"}


# ---- saving is atomic ------------------------------------------------------------------------
def test_save_to_missing_directory(converged, tmp_path):
    target = tmp_path / "no" / "such" / "dir" / "r.npz"
    with pytest.raises(OSError):
        converged.save(target)
    assert not target.exists() and not target.parent.exists()
    assert list(tmp_path.iterdir()) == []


def test_failed_save_keeps_old_file(converged, unconverged, tmp_path, monkeypatch):
    path = unconverged.save(tmp_path / "r.npz")
    before = path.read_bytes()
    import periodic_ocp.results.file_format as result_mod

    def broken_savez(fh, **arrays):
        fh.write(b"PK\x03\x04 partial bytes")
        raise RuntimeError("disk full")

    monkeypatch.setattr(result_mod.np, "savez", broken_savez)
    with pytest.raises(RuntimeError, match="disk full"):
        converged.save(path)
    monkeypatch.undo()
    assert path.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r.npz"]
    assert RingResult.load(path).status is Status.MAX_ITERATIONS


# ---- refused files ---------------------------------------------------------------------------
def test_load_missing_file(tmp_path):
    _refused(tmp_path / "nope.npz", "no such result file")
    _refused(tmp_path, "no such result file")  # a directory is not a result file


def test_load_text_file(tmp_path):
    path = tmp_path / "notes.npz"
    path.write_text("these are not the arrays you are looking for\n")
    _refused(path, "not a readable .npz result file")


def test_load_random_bytes(tmp_path):
    path = tmp_path / "random.npz"
    path.write_bytes(np.random.default_rng(1).bytes(4096))
    _refused(path, "not a readable .npz result file")


@pytest.mark.parametrize("fraction", [0.5, 0.1, 0.95])
def test_load_truncated(saved, tmp_path, fraction):
    data = saved.read_bytes()
    path = tmp_path / "truncated.npz"
    path.write_bytes(data[: int(len(data) * fraction)])
    _refused(path, "not a readable .npz result file")


def test_load_flipped_byte(saved, tmp_path):
    data = bytearray(saved.read_bytes())
    data[len(data) // 3] ^= 0xFF
    path = tmp_path / "flipped.npz"
    path.write_bytes(bytes(data))
    with pytest.raises(ResultFileError):
        RingResult.load(path)


def test_load_refuses_a_flipped_byte_anywhere(saved, tmp_path):
    """A byte flipped anywhere in the file is refused with ResultFileError, or (in bytes no check
    covers, such as a zip timestamp) leaves the arrays exactly as they were: never another
    exception, never other numbers."""
    original = RingResult.load(saved)
    data = saved.read_bytes()
    # spread over the file, and every byte of the first array headers (numpy parses a damaged
    # header with Python's tokenizer, whose errors are neither ValueError nor OSError)
    headers = [i for i in range(len(data)) if data.startswith(b"\x93NUMPY", i)]
    positions = list(np.linspace(0, len(data) - 1, 80).astype(int))
    positions += [h + j for h in headers[:3] for j in range(10, 60, 3)]
    for k, pos in enumerate(positions):
        bad = bytearray(data)
        bad[pos] ^= 0xFF
        path = tmp_path / f"flip{k}.npz"
        path.write_bytes(bytes(bad))
        try:
            back = RingResult.load(path)
        except ResultFileError:
            continue
        np.testing.assert_array_equal(back.means, original.means)
        np.testing.assert_array_equal(back.gains_riccati, original.gains_riccati)


def test_load_tampered_array(saved, tmp_path):
    means = _arrays(saved)["means"].copy()
    means[0, 0] += 1e-3
    path = _rewrite(saved, tmp_path / "tampered.npz", means=means)
    _refused(path, "'means'", "checksum")


def test_load_extra_or_missing_array(saved, tmp_path):
    path = _rewrite(saved, tmp_path / "extra.npz", extra=np.zeros(3))
    _refused(path, "checksums", "tampered")
    path = _rewrite(saved, tmp_path / "dropped.npz", cov=None)
    _refused(path, "checksums", "tampered")


def test_load_unknown_version(saved, tmp_path):
    # the checksums cover the arrays, not the metadata: this file passes them, and the version
    # check is what must refuse it
    meta = dict(_metadata(saved), version=99)
    path = _rewrite(saved, tmp_path / "v99.npz", metadata=_resealed(meta))
    _refused(path, "version 99", "version 2")


def test_load_edited_metadata(saved, tmp_path):
    """The metadata has a checksum like the arrays: any edit of it is refused."""
    meta = dict(_metadata(saved), cost=-1.0)
    path = _rewrite(saved, tmp_path / "edited.npz", metadata=np.array(json.dumps(meta)))
    _refused(path, "metadata fails its checksum")
    meta = {k: v for k, v in _metadata(saved).items() if k != "metadata_sha256"}
    path = _rewrite(saved, tmp_path / "unsealed.npz", metadata=np.array(json.dumps(meta)))
    _refused(path, "metadata fails its checksum")


@pytest.mark.parametrize("source", [{"kind": "file", "path": "/x.py"}, {"kind": "url", "name": "x"}, "walker"])
def test_load_malformed_problem_source(saved, tmp_path, source):
    meta = dict(_metadata(saved), problem_source=source)
    path = _rewrite(saved, tmp_path / "source.npz", metadata=_resealed(meta))
    _refused(path, "problem_source")


def test_load_metadata_not_json(saved, tmp_path):
    path = _rewrite(saved, tmp_path / "badjson.npz", metadata=np.array("{this is not: json"))
    _refused(path, "metadata is not valid JSON")


@pytest.mark.parametrize("meta", [{"format": "something.else"}, {"format": None}, [1, 2, 3], "a string"])
def test_load_wrong_format(saved, tmp_path, meta):
    if isinstance(meta, dict):
        meta = dict(_metadata(saved), **meta)
    path = _rewrite(saved, tmp_path / "fmt.npz", metadata=np.array(json.dumps(meta)))
    _refused(path, "'format'", "periodic_ocp.result")


def test_load_without_metadata(saved, tmp_path):
    path = _rewrite(saved, tmp_path / "nometa.npz", metadata=None)
    _refused(path, "no 'metadata' entry")


def test_load_plain_npz(tmp_path):
    path = tmp_path / "plain.npz"
    np.savez(path, means=np.zeros((3, 2)))
    _refused(path, "no 'metadata' entry")


def test_load_unknown_status(saved, tmp_path):
    meta = dict(_metadata(saved), status="wonderful")
    path = _rewrite(saved, tmp_path / "status.npz", metadata=_resealed(meta))
    _refused(path, "unknown status", "wonderful")


def test_load_missing_scalar_field(saved, tmp_path):
    meta = _metadata(saved)
    del meta["cost_rate"]
    path = _rewrite(saved, tmp_path / "missing.npz", metadata=_resealed(meta))
    _refused(path, "missing fields", "cost_rate")


def test_load_converged_without_covariance(unconverged, tmp_path):
    path = unconverged.save(tmp_path / "u.npz")
    meta = dict(_metadata(path), status="converged")
    bad = _rewrite(path, tmp_path / "claims_converged.npz", metadata=_resealed(meta))
    _refused(bad, "covariance")


def test_load_shape_mismatch(saved, tmp_path):
    meta = dict(_metadata(saved), N=149)
    path = _rewrite(saved, tmp_path / "shape.npz", metadata=_resealed(meta))
    _refused(path, "shape")


# ---- output faults and concurrent writers ----------------------------------------------------
def test_load_random_bytes_says_not_a_result_file_without_numpy_advice(tmp_path):
    path = tmp_path / "random.npz"
    path.write_bytes(np.random.default_rng(3).bytes(4096))
    with pytest.raises(ResultFileError) as info:
        RingResult.load(path)
    assert "not a periodic_ocp result file" in str(info.value)
    assert "allow_pickle" not in str(info.value) and "pickle" not in str(info.value)


@pytest.mark.parametrize("make, fragments", [
    pytest.param(lambda d: "", ("out:", "empty"), id="empty"),
    pytest.param(lambda d: d, ("out:", "is a directory", "result.npz"), id="a-directory"),
    pytest.param(lambda d: d / "missing" / "r.npz", ("out:", "does not exist", "mkdir"), id="missing-dir"),
    # the command line's exit status for it: test_cli.py's test_solve_out_refused_before_any_work
    pytest.param(lambda d: read_only_dir(d) / "r.npz", ("out:", "cannot create files in", "Permission denied",
                                                        "writable"), id="read-only-dir", marks=needs_permissions),
])
def test_check_out_path_refuses(tmp_path, make, fragments):
    path = make(tmp_path)
    before = sorted(tmp_path.rglob("*"))
    with pytest.raises(InputError) as info:
        check_out_path(path)
    assert info.value.field == "out"
    for f in fragments:
        assert f in str(info.value), str(info.value)
    assert sorted(tmp_path.rglob("*")) == before  # the probe leaves nothing


def test_check_out_path_refuses_an_unwritable_directory(tmp_path, monkeypatch):
    """The read-only case above with the permission simulated, for root (who writes anyway)."""
    import periodic_ocp.results.file_format as result_mod

    def denied(*args, **kwargs):
        raise PermissionError(13, "Permission denied")

    monkeypatch.setattr(result_mod.tempfile, "mkstemp", denied)
    with pytest.raises(InputError, match="cannot create files in .*Permission denied.*writable"):
        check_out_path(tmp_path / "r.npz")


def test_check_out_path_accepts_a_new_or_existing_file(saved, tmp_path):
    assert check_out_path(tmp_path / "new.npz") == tmp_path / "new.npz"
    assert check_out_path(str(saved)) == saved
    assert list(tmp_path.iterdir()) == []


def test_failed_write_goes_to_a_named_fallback(converged, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    gone = tmp_path / "gone"  # validated, then removed before the write
    written, why = save_with_fallback(converged, gone / "osc.npz")
    assert why and "No such file" in why
    assert written.parent == tmp_path and written.name.startswith("osc.fallback.") and written.suffix == ".npz"
    again, _ = save_with_fallback(converged, gone / "osc.npz")
    assert again != written  # unique names: a second fallback does not overwrite the first
    np.testing.assert_array_equal(RingResult.load(written).means, converged.means)


def test_save_with_fallback_writes_the_target_when_it_can(converged, tmp_path):
    assert save_with_fallback(converged, tmp_path / "r.npz") == (tmp_path / "r.npz", None)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r.npz"]


def test_save_uses_a_unique_temporary_name_per_writer(converged, tmp_path, monkeypatch):
    import periodic_ocp.results.file_format as result_mod
    seen = []
    real = result_mod.os.replace

    def spy(src, dst):
        seen.append(Path(src).name)
        real(src, dst)

    monkeypatch.setattr(result_mod.os, "replace", spy)
    converged.save(tmp_path / "r.npz")
    converged.save(tmp_path / "r.npz")
    assert len(set(seen)) == 2 and all(n.startswith(f".r.npz.{os.getpid()}.") and n.endswith(".tmp") for n in seen)


WRITER = """
import dataclasses, sys
from periodic_ocp.results.result import RingResult
base = RingResult.load(sys.argv[1])
mine = dataclasses.replace(base, message=sys.argv[3])
for _ in range(int(sys.argv[4])):
    mine.save(sys.argv[2])
"""

READER = """
import sys, time
from periodic_ocp.results.result import RingResult
seen, deadline = {}, time.time() + 60
procs_done = sys.argv[2]
import os
open(sys.argv[3], "w").close()  # imported: the writers may start
while True:  # at least one load, however fast the writers were
    msg = RingResult.load(sys.argv[1]).message  # raises on a corrupt read
    seen[msg] = seen.get(msg, 0) + 1
    if os.path.exists(procs_done) or time.time() > deadline:
        break
print(repr(seen))
"""


def test_two_writers_and_a_reader_on_one_path(converged, saved, tmp_path):
    """Two processes save to one path 20 times each while a third loads it in a loop: no writer
    crashes, every load is one complete result or the other, and no temporary file is left."""
    import subprocess
    import sys
    import time
    target, done, ready = tmp_path / "shared.npz", tmp_path / "done", tmp_path / "ready"
    converged.save(target)
    dataclasses.replace(converged, message="A").save(target)
    reader = subprocess.Popen([sys.executable, "-c", READER, str(target), str(done), str(ready)],
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    # the reader's imports can take longer than the writers' saves on a busy machine: without
    # this wait it could start reading after they had finished
    deadline = time.time() + 60
    while not ready.exists() and reader.poll() is None and time.time() < deadline:
        time.sleep(0.05)
    writers = [subprocess.Popen([sys.executable, "-c", WRITER, str(saved), str(target), tag, "20"],
                                stderr=subprocess.PIPE, text=True) for tag in ("A", "B")]
    for w in writers:
        _, err = w.communicate(timeout=60)
        assert w.returncode == 0, err
    done.write_text("")
    out, err = reader.communicate(timeout=60)
    assert reader.returncode == 0, err
    seen = eval(out)  # noqa: S307 -- the dict our reader printed
    assert set(seen) <= {"A", "B"} and sum(seen.values()) > 0, seen
    assert RingResult.load(target).message in ("A", "B")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["done", "ready", "shared.npz"]


@pytest.mark.parametrize("winding, fragment", [
    ({"x9": 1.0}, "not a state name"), ({"x1": -1.0}, "finite number > 0"), ({"x1": "6.28"}, "finite number > 0"),
    ([1.0], "must be a mapping"),
])
def test_a_forged_winding_or_search_is_refused(saved, tmp_path, winding, fragment):
    """A resealed file whose winding declaration is not one the problem would accept, or whose
    period search is not a mapping, is refused by name; without either entry it loads with none."""
    meta = dict(_metadata(saved), winding=winding)
    _refused(_rewrite(saved, tmp_path / "w.npz", metadata=_resealed(meta)), "winding", fragment)
    meta = dict(_metadata(saved), period_search=[1, 2])
    _refused(_rewrite(saved, tmp_path / "s.npz", metadata=_resealed(meta)), "period_search")
    meta = {k: v for k, v in _metadata(saved).items() if k not in ("winding", "period_search")}
    r = RingResult.load(_rewrite(saved, tmp_path / "old.npz", metadata=_resealed(meta)))
    assert r.winding == {} and r.period_search == {}


@pytest.mark.parametrize("edit, fragment", [
    (dict(hessian_shape=["300", "300"]), "'hessian_shape'"),
    (dict(continuation_periods="7.5"), "'continuation_periods'"),
    (dict(continuation_periods=[7.5, "long"]), "'continuation_periods'"),
    (dict(options=[]), "'options'"),
    (dict(period="abc"), "'period'"),
    (dict(period=-1.0), "'period'"),
    (dict(problem_params=[1, 2]), "'problem_params'"),
    (dict(state_names=["x1"]), "'state_names' has 1 names"),
    (dict(state_names=[1, 2]), "'state_names'"),
    (dict(history_keys=["iter", "cost"]), "'history_keys' names 2 columns"),
    (dict(iterations=-3), "'iterations'"),
    (dict(N=True), "'N'"),
    (dict(message=None), "'message'"),
])
def test_a_resealed_file_with_a_wrong_type_is_a_result_file_error(saved, tmp_path, edit, fragment):
    """Checksums valid, a field of the wrong type or range: refused by name at the load, not a
    ValueError, TypeError or IndexError later (the red-team's forgeries)."""
    path = _rewrite(saved, tmp_path / "forged.npz", metadata=_resealed(dict(_metadata(saved), **edit)))
    _refused(path, "metadata", fragment)


def test_deeply_nested_metadata_is_refused_not_a_recursion_error(tmp_path):
    """No forging needed: a metadata entry of 5000 nested brackets."""
    path = tmp_path / "x.npz"
    np.savez(path, metadata=np.array("[" * 5000 + "]" * 5000))
    _refused(path, "nested too deeply")


def test_a_dollar_in_the_problems_name_is_drawn_as_it_is(saved, tmp_path):
    """matplotlib would parse ``$...`` as mathtext (and fail on an odd one): the title shows it."""
    import dataclasses
    from periodic_ocp.plotting import plot_cycle
    result = dataclasses.replace(RingResult.load(saved), problem_name="cost $5 a $")
    ax = plot_cycle(result)
    ax.figure.canvas.draw()  # mathtext is parsed when the figure is drawn
    assert ax.get_title().startswith(r"cost \$5 a \$")


@pytest.mark.parametrize("command", ["simulate", "plot"])
def test_the_commands_refuse_a_forged_file_with_exit_2(saved, tmp_path, command):
    from conftest import bad_input, run_cli
    nested = tmp_path / "nested.npz"
    np.savez(nested, metadata=np.array("[" * 5000 + "]" * 5000))
    bad_input(run_cli(command, nested), "nested too deeply")
    forged = _rewrite(saved, tmp_path / "forged.npz", metadata=_resealed(dict(_metadata(saved), options=[])))
    bad_input(run_cli(command, forged), "'options'")


def test_options_of_a_resealed_file_are_checked_as_options(saved, tmp_path):
    """A chain_periods of 10**9 (the receding policy's riccati pass would never end) or a gain
    source that does not exist: refused at the load by the options' own checks."""
    for edit, fragment in (({"chain_periods": 10 ** 9}, "chain_periods"), ({"gains": "psychic"}, "gains")):
        meta = _metadata(saved)
        meta["options"] = dict(meta["options"], **edit)
        path = _rewrite(saved, tmp_path / "options.npz", metadata=_resealed(meta))
        _refused(path, "'options'", fragment)
