"""parsph: parallel ISPH for self-compacting concrete with steel fibres."""
import os

# One MPI rank per core: a threaded BLAS under every rank (numpy's OpenBLAS starts one
# thread per core) makes the ranks fight for the cores, and the global dot products of
# CG slowed down 300-fold in a 2-rank run here. Must be set before numpy is imported;
# a user's own setting wins.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

__version__ = "0.1.0"
