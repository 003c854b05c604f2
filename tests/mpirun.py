"""Running test scripts on real MPI ranks, with a timeout that kills them all."""
from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
MPI_SCRIPTS = HERE / "mpi"


def mpiexec() -> str:
    for name in ("mpiexec.mpich", "mpiexec"):
        path = shutil.which(name)
        if path:
            return path
    raise RuntimeError("no mpiexec on PATH: run scripts/setup")


def test_env() -> dict[str, str]:
    """The environment of a test subprocess: one thread per rank, the checkout importable."""
    env = dict(os.environ)
    env.update(NUMBA_NUM_THREADS="1", OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1",
               PYTHONPATH=os.pathsep.join([str(HERE.parent), str(HERE), env.get("PYTHONPATH", "")]))
    return env


def run_command(cmd: list[str], timeout: float = 60.0, cwd=None,
                env: dict[str, str] | None = None) -> subprocess.CompletedProcess:
    """Run ``cmd`` in its own process group (with ``env`` added to :func:`test_env`) and
    return what it did; on a timeout kill the whole group (every rank) and fail."""
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env={**test_env(), **(env or {})}, cwd=cwd, start_new_session=True)
    try:
        out, err = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        out, err = proc.communicate()
        raise AssertionError(f"{' '.join(cmd)} timed out after {timeout} s\n{out}\n{err}")
    return subprocess.CompletedProcess(cmd, proc.returncode, out, err)


def run_mpi(script: str, nprocs: int, *args: str, timeout: float = 180.0) -> str:
    """Run ``tests/mpi/<script>`` on ``nprocs`` ranks under ``python -m mpi4py`` (so an
    exception on one rank aborts them all) and return its stdout.

    Fails the calling test on a non-zero exit or when the run takes longer than
    ``timeout`` seconds, killing the whole process group so nothing is left hanging.
    """
    cmd = [mpiexec(), "-n", str(nprocs), sys.executable, "-m", "mpi4py",
           str(MPI_SCRIPTS / script), *map(str, args)]
    r = run_command(cmd, timeout)
    if r.returncode != 0:
        raise AssertionError(f"{' '.join(cmd)} exited {r.returncode}\n--- stdout\n{r.stdout}\n--- stderr\n{r.stderr}")
    return r.stdout
