"""Run the CLI on however many ranks mpiexec gave, optionally with test fibres.

usage: run_output.py [--fibres EVERY] CLI-ARGS...

``--fibres EVERY`` pairs up fluid particles of the case into fibres before the run: the
particles with ids 2k and 2k + 1, for every EVERY-th k, where both are fluid and one
spacing apart (neighbours on the lattice), get the group id k and become fibre ends, and
the fibre length is set to one spacing, so the length constraint keeps them as they are:
the pairs are fibres that migrate together and are written as fibres.
"""
import sys

from parsph.cli import main  # noqa: I001 - parsph first: it pins BLAS to one thread before numpy loads
from parsph.cases import BUILDERS
from parsph.config import load_config
from parsph.kinds import FIBRE_END, FLUID

import numpy as np


def with_fibres(setup, every):
    def patched(cfg):
        box, fields = setup(cfg)
        ids, x, kind = fields["id"], fields["x"], fields["kind"]
        group = np.full(len(ids), -1, dtype=np.int64)
        for k in range(0, len(ids) // 2, every):
            a, b = 2 * k, 2 * k + 1
            gap = np.linalg.norm(x[b] - x[a])
            if kind[a] == kind[b] == FLUID and abs(gap - cfg.spacing_m) < 1e-9:
                group[a] = group[b] = k
        fields["group"] = group
        fields["kind"] = np.where(group >= 0, FIBRE_END, kind).astype(kind.dtype)
        return box, fields
    return patched


args = sys.argv[1:]
if args[:1] == ["--fibres"]:
    every = int(args[1])
    args = args[2:]
    case = args[1]
    BUILDERS[case].setup = with_fibres(BUILDERS[case].setup, every)
    # the fibres are one spacing long
    spacing = load_config(case, [a for a in args if "=" in a and not a.startswith("-")]).spacing_m
    args += ["--set", f"fibres.length_m={spacing!r}"]
sys.exit(main(args))
