"""Distributed preconditioned conjugate gradients."""
from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from mpi4py import MPI

from .reduce import global_dot


@dataclass(frozen=True)
class CGResult:
    """What a solve returns: the solution (owned entries), the iterations taken, the
    final relative residual ||b - A x|| / ||b|| and whether it reached the tolerance."""

    x: np.ndarray
    iterations: int
    residual: float
    converged: bool


def cg(
    comm: MPI.Comm,
    matvec: Callable[[np.ndarray], np.ndarray],
    b: np.ndarray,
    *,
    refresh: Callable[[np.ndarray], np.ndarray] | None = None,
    precond: Callable[[np.ndarray], np.ndarray] | np.ndarray | None = None,
    x0: np.ndarray | None = None,
    rtol: float = 1e-8,
    atol: float = 0.0,
    maxiter: int = 1000,
) -> CGResult:
    """Solve ``A x = b`` for a symmetric positive definite ``A`` spread over ranks.

    Parameters
    ----------
    matvec
        ``matvec(x_all) -> (A x)_owned`` where ``x_all`` holds the owned entries followed
        by the ghost entries (as ``refresh`` returns them).
    b
        the owned part of the right-hand side, shape ``(n,)`` or ``(n, k)``: a trailing
        axis solves k systems with the same operator as one block-diagonal system.
    refresh
        ``refresh(x_owned) -> x_ghosts``, the halo exchange; ``None`` when there are no
        ghosts (one rank, no periodic images).
    precond
        the inverse of a preconditioner: a callable on owned vectors, or an array of
        the same shape as ``b`` to multiply by (Jacobi: ``1 / diag(A)``).
    x0
        the starting guess (warm start), default zero.
    rtol, atol
        stop once ``||r|| <= max(rtol * ||b||, atol)``, judged on global norms so every
        rank stops at the same iteration.

    Notes
    -----
    The standard PCG recurrence (Hestenes & Stiefel 1952; Saad, *Iterative Methods for
    Sparse Linear Systems*, 2nd ed., Alg. 9.1). Every inner product is a global
    reduction: every rank sees the same alpha and beta and the same stopping decision.
    """
    b = np.asarray(b, dtype=np.float64)

    def apply(v):
        full = v if refresh is None else np.concatenate([v, refresh(v)])
        return matvec(full)

    if precond is None:
        def psolve(r):
            return r
    elif callable(precond):
        psolve = precond
    else:
        minv = np.asarray(precond, dtype=np.float64)

        def psolve(r):
            return minv * r

    x = np.zeros_like(b) if x0 is None else np.array(x0, dtype=np.float64, copy=True).reshape(b.shape)
    bnorm = np.sqrt(global_dot(comm, b, b))
    target = max(rtol * bnorm, atol)
    if bnorm == 0.0:
        return CGResult(np.zeros_like(b), 0, 0.0, True)
    r = b - apply(x) if x0 is not None else b.copy()
    rnorm = np.sqrt(global_dot(comm, r, r))
    if rnorm <= target:
        return CGResult(x, 0, rnorm / bnorm, True)
    z = psolve(r)
    p = z.copy()
    rz = global_dot(comm, r, z)
    it = 0
    while it < maxiter:
        it += 1
        q = apply(p)
        pq = global_dot(comm, p, q)
        if pq <= 0.0:
            # A not positive definite along p (or p = 0): report what we have.
            break
        alpha = rz / pq
        x += alpha * p
        r -= alpha * q
        rnorm = np.sqrt(global_dot(comm, r, r))
        if rnorm <= target:
            return CGResult(x, it, rnorm / bnorm, True)
        z = psolve(r)
        rz_new = global_dot(comm, r, z)
        p *= rz_new / rz
        p += z
        rz = rz_new
    return CGResult(x, it, rnorm / bnorm, rnorm <= target)
