"""Ctrl-C in every back end: the run ends with exit 130 within about a second and writes no
result file. Each case is a real process sent a real SIGINT while its solver iterates."""

import os
import signal
import subprocess
import sys
import time

import pytest

from conftest import source_env


def interrupt_after(args, marker, cwd, count: int = 3, timeout: float = 120.0):
    """Run ``periodic-ocp ARGS`` in a session of its own, send SIGINT once ``count`` stderr lines
    contain ``marker`` (its solver is iterating), or ``marker`` seconds after its start where it
    is a number, and return ``(exit status, seconds from the signal to the exit, stderr)``."""
    # SIGINT at its default, whatever this process inherited (a shell's background job has it ignored)
    proc = subprocess.Popen([sys.executable, "-m", "periodic_ocp.cli", *map(str, args)], cwd=cwd,
                            env=source_env(), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                            start_new_session=True, preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    seen, lines, deadline = 0, [], time.monotonic() + timeout
    try:
        if not isinstance(marker, str):
            time.sleep(marker)
            seen = count
        while seen < count:
            line = proc.stderr.readline()
            if not line or time.monotonic() > deadline:
                pytest.fail(f"the solver never iterated {count} times: {''.join(lines)[-3000:]}")
            lines.append(line)
            seen += marker in line
        t0 = time.monotonic()
        proc.send_signal(signal.SIGINT)
        rest = proc.stderr.read()
        proc.wait(timeout=60)
        return proc.returncode, time.monotonic() - t0, "".join(lines) + rest
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)


@pytest.mark.parametrize("backend, marker", [("newton", "e+"), ("ipopt", "ipopt ")])
def test_ctrl_c_in_a_solve_exits_130_at_once_and_writes_nothing(tmp_path, backend, marker):
    """Ipopt used to swallow the interrupt (CasADi ends that solve as failed and returns): the
    continuation went on to its next stage, and the run ended with a result file and exit 0 or 1.
    N = 20000 keeps each iteration at a fraction of a second, so the solve is still running."""
    out = tmp_path / "o.npz"
    code, seconds, err = interrupt_after(["solve", "oscillator", "--backend", backend, "--N", 20000,
                                          "--out", out, "-v"], marker, tmp_path)
    print(f"{backend}: exit {code} {seconds:.3f} s after SIGINT")
    assert code == 130, err[-3000:]
    assert "interrupted" in err and "Traceback" not in err
    assert seconds < 3.0, seconds  # about 0.3 s here; slack for a loaded machine
    assert not out.exists() and not list(tmp_path.iterdir())


def test_ctrl_c_in_the_grid_lmdp_factorisation_exits_130_within_5_s(tmp_path):
    """The 301 x 301 grid's LU (SuperLU, one call of about 10 to 20 s here that checks no signals)
    used to run to its end before the interrupt took effect; the build before it takes about 2 s,
    so the signal at 4 s lands in the factorisation."""
    code, seconds, err = interrupt_after(["lmdp", "oscillator", "--grid", 301], 4.0, tmp_path)
    print(f"lmdp: exit {code} {seconds:.3f} s after SIGINT")
    assert code == 130, err[-3000:]
    assert "Traceback" not in err
    assert seconds < 5.0, seconds


COMPARE_DDP = ["compare", "oscillator", "--methods", "ddp", "--periods", 20, "--N", 600, "--out", "cmp"]


@pytest.mark.parametrize("args, delay", [
    # Crocoddyl's DDP over 20 periods of 600 nodes, after the ring's solve (about 2 s here); at 5
    # and 6 s the signal used to land in Crocoddyl's parallel calc of the Python action models,
    # and the process aborted (SIGABRT: exit 134, in two of four tries; exit -6 at 6 s in a run
    # of the whole suite)
    (COMPARE_DDP, 6.0),
    # the receding-horizon policy, an FDDP plan at every step of every rollout
    (["simulate", "RESULT", "--policy", "receding", "--steps", 20000, "--rollouts", 20], 2.5),
], ids=["ddp", "receding"])
def test_ctrl_c_in_crocoddyl_exits_130_at_once(tmp_path, oscillator_result, args, delay):
    oscillator_result.save(tmp_path / "o.npz")
    args = [tmp_path / "o.npz" if a == "RESULT" else a for a in args]
    code, seconds, err = interrupt_after(args, delay, tmp_path)
    print(f"{args[0]}: exit {code} {seconds:.3f} s after SIGINT")
    assert code == 130, err[-3000:]
    assert seconds < 3.0, seconds  # DDP: within one of its iterations, up to 1.0 s here; receding 0.02 s
    assert not (tmp_path / "cmp").exists()
