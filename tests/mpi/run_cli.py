"""Run the parsph command line on this rank as ``python -m parsph.cli`` does, and record
the rank's exit status in ``$PARSPH_TEST_STATUS_DIR/rank-R`` (when set) before it exits,
so that a test sees the status of every rank, not only the one mpiexec returns.

usage: run_cli.py CLI-ARGS...
"""
import os
import sys
from pathlib import Path

from parsph.cli import _finalize_mpi, main

status = main(sys.argv[1:])
where = os.environ.get("PARSPH_TEST_STATUS_DIR")
if where:
    from mpi4py import MPI

    Path(where).mkdir(parents=True, exist_ok=True)
    (Path(where) / f"rank-{MPI.COMM_WORLD.rank}").write_text(f"{status}\n")
sys.stdout.flush()
sys.stderr.flush()
_finalize_mpi()
sys.exit(status)
