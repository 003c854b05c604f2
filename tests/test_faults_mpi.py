"""Faults during a run, on real ranks: every rank stops together with one message, the
last good state is kept, and a run killed by SIGTERM or SIGKILL restarts to the same
final state as an uninterrupted run (bit for bit on the same rank count).

The runs: shear-fibre at 8 mm (1,440 particles, the five reference fibres, 2 ranks
cut along the flow), a few steps of 20 ms. Faults come from the test-only switch
``PARSPH_TEST_FAULT`` (:mod:`parsph.faults`) on one rank only. Every run has a timeout
that kills all its processes, so a hang fails the test.
"""
import os
import random
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import h5py
import numpy as np
import pytest

import mpirun
from mpirun import MPI_SCRIPTS, mpiexec

pytestmark = pytest.mark.mpi
CASE = ["shear-fibre", "--spacing", "0.008", "--quiet", "--set", "geometry.depth_m=0.048"]
#: steps of the uninterrupted reference run
N = 12
#: a hang shows as a run that takes longer than this (loaded machine: a run of a dozen
#: steps takes 15 to 40 s here)
TIMEOUT_S = 240


def cli(*args: str) -> list[str]:
    return [mpiexec(), "-n", "2", sys.executable, str(MPI_SCRIPTS / "run_cli.py"), *map(str, args)]


def processes_of(marker: str) -> list[int]:
    """The pids of the processes whose command line holds ``marker`` (the run directory:
    every rank has it in its arguments)."""
    pids = []
    for p in Path("/proc").iterdir():
        if p.name.isdigit() and int(p.name) != os.getpid():
            try:
                if marker.encode() in (p / "cmdline").read_bytes():
                    pids.append(int(p.name))
            except OSError:
                pass
    return pids


def kill_all(marker: str) -> None:
    for pid in processes_of(marker):
        try:
            os.kill(pid, signal.SIGKILL)
        except ProcessLookupError:
            pass


def run(out: Path, *args: str, fault: str | None = None, status_dir: Path | None = None,
        timeout: float = TIMEOUT_S) -> subprocess.CompletedProcess:
    env = {}
    if fault:
        env["PARSPH_TEST_FAULT"] = fault
    if status_dir:
        env["PARSPH_TEST_STATUS_DIR"] = str(status_dir)
    try:
        r = mpirun.run_command(cli(*args), timeout=timeout, env=env)
        # every rank has ended by the time mpiexec returns (give the kernel a moment)
        deadline = time.monotonic() + 10
        while processes_of(str(out)) and time.monotonic() < deadline:
            time.sleep(0.2)
        left = processes_of(str(out))
        assert not left, f"processes of the run left behind: {left}"
        return r
    finally:
        kill_all(str(out))        # on a timeout too


def statuses(status_dir: Path) -> dict[int, int]:
    return {int(p.name.split("-")[1]): int(p.read_text()) for p in status_dir.glob("rank-*")}


def bitwise(a_path: Path, b_path: Path) -> None:
    """Every dataset of two files equal bit for bit."""
    with h5py.File(a_path) as a, h5py.File(b_path) as b:
        names = []
        a.visit(lambda n: names.append(n) if isinstance(a[n], h5py.Dataset) else None)
        assert len(names) >= 11
        for n in names:
            assert np.array_equal(a[n][()], b[n][()]), (n, a_path, b_path)


def checkpoint_step(run_dir: Path) -> int:
    with h5py.File(run_dir / "checkpoint.h5") as f:
        return int(f.attrs["step"])


def restart(run_dir: Path, *sets: str) -> None:
    r = run(run_dir, "run", "--restart", run_dir, "--quiet", "--set", f"solver.max_steps={N}", *sets)
    assert r.returncode == 0, r.stderr


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> Path:
    """N steps uninterrupted on 2 ranks."""
    out = tmp_path_factory.mktemp("faults") / "reference"
    r = run(out, "run", *CASE, f"solver.max_steps={N}", "--out", out)
    assert r.returncode == 0, r.stderr
    return out


