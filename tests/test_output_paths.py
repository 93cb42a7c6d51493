"""Output paths, checked one way for every command and save (periodic_ocp.outputs): a new path
or an existing regular file is written, whole; a device, a FIFO, a socket or a directory where a
file is due is refused before any work and left as it is; the directory an output goes in must
exist, and an output directory is created if missing."""

import errno
import os
import stat
from pathlib import Path

import pytest

from conftest import bad_input, run_cli
from periodic_ocp import load_problem
from periodic_ocp.errors import InputError
from periodic_ocp.results.result import RingResult
from periodic_ocp.simulation.simulate import simulate_result

FAST = ("--N", "40")  # the oscillator solves in about a second
SIM = ("--steps", "40", "--rollouts", "2")


@pytest.fixture(scope="module")
def result_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("solved") / "osc.npz"
    proc = run_cli("solve", "oscillator", *FAST, "--out", path)
    assert proc.returncode == 0, proc.stderr
    return path


def make_node(path: Path, kind: str) -> Path:
    """A character device (the null device's numbers), a FIFO, or a symlink to a FIFO at ``path``."""
    if kind == "device":
        try:
            os.mknod(path, stat.S_IFCHR | 0o666, os.makedev(1, 3))
        except PermissionError:
            pytest.skip("creating a device node needs root")
    elif kind == "fifo":
        os.mkfifo(path)
    else:
        os.mkfifo(path.with_name("pipe"))
        path.symlink_to(path.with_name("pipe"))
    return path


def same_node(path: Path, kind: str) -> bool:
    mode = os.stat(path).st_mode
    return stat.S_ISCHR(mode) if kind == "device" else stat.S_ISFIFO(mode)


NODES = ("device", "fifo", "symlink-to-fifo")


@pytest.mark.parametrize("kind", NODES)
def test_solve_out_refuses_a_device_or_fifo(tmp_path, kind):
    node = make_node(tmp_path / "d.npz", kind)
    before = sorted(tmp_path.iterdir())
    err = bad_input(run_cli("solve", "oscillator", *FAST, "--out", node, cwd=tmp_path),
                    "--out:", "not a regular file", "choose another path")
    assert "iterations" not in err  # refused before the solve
    assert same_node(node, kind) and sorted(tmp_path.iterdir()) == before  # no fallback file either


@pytest.mark.parametrize("kind", NODES)
def test_simulate_states_refuses_a_device_or_fifo(tmp_path, result_file, kind):
    node = make_node(tmp_path / "s.npy", kind)
    before = sorted(tmp_path.iterdir())
    bad_input(run_cli("simulate", result_file, *SIM, "--states", node, cwd=tmp_path),
              "--states:", "not a regular file", "choose another path")
    assert same_node(node, kind) and sorted(tmp_path.iterdir()) == before


@pytest.mark.parametrize("command", ["solve", "simulate"])
def test_a_directory_as_the_output_file_is_refused(tmp_path, result_file, command):
    target = tmp_path / "r.npy"
    target.mkdir()
    args = (("solve", "oscillator", *FAST, "--out", target) if command == "solve" else
            ("simulate", result_file, *SIM, "--states", target))
    bad_input(run_cli(*args, cwd=tmp_path), "is a directory", "give a file path such as")
    assert target.is_dir() and list(target.iterdir()) == []


@pytest.mark.parametrize("kind", ["device", "fifo", "directory"])
def test_ring_result_save_refuses_what_is_not_a_regular_file(tmp_path, result_file, kind):
    """The Python API's writer checks the target itself (RingResult.save, not only the CLI)."""
    result = RingResult.load(result_file)
    target = tmp_path / "r.npz"
    if kind == "directory":
        target.mkdir()
    else:
        make_node(target, kind)
    with pytest.raises(InputError, match="path: .*(not a regular file|is a directory)"):
        result.save(target)
    assert (target.is_dir() if kind == "directory" else same_node(target, kind))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r.npz"]  # no temporary file left


def test_simulate_states_path_refuses_a_fifo(tmp_path, result_file):
    """The recorder checks its target itself: the Python API is protected as the CLI is."""
    fifo = make_node(tmp_path / "s.npy", "fifo")
    result = RingResult.load(result_file)
    with pytest.raises(InputError) as info:
        simulate_result(result, load_problem("oscillator"), "nearest", steps=40, rollouts=2, states_path=fifo)
    assert info.value.field == "states_path" and "not a regular file" in str(info.value)
    assert same_node(fifo, "fifo") and [p.name for p in tmp_path.iterdir()] == ["s.npy"]


@pytest.mark.parametrize("field", ["png", "gif"])
def test_draw_gait_refuses_a_fifo_before_anything_is_drawn(tmp_path, field):
    pytest.importorskip("pinocchio")
    from periodic_ocp.legged.drawing import draw_gait
    fifo = make_node(tmp_path / f"out.{field}", "fifo")
    with pytest.raises(InputError) as info:  # checked before the robot or the ring is looked at
        draw_gait(None, None, **{field: fifo})
    assert info.value.field == field and "not a regular file" in str(info.value)
    assert same_node(fifo, "fifo")


