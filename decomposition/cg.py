"""Distributed preconditioned conjugate gradients."""
from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from mpi4py import MPI

from .reduce import global_sum


@dataclass(frozen=True)
class CGResult:
    """What a solve returns: the solution (owned entries), the iterations taken, the
    final relative residual ||b - A x|| / ||b|| and whether it reached the tolerance;
    ``seconds`` splits the solve's wall time into ``matvec``, ``refresh`` (the halo
    exchange before each matvec), ``reduce`` (the global inner products) and
    ``precond``; the rest is the vector updates."""

    x: np.ndarray
    iterations: int
    residual: float
    converged: bool
    seconds: dict = field(default_factory=dict, compare=False)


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
        the inverse of a preconditioner: a callable on owned vectors, an array of the
        same shape as ``b`` to multiply by (Jacobi: ``1 / diag(A)``), or an object with
        a method ``fused(r) -> (z, r.r, r.z)`` that returns the global inner products
        with the preconditioned residual z from the reduction it makes itself, and
        optionally ``start(x, r) -> (x, r)``, which moves the start and its residual
        before the first iteration (a deflation preconditioner's coarse correction).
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
    An iteration makes two reductions: p.q, then r.r and r.z together (z is formed
    before the convergence test), each a latency on many ranks or a loaded machine.
    """
    b = np.asarray(b, dtype=np.float64)
    clock = time.perf_counter
    seconds = {"matvec": 0.0, "refresh": 0.0, "reduce": 0.0, "precond": 0.0}

    def apply(v):
        t0 = clock()
        full = v if refresh is None else np.concatenate([v, refresh(v)])
        t1 = clock()
        out = matvec(full)
        seconds["refresh"] += t1 - t0
        seconds["matvec"] += clock() - t1
        return out

    def dots(*pairs):
        t0 = clock()
        local = np.array([float(np.vdot(a.ravel(), c.ravel())) if a.size else 0.0 for a, c in pairs])
        out = global_sum(comm, local)
        seconds["reduce"] += clock() - t0
        return out

    if precond is None:
        def apply_m(r):
            return r
    elif hasattr(precond, "fused"):
        apply_m = None
    elif callable(precond):
        apply_m = precond
    else:
        minv = np.asarray(precond, dtype=np.float64)

        def apply_m(r):
            return minv * r

    def psolve(r):
        """(z, r.r, r.z) with one reduction."""
        if apply_m is None:
            t0 = clock()
            z, rr, rz = precond.fused(r)
            seconds["precond"] += clock() - t0
            return z, rr, rz
        t0 = clock()
        z = apply_m(r)
        seconds["precond"] += clock() - t0
        rr, rz = dots((r, r), (r, z))
        return z, rr, rz

    x = np.zeros_like(b) if x0 is None else np.array(x0, dtype=np.float64, copy=True).reshape(b.shape)
    bnorm = np.sqrt(dots((b, b))[0])
    target = max(rtol * bnorm, atol)
    if bnorm == 0.0:
        return CGResult(np.zeros_like(b), 0, 0.0, True, seconds)
    r = b - apply(x) if x0 is not None else b.copy()
    if hasattr(precond, "start"):
        t0 = clock()
        x, r = precond.start(x, r)
        seconds["precond"] += clock() - t0
    z, rr, rz = psolve(r)
    rnorm = np.sqrt(rr)
    if rnorm <= target:
        return CGResult(x, 0, rnorm / bnorm, True, seconds)
    p = z.copy()
    it = 0
    while it < maxiter:
        it += 1
        q = apply(p)
        pq = dots((p, q))[0]
        if pq <= 0.0:
            # A not positive definite along p (or p = 0): report what we have.
            break
        alpha = rz / pq
        x += alpha * p
        r -= alpha * q
        z, rr, rz_new = psolve(r)
        rnorm = np.sqrt(rr)
        if rnorm <= target:
            return CGResult(x, it, rnorm / bnorm, True, seconds)
        p *= rz_new / rz
        p += z
        rz = rz_new
    return CGResult(x, it, rnorm / bnorm, rnorm <= target, seconds)