#: kind -> what the message must say (the offending rank is rank 1 for all but cg)
EXPECTED = {
    "nan": r"1 particle\(s\) have a non-finite position, velocity or pressure; where: "
           r"non-finite: particle ids \[\d+\] on rank 1",
    "cg": r"the pressure CG did not converge in 5000 iterations",
    "escape": r"1 particle\(s\) left the box by more than the kernel support 0\.0208 m .*"
              r"outside the box: particle ids \[\d+\] on rank 1",
    "fibre": r"a fibre is off its length L0 = 0\.03 m by 0\.001 of L0 .*off length: fibre ids "
             r"\[\d\] on rank 1",
    "count": r"the particle count changed: 1439 particles, 1440 at the start; where: missing "
             r"ids \[\d+\] \(1\), doubled ids \[\] \(0\)",
}


@pytest.mark.parametrize("kind", sorted(EXPECTED))
def test_health_fault_on_one_rank_stops_every_rank(tmp_path, reference, kind):
    """A fault met by rank 1 alone after step 3: both ranks stop after that step with
    status 3, rank 0 prints one message (what, where, what to try), the checkpoint holds
    the state before the failing step (step 2), and a restart from it reaches step N bit
    for bit equal to the uninterrupted run."""
    out, status = tmp_path / "run", tmp_path / "status"
    r = run(out, "run", *CASE, f"solver.max_steps={N}", "--out", out,
            fault=f"rank=1,step=3,kind={kind}", status_dir=status)
    assert r.returncode == 3, (r.returncode, r.stderr)
    assert statuses(status) == {0: 3, 1: 3}
    assert r.stderr.count("parsph: run failed:") == 1, r.stderr
    line = r.stderr.strip()
    assert line.startswith("parsph: run failed: step 3, t = 0.06 s: "), line
    assert re.search(EXPECTED[kind], line), line
    assert "Try: " in line and f"The last good state (step 2, t = 0.04 s) is in {out}/checkpoint.h5" in line
    assert "Traceback" not in r.stderr
    assert "run failed: step 3" in (out / "run.log").read_text()
    assert checkpoint_step(out) == 2
    restart(out)
    bitwise(reference / "final_state.h5", out / "final_state.h5")


def test_cg_failure_stops_and_the_advice_gets_past_it(tmp_path, reference):
    """A real CG failure (solver.cg_maxiter = 3: the viscous solve needs about 20): every
    rank stops at step 1 with status 3 and the message names the solver and the key;
    the restart with the key raised (as the message says) reaches step N bit for bit
    equal to the uninterrupted run (the iteration limit only caps the solves)."""
    out, status = tmp_path / "run", tmp_path / "status"
    r = run(out, "run", *CASE, f"solver.max_steps={N}", "solver.cg_maxiter=3", "--out", out,
            status_dir=status)
    assert r.returncode == 3 and statuses(status) == {0: 3, 1: 3}, r.stderr
    line = r.stderr.strip()
    assert line.startswith("parsph: run failed: step 1, t = 0.02 s: the viscous CG did not "
                           "converge in 3 iterations"), line
    assert "raise solver.cg_maxiter" in line and "(step 0, t = 0 s)" in line
    assert checkpoint_step(out) == 0
    restart(out, "solver.cg_maxiter=5000")
    bitwise(reference / "final_state.h5", out / "final_state.h5")


@pytest.mark.parametrize("rank", [0, 1])
def test_exception_on_one_rank_never_hangs(tmp_path, rank):
    """An unexpected exception on one rank, while the other waits in the step's
    collective: the failing rank prints its error (once, with the traceback) and MPI_Abort
    stops both; mpiexec exits non-zero and no process of the run is left (:func:`run`). The
    checkpoint written before (every 2 steps: step 2) stays whole."""
    out, status = tmp_path / "run", tmp_path / "status"
    t0 = time.monotonic()
    r = run(out, "run", *CASE, f"solver.max_steps={N}", "output.checkpoint_interval_s=0.04",
            "--out", out, fault=f"rank={rank},step=3,kind=exception", status_dir=status)
    took = time.monotonic() - t0
    assert r.returncode != 0, r.stderr
    assert r.stderr.count(f"parsph: internal error on rank {rank} of 2: InjectedFault: injected "
                          f"test fault (PARSPH_TEST_FAULT) on rank {rank} after step 3") == 1, r.stderr
    assert "Traceback" in r.stderr and "MPI_Abort" in r.stderr
    assert statuses(status) == {}           # no rank returned from main: all were stopped
    assert checkpoint_step(out) == 2
    print(f"exception on rank {rank}: mpiexec status {r.returncode} after {took:.1f} s")


