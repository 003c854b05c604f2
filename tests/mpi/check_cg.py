"""The distributed CG solves a graph-Laplacian system on scattered particles.

usage: check_cg.py SEED BOXSPEC SCENARIO OUT.npz
Checks the solution against a dense serial solve (also over a subset of the particles,
the others known) and writes iterations and the solution by id, so the test can compare
rank counts.
"""
import sys

import numpy as np
from mpi4py import MPI

from common import gather, global_particles, parse_box, scatter_arbitrarily
from decomposition import Distributor

comm = MPI.COMM_WORLD
seed, spec, scenario, out = int(sys.argv[1]), sys.argv[2], sys.argv[3], sys.argv[4]
box = parse_box(spec)
N, R = 2000, 0.1
ref = global_particles(seed, N, box, pair_fraction=0.0)
if scenario == "all-on-one":
    ref["x"][:, 0] = 0.05 + 0.15 * ref["x"][:, 0]
dist = Distributor(box, axis=0, comm=comm)
ps = dist.migrate(scatter_arbitrarily(comm, ref))
dist.build_halo(ps, R)
gh = dist.ghosts(ps, ["x"])
n = len(ps)
xa = np.concatenate([ps["x"], gh["x"]])
ida = np.concatenate([ps.ids, gh.ids])


def shift_of(ids):
    return 0.05 + 0.1 * ((ids * 0.6180339887) % 1.0)


# rows of A for the owned particles: A_ii = sum_j w_ij + c_i, A_ij = -w_ij
d = np.linalg.norm(ps["x"][:, None, :] - xa[None, :, :], axis=2)
W = np.where((d < R) & (ida[None, :] != ps.ids[:, None]), (1 - d / R) ** 2, 0.0)
diag = W.sum(axis=1) + shift_of(ps.ids)


def matvec(v_all):
    return diag[:, None] * v_all[:n] - W @ v_all if v_all.ndim == 2 else diag * v_all[:n] - W @ v_all


b = np.stack([np.sin(ps.ids * 0.01), np.cos(ps.ids * 0.003), np.ones(n)], axis=1)
res1 = dist.cg(matvec, b[:, 0], precond=1.0 / diag, rtol=1e-10, maxiter=2000)
res3 = dist.cg(matvec, b, precond=(1.0 / diag)[:, None], rtol=1e-10, maxiter=2000)
assert res1.converged and res3.converged, (res1.iterations, res1.residual)
assert res1.residual <= 1e-10
# warm start from the solution: done at once
res_w = dist.cg(matvec, b[:, 0], precond=1.0 / diag, x0=res1.x, rtol=1e-10)
assert res_w.iterations <= 1, res_w.iterations

# over a subset (every fifth particle by id known, x = 0 there): the vectors hold the
# subset's entries alone, and the refresh brings its ghosts
free_a = np.concatenate([ps.ids, gh.ids]) % 5 != 0
free = free_a[:n]
w_s, diag_s = W[np.ix_(free, free_a)], diag[free]


def matvec_s(v_all):
    return diag_s * v_all[:len(diag_s)] - w_s @ v_all


res_s = dist.cg(matvec_s, b[free, 0], subset=free_a, precond=1.0 / diag_s, rtol=1e-10, maxiter=2000)
assert res_s.converged, (res_s.iterations, res_s.residual)
sub = gather(comm, type(ps)({"id": ps.ids[free], "xs": res_s.x}))

sol = gather(comm, type(ps)({"id": ps.ids, "x1": res1.x, "x3": res3.x}))
iters = comm.allgather((res1.iterations, res3.iterations, res_s.iterations))
assert len(set(iters)) == 1, f"ranks disagree on the iteration count: {iters}"
if comm.rank == 0:
    # dense serial reference with minimum-image distances
    order = np.argsort(ref["id"])
    X, ids = ref["x"][order], ref["id"][order]
    D = np.linalg.norm(box.minimum_image(X[:, None, :] - X[None, :, :]), axis=2)
    A = -np.where((D < R) & ~np.eye(N, dtype=bool), (1 - D / R) ** 2, 0.0)
    A[np.diag_indices(N)] = -A.sum(axis=1) + shift_of(ids)
    B = np.stack([np.sin(ids * 0.01), np.cos(ids * 0.003), np.ones(N)], axis=1)
    x_dense = np.linalg.solve(A, B)
    o = np.argsort(sol["id"])
    err1 = np.abs(sol["x1"][o] - x_dense[:, 0]).max() / np.abs(x_dense[:, 0]).max()
    err3 = np.abs(sol["x3"][o] - x_dense).max() / np.abs(x_dense).max()
    assert err1 < 1e-8 and err3 < 1e-8, (err1, err3)
    keep = ids % 5 != 0
    xs_dense = np.linalg.solve(A[np.ix_(keep, keep)], B[keep, 0])
    os_ = np.argsort(sub["id"])
    assert np.array_equal(sub["id"][os_], ids[keep])
    errs = np.abs(sub["xs"][os_] - xs_dense).max() / np.abs(xs_dense).max()
    assert errs < 1e-8, errs
    np.savez(out, ids=sol["id"][o], x1=sol["x1"][o], x3=sol["x3"][o], xs=sub["xs"][os_],
             iterations=np.array(iters[0]))
    print(f"OK cg ranks={comm.size} box={spec} scenario={scenario} iterations={iters[0]} "
          f"residual={res1.residual:.2e} error_vs_dense={err1:.2e},{err3:.2e}")
