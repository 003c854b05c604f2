"""decomposition.blocks.to_dense_block on scattered rows, on any rank count.

usage: check_dense_block.py SEED

Keys 0..n-1 are dealt out unevenly (the last rank empty when there are several), with
fields of several dtypes and shapes. Checks that every rank receives its block of
block_bounds with row k - lo holding key k's rows, the same as to_key_blocks, and that a
repeated key and a key out of range each raise ValueError on every rank.
"""
import sys

import numpy as np
from mpi4py import MPI

from decomposition.blocks import block_bounds, to_dense_block, to_key_blocks

comm = MPI.COMM_WORLD
seed = int(sys.argv[1])
n = 1013
rng = np.random.default_rng(seed)
keys = rng.permutation(n).astype(np.int64)
glob = {"x": rng.random((n, 3)), "kind": rng.integers(0, 4, n).astype(np.int8),
        "flag": rng.random(n) < 0.5, "pair": rng.integers(-5, 5, (n, 2)),
        "w": rng.random(n).astype(np.float32)}
holders = max(comm.size - 1, 1)
owner = rng.integers(0, holders, n) if comm.size > 1 else np.zeros(n, np.int64)
# uneven: rank 0 takes a double share
owner = np.where(rng.random(n) < 0.3, 0, owner)
mine = owner == comm.rank
fields = {k: v[mine] for k, v in glob.items()}

got = to_dense_block(comm, fields, keys[mine], n)
lo, hi = block_bounds(n, comm.size, comm.rank)
by_key = np.argsort(keys)[lo:hi]          # the global row of each key of the block
ref, ref_keys = to_key_blocks(comm, fields, keys[mine], n)
assert np.array_equal(ref_keys, np.arange(lo, hi))
for k, v in glob.items():
    assert got[k].dtype == v.dtype and got[k].shape == (hi - lo,) + v.shape[1:], k
    assert np.array_equal(got[k], v[by_key]), k
    assert np.array_equal(got[k], ref[k]), k

for bad, what in ((np.where(keys == 3, 5, keys), "missing or repeated"),
                  (np.where(keys == 3, n, keys), "lie outside"),
                  (np.where(keys == 3, -1, keys), "lie outside")):
    try:
        to_dense_block(comm, fields, bad[mine], n)
    except ValueError as e:
        assert what in str(e), str(e)
    else:
        raise AssertionError(f"no error for keys that {what}")
comm.Barrier()
if comm.rank == 0:
    print(f"OK dense block ranks={comm.size}", flush=True)
