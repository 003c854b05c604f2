r"""The matrix of one CG solve as a compact CSR (numba): the system of
:func:`parsph.operators.masked_matvec` with its known columns dropped, the scale folded
into the weights and 32-bit column indices, so that the matvec, the solve's main cost,
reads 12 bytes per coupling and tests nothing (about 2.3 times faster than
``masked_matvec``, measured on the slump's pressure system: 6.7 against 15.6 ms for
2.6 million couplings).

The system is :math:`(A u)_i = d_i u_i - \sum_k a_k u_{j_k}` over the row's couplings,
with :math:`a = scale\, c_{ij}` for unknown rows i and unknown columns j; a known row
has no couplings (:math:`(A u)_i = d_i u_i`).
"""
from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True)
def compact(offsets, indices, weights, scale, unknown):
    """(offsets, columns int32, scale * weights) of the unknown rows' couplings to
    unknown columns; a known row is empty."""
    n = len(offsets) - 1
    count = 0
    for i in range(n):
        if unknown[i]:
            for k in range(offsets[i], offsets[i + 1]):
                if unknown[indices[k]]:
                    count += 1
    out_off = np.zeros(n + 1, np.int64)
    out_idx = np.empty(count, np.int32)
    out_w = np.empty(count)
    m = 0
    for i in range(n):
        if unknown[i]:
            for k in range(offsets[i], offsets[i + 1]):
                j = indices[k]
                if unknown[j]:
                    out_idx[m] = j
                    out_w[m] = scale * weights[k]
                    m += 1
        out_off[i + 1] = m
    return out_off, out_idx, out_w


@njit(cache=True)
def matvec(offsets, indices, weights, diag, u, out):
    r"""out_i = diag_i u_i - \sum_k a_k u_{j_k} for a vector ``u`` (owned + ghost entries)."""
    n = len(offsets) - 1
    for i in range(n):
        acc = 0.0
        for k in range(offsets[i], offsets[i + 1]):
            acc += weights[k] * u[indices[k]]
        out[i] = diag[i] * u[i] - acc


@njit(cache=True)
def matvec3(offsets, indices, weights, diag, u, out):
    r"""The same for three components at once, ``u`` of shape (n_all, 3)."""
    n = len(offsets) - 1
    for i in range(n):
        a0 = 0.0
        a1 = 0.0
        a2 = 0.0
        for k in range(offsets[i], offsets[i + 1]):
            j = indices[k]
            w = weights[k]
            a0 += w * u[j, 0]
            a1 += w * u[j, 1]
            a2 += w * u[j, 2]
        d = diag[i]
        out[i, 0] = d * u[i, 0] - a0
        out[i, 1] = d * u[i, 1] - a1
        out[i, 2] = d * u[i, 2] - a2