def wait_for_checkpoint(proc, run_dir: Path, after_step: int, timeout: float) -> int:
    """Wait until the run has written a checkpoint after step ``after_step`` or later;
    returns that step."""
    deadline = time.monotonic() + timeout
    while True:
        log = run_dir / "run.log"
        steps = [int(s) for s in re.findall(r"checkpoint at t = \S+ s, step (\d+)",
                                            log.read_text() if log.exists() else "")]
        if steps and max(steps) >= after_step:
            return max(steps)
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() < deadline, "the run made no checkpoint in time"
        time.sleep(0.2)


#: the wait after each step of a run that a test interrupts: unloaded, a step takes
#: 30 ms here and the run would be past step N before the signal arrives
STEP_DELAY_S = 0.4


def start(out: Path, *sets: str, status_dir: Path | None = None) -> subprocess.Popen:
    env = {**mpirun.test_env(), "PARSPH_TEST_STEP_DELAY_S": str(STEP_DELAY_S)}
    if status_dir:
        env["PARSPH_TEST_STATUS_DIR"] = str(status_dir)
    return subprocess.Popen(cli("run", *CASE, *sets, "--out", out), stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=env, start_new_session=True)


def test_sigterm_checkpoints_then_restart_is_bitwise(tmp_path, reference):
    """SIGTERM to mpiexec (which forwards it to the ranks) after a few steps: the run
    finishes its step, writes a checkpoint of it and exits with status 4 and one message;
    a restart from it reaches step N bit for bit equal to the uninterrupted run."""
    out, status = tmp_path / "run", tmp_path / "status"
    proc = start(out, "solver.max_steps=1000", "output.checkpoint_interval_s=0.04",
                 status_dir=status)
    try:
        wait_for_checkpoint(proc, out, 2, TIMEOUT_S)
        proc.send_signal(signal.SIGTERM)
        t0 = time.monotonic()
        _, err = proc.communicate(timeout=TIMEOUT_S)
        took = time.monotonic() - t0
    finally:
        kill_all(str(out))
    # every rank exits with 4; MPICH 4.0.2's mpiexec, which took the SIGTERM itself and
    # forwarded it, returns 4 or 0 (0 in 3 of 5 runs here, with both ranks at 4)
    assert statuses(status) == {0: 4, 1: 4}, err
    print(f"mpiexec's status after SIGTERM: {proc.returncode}")
    assert proc.returncode in (4, 0), err
    m = re.fullmatch(r"parsph: stopped by SIGTERM after step (\d+), t = \S+ s; the checkpoint "
                     + re.escape(str(out / "checkpoint.h5")) + r" holds this state: 'parsph run "
                     r"--restart \S+' continues the run", err.strip())
    assert m, err
    stopped = int(m.group(1))
    assert 2 <= stopped < N and checkpoint_step(out) == stopped
    print(f"SIGTERM: stopped after step {stopped}, {took:.1f} s after the signal")
    restart(out)
    bitwise(reference / "final_state.h5", out / "final_state.h5")


def test_sigkill_then_restart_from_last_checkpoint_is_bitwise(tmp_path, reference):
    """SIGKILL to every rank at a random moment after a periodic checkpoint exists
    (one every 2 steps): a restart from what is left reaches step N bit for bit equal
    to the uninterrupted run."""
    out = tmp_path / "run"
    proc = start(out, "solver.max_steps=1000", "output.checkpoint_interval_s=0.04")
    try:
        wait_for_checkpoint(proc, out, 2, TIMEOUT_S)
        delay = random.uniform(0.0, 2.0)
        time.sleep(delay)
        ranks = [p for p in processes_of(str(out)) if p != proc.pid]
        assert ranks
        for pid in ranks:
            os.kill(pid, signal.SIGKILL)
        proc.communicate(timeout=TIMEOUT_S)
    finally:
        kill_all(str(out))
    assert proc.returncode != 0
    step = checkpoint_step(out)
    assert 2 <= step < N
    print(f"SIGKILL {delay:.2f} s after the checkpoint of step 2 or later: restart from step {step}")
    restart(out)
    bitwise(reference / "final_state.h5", out / "final_state.h5")
