r"""The matrix of one CG solve as a compact symmetric CSR (numba).

The system of :func:`parsph.operators.masked_matvec`,
:math:`(A u)_i = d_i u_i - \sum_j a_{ij} u_j` with :math:`a_{ij} = scale\, c_{ij}` over
the unknown rows i and unknown columns j (a known row has no couplings), is symmetric
(:math:`c_{ij} = c_{ji}` bit for bit: the weights of :mod:`parsph.operators` are
symmetric expressions of the pair). It is stored as its upper half: row i holds its
couplings to the columns j > i, owned or ghost (the ghosts come after the owned
particles); the matvec adds each owned-owned coupling to both rows, and a coupling to a
ghost to the owned row alone (the ghost's row is its owner's). With the scale folded in,
32-bit column indices and the known rows and columns dropped (the vectors of a solve
hold only its unknowns: a slump's walls are half of the particles of a step, and every
one is known in the viscous solve), a matvec reads about 6 bytes per coupling and tests
nothing: 2.6 ms against 15.6 ms for ``masked_matvec`` on the slump's
pressure system (2.6 million couplings, one core).
"""
from __future__ import annotations

import numpy as np
from numba import njit
from .compiled import use_compiled


def numbering(unknown_a, n):
    """The index of every unknown among the unknowns, owned rows first, then the
    ghosts' (-1 for a known row), for ``unknown_a`` over the ``n`` owned particles
    followed by the ghosts: the vectors of a solve hold only the unknowns."""
    number = np.full(len(unknown_a), -1, np.int64)
    owned = np.flatnonzero(unknown_a[:n])
    number[owned] = np.arange(len(owned))
    ghosts = n + np.flatnonzero(unknown_a[n:])
    number[ghosts] = len(owned) + np.arange(len(ghosts))
    return number


@njit(cache=True)
def upper_size(offsets, indices, number):
    """(rows, couplings) of the compact upper half of :func:`compact`: the owned
    unknowns, and their couplings to the unknown columns after them."""
    rows = 0
    count = 0
    for i in range(len(offsets) - 1):
        row = number[i]
        if row >= 0:
            rows += 1
            for k in range(offsets[i], offsets[i + 1]):
                count += number[indices[k]] > row
    return rows, count


@njit(cache=True)
def compact(offsets, indices, weights, scale, number):
    """(offsets, columns int32, scale * weights) of the couplings of the unknown rows
    to the unknown columns after them, in the numbering ``number`` of the unknowns
    (:func:`numbering`; -1 for a known particle): one row for each owned unknown, in
    order."""
    n = len(offsets) - 1
    rows, count = upper_size(offsets, indices, number)
    out_off = np.zeros(rows + 1, np.int64)
    # branch-free (the neighbours of a row come in cell order, so "after" is a coin
    # toss): every coupling is written, the end moves past those kept; one slot spare
    out_idx = np.empty(count + 1, np.int32)
    out_w = np.empty(count + 1)
    m = 0
    for i in range(n):
        row = number[i]
        if row >= 0:
            for k in range(offsets[i], offsets[i + 1]):
                col = number[indices[k]]
                out_idx[m] = col
                out_w[m] = scale * weights[k]
                m += col > row
            out_off[row + 1] = m
    return out_off, out_idx[:count], out_w[:count]


@njit(cache=True)
def matvec(offsets, indices, weights, diag, u, out):
    r"""out_i = diag_i u_i - \sum_j a_ij u_j for the owned rows, from the upper half
    (module docstring); ``u`` holds the owned entries followed by the ghosts'."""
    n = len(offsets) - 1
    for i in range(n):
        out[i] = diag[i] * u[i]
    for i in range(n):
        ui = u[i]
        acc = 0.0
        for k in range(offsets[i], offsets[i + 1]):
            j = indices[k]
            w = weights[k]
            acc += w * u[j]
            if j < n:
                out[j] -= w * ui
        out[i] -= acc


@njit(cache=True)
def matvec3(offsets, indices, weights, diag, u, out):
    r"""The same for three components at once, ``u`` of shape (n_all, 3)."""
    n = len(offsets) - 1
    for i in range(n):
        d = diag[i]
        out[i, 0] = d * u[i, 0]
        out[i, 1] = d * u[i, 1]
        out[i, 2] = d * u[i, 2]
    for i in range(n):
        u0 = u[i, 0]
        u1 = u[i, 1]
        u2 = u[i, 2]
        a0 = 0.0
        a1 = 0.0
        a2 = 0.0
        for k in range(offsets[i], offsets[i + 1]):
            j = indices[k]
            w = weights[k]
            a0 += w * u[j, 0]
            a1 += w * u[j, 1]
            a2 += w * u[j, 2]
            if j < n:
                out[j, 0] -= w * u0
                out[j, 1] -= w * u1
                out[j, 2] -= w * u2
        out[i, 0] -= a0
        out[i, 1] -= a1
        out[i, 2] -= a2


# the kernels compiled ahead of time, where they are built from these sources
use_compiled(globals())