def test_a_regular_file_is_replaced_and_a_new_path_written(tmp_path, result_file):
    old = tmp_path / "old.npz"
    old.write_bytes(b"old")
    for target in (old, tmp_path / "new.npz"):
        proc = run_cli("solve", "oscillator", *FAST, "--out", target, cwd=tmp_path)
        assert proc.returncode == 0, proc.stderr
        assert RingResult.load(target).converged
    assert sorted(p.name for p in tmp_path.iterdir()) == ["new.npz", "old.npz"]


# ---- output directories: plot --out-dir and compare --out ------------------------------------
def _file(d: Path) -> Path:
    (d / "f").write_text("x")
    return d / "f"


def _under_a_file(d: Path) -> Path:
    return _file(d) / "figs"


def _missing_parent(d: Path) -> Path:
    return d / "no_such_dir" / "figs"


def _figure_is_a_directory(d: Path) -> Path:
    (d / "figs" / "osc_cycle.png").mkdir(parents=True)
    (d / "figs" / "cycles.png").mkdir()
    return d / "figs"


DIRECTORY_FAULTS = [
    pytest.param(_file, ("is a regular file, not a directory",), id="a-file"),
    pytest.param(_under_a_file, ("is a regular file, not a directory",), id="under-a-file"),
    pytest.param(_missing_parent, ("does not exist", "mkdir -p", "only the last directory"), id="missing-parent"),
]


@pytest.mark.parametrize("make, fragments", DIRECTORY_FAULTS + [
    pytest.param(_figure_is_a_directory, ("osc_cycle.png", "is a directory"), id="a-figure-is-a-directory")])
def test_plot_out_dir_refused_before_any_work(tmp_path, result_file, make, fragments):
    out = make(tmp_path)
    before = sorted(tmp_path.rglob("*"))
    bad_input(run_cli("plot", result_file, "--out-dir", out), "--out-dir:", *fragments)
    assert sorted(tmp_path.rglob("*")) == before


@pytest.mark.parametrize("make, fragments", DIRECTORY_FAULTS + [
    pytest.param(_figure_is_a_directory, ("cycles.png", "is a directory"), id="a-figure-is-a-directory")])
def test_compare_out_refused_before_any_solve(tmp_path, make, fragments):
    out = make(tmp_path)
    before = sorted(tmp_path.rglob("*"))
    err = bad_input(run_cli("compare", "oscillator", "--methods", "ring", *FAST, "--out", out, cwd=tmp_path),
                    "--out:", *fragments)
    assert "ring:" not in err  # no solve started
    assert sorted(tmp_path.rglob("*")) == before


def test_plot_checks_its_default_directory_too(tmp_path, result_file):
    """Without --out-dir the figures go next to the file: that place is checked the same way."""
    copy = tmp_path / "osc.npz"
    copy.write_bytes(result_file.read_bytes())
    (tmp_path / "osc_gains.png").mkdir()
    bad_input(run_cli("plot", copy), "--out-dir:", "osc_gains.png", "is a directory")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["osc.npz", "osc_gains.png"]


def test_an_output_directory_is_created_when_its_parent_exists(tmp_path, result_file):
    proc = run_cli("plot", result_file, "--out-dir", tmp_path / "figs")
    assert proc.returncode == 0, proc.stderr
    assert len(list((tmp_path / "figs").glob("osc_*.png"))) == 4


def _disk_full_savefig(monkeypatch):
    """Every figure's write fails part-way, as on a full disk: a few bytes, then ENOSPC."""
    from matplotlib.figure import Figure

    def savefig(self, fname, *args, **kwargs):
        with open(fname, "wb") as fh:
            fh.write(b"\x89PNG partial")
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(Figure, "savefig", savefig)


def test_plot_on_a_full_disk_leaves_no_partial_file(tmp_path, result_file, monkeypatch):
    _disk_full_savefig(monkeypatch)
    bad_input(run_cli("plot", result_file, "--out-dir", tmp_path),
              "--out-dir:", "could not write", "osc_cycle.png", "No space left on device")
    assert list(tmp_path.iterdir()) == []


def test_compare_on_a_full_disk_leaves_no_partial_file(tmp_path, monkeypatch):
    _disk_full_savefig(monkeypatch)
    bad_input(run_cli("compare", "oscillator", "--methods", "ring", *FAST, "--out", tmp_path / "cmp"),
              "--out:", "could not write", "cycles.png", "No space left on device")
    assert list((tmp_path / "cmp").iterdir()) == []


@pytest.mark.parametrize("command, flag", [("solve", "--out"), ("simulate", "--states"),
                                           ("plot", "--out-dir"), ("compare", "--out")])
def test_each_output_flag_states_the_rule_and_its_default(command, flag):
    text = " ".join(run_cli(command, "--help").stdout.split()).split("options:")[1]
    entry = text[text.index(flag + " "):]
    entry = entry[:entry.index("default")]  # the flag's own help, up to its default
    if flag == "--out-dir" or command == "compare":
        assert "created if missing" in entry and "parent must exist" in entry, entry
    else:
        assert "regular file" in entry and "directory must exist" in entry, entry
