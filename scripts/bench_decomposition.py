"""Benchmark of the physics-free machinery: migration, halo build and refresh, CG.

Run by scripts/bench under mpiexec; prints one JSON object (rank 0).
usage: python -m mpi4py scripts/bench_decomposition.py N_PARTICLES [CG_ITERATIONS]
"""
import json
import sys
import time

import numba
import numpy as np
from mpi4py import MPI

from decomposition import Box, Distributor, ParticleSet
from parsph.neighbours import build_neighbours


@numba.njit(cache=True)
def laplacian_matvec(offsets, indices, weights, diag, v, out):
    """out_i = diag_i v_i - sum_j w_ij v_j over the CSR neighbours of i."""
    for i in range(len(offsets) - 1):
        acc = diag[i] * v[i]
        for k in range(offsets[i], offsets[i + 1]):
            acc -= weights[k] * v[indices[k]]
        out[i] = acc


def timed(comm, fn, repeat=1):
    comm.Barrier()
    t0 = time.perf_counter()
    for _ in range(repeat):
        result = fn()
    comm.Barrier()
    return (time.perf_counter() - t0) / repeat, result


def main():
    comm = MPI.COMM_WORLD
    n_total = int(float(sys.argv[1]))
    cg_iters = int(sys.argv[2]) if len(sys.argv) > 2 else 50
    box = Box((0, 0, 0), (2.0, 1.0, 1.0))
    dx = (2.0 / n_total) ** (1 / 3)
    width = 2.6 * dx  # an SPH support of 2h with h = 1.3 dx
    rng = np.random.default_rng(comm.rank)
    # each rank starts with a random share of the particles, all over the box
    n_local = n_total // comm.size + (comm.rank < n_total % comm.size)
    first = comm.exscan(n_local) or 0
    x = np.asarray(box.lo) + rng.random((n_local, 3)) * box.length
    ps = ParticleSet({"id": np.arange(first, first + n_local), "x": x,
                      "v": np.zeros((n_local, 3)), "p": np.zeros(n_local)})
    dist = Distributor(box, axis=0, comm=comm)
    t_first_migration, ps = timed(comm, lambda: dist.migrate(ps))
    ps["x"] = ps["x"] + rng.normal(scale=0.05 * dx, size=ps["x"].shape)
    t_migrate, ps = timed(comm, lambda: dist.migrate(ps))
    t_halo, halo = timed(comm, lambda: dist.build_halo(ps, width))
    t_ghosts, gh = timed(comm, lambda: dist.ghosts(ps))
    f = np.ascontiguousarray(ps["p"])
    t_scalar, _ = timed(comm, lambda: dist.refresh(f), repeat=50)
    v = np.ascontiguousarray(ps["v"])
    t_vector, _ = timed(comm, lambda: dist.refresh(v), repeat=50)

    xa = np.concatenate([ps["x"], gh["x"]])
    t_nbr, (off, idx, r) = timed(comm, lambda: build_neighbours(xa, width, len(ps)))
    w = (1 - r / width) ** 2
    diag = np.zeros(len(ps))
    np.add.at(diag, np.repeat(np.arange(len(ps)), np.diff(off)), w)
    diag += 0.01
    out = np.empty(len(ps))

    def matvec(v_all):
        laplacian_matvec(off, idx, w, diag, v_all, out)
        return out.copy()

    b = np.sin(ps.ids * 1e-3)
    dist.cg(matvec, b, precond=1 / diag, rtol=0.0, maxiter=2)  # compile
    t_cg, res = timed(comm, lambda: dist.cg(matvec, b, precond=1 / diag, rtol=0.0, maxiter=cg_iters))
    ghosts = comm.allreduce(len(gh))
    sent_bytes_scalar = comm.allreduce(halo.n_sent * 8)
    if comm.rank == 0:
        print(json.dumps({
            "benchmark": "decomposition", "particles": n_total, "ranks": comm.size,
            "halo_width_m": width, "ghosts_total": ghosts,
            "migration_first_s": t_first_migration, "migration_after_small_move_s": t_migrate,
            "halo_build_s": t_halo, "ghost_fields_all_s": t_ghosts,
            "halo_refresh_scalar_s": t_scalar, "halo_refresh_vector3_s": t_vector,
            "halo_refresh_scalar_bytes_total": sent_bytes_scalar,
            "halo_refresh_scalar_GBps": sent_bytes_scalar / max(t_scalar, 1e-12) / 1e9,
            "neighbour_search_s": t_nbr,
            "neighbours_per_particle": float(len(idx) / max(len(ps), 1)),
            "cg_iterations": res.iterations, "cg_time_per_iteration_s": t_cg / res.iterations,
            "cg_unknown_iterations_per_s": n_total * res.iterations / t_cg,
        }))


if __name__ == "__main__":
    main()
