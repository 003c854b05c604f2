"""Drive a list of command lines through ``parsph.cli.main`` in one MPI launch.

usage: bad_inputs.py INPUTS.json RESULTS.json

INPUTS.json is a list of ``{"name": ..., "args": [...], "env": {...}}``. For each, every
rank sets the environment variables, calls ``main(args)`` (the real entry point, with its
printing path and exit status; a SystemExit is caught and its code kept) with its stdout
and stderr captured, and restores the environment. Rank 0 writes RESULTS.json: per input
``{"name", "status": [per rank], "stdout": [per rank], "stderr": [per rank]}``.
"""
import contextlib
import io
import json
import os
import sys

from parsph.cli import main  # noqa: I001 - parsph first: it pins BLAS to one thread

from mpi4py import MPI

comm = MPI.COMM_WORLD
inputs = json.loads(open(sys.argv[1]).read())
results = []
for item in inputs:
    saved = {k: os.environ.get(k) for k in item.get("env", {})}
    os.environ.update(item.get("env", {}))
    out, err = io.StringIO(), io.StringIO()
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            try:
                status = main(item["args"])
            except SystemExit as e:
                status = e.code if isinstance(e.code, int) else 2
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
    mine = (status, out.getvalue(), err.getvalue())
    every = comm.gather(mine, root=0)
    if comm.rank == 0:
        results.append({"name": item["name"], "status": [s for s, _, _ in every],
                        "stdout": [o for _, o, _ in every], "stderr": [e for _, _, e in every]})
if comm.rank == 0:
    with open(sys.argv[2], "w") as f:
        json.dump(results, f, indent=1)
