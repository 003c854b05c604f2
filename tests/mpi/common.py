"""Shared pieces of the MPI test scripts: reproducible particle sets and gathers."""
from __future__ import annotations

import itertools

import numpy as np

from decomposition import Box, ParticleSet


def global_particles(seed: int, n: int, box: Box, pair_fraction: float = 0.2,
                     pair_length: float = 0.05) -> dict[str, np.ndarray]:
    """The same global particle set on every rank: positions, ids, groups (pairs of
    particles ``pair_length`` apart, as fibres), and a payload that is a function of id."""
    rng = np.random.default_rng(seed)
    lo, hi = np.asarray(box.lo), np.asarray(box.hi)
    x = lo + rng.random((n, box.dim)) * (hi - lo)
    groups = np.full(n, -1, dtype=np.int64)
    n_pairs = int(n * pair_fraction) // 2
    for k in range(n_pairs):
        a, b = 2 * k, 2 * k + 1
        groups[a] = groups[b] = 1000 + k
        d = rng.normal(size=box.dim)
        d *= pair_length / np.linalg.norm(d)
        x[b] = x[a] + d
    # pairs straddling every slab face of 2, 3 and 4 equal slabs, and the wrap at x = lo
    faces = [0.5, 1 / 3, 2 / 3, 0.25, 0.75, 0.0]
    for k, f in enumerate(faces):
        a, b = 2 * n_pairs + 2 * k, 2 * n_pairs + 2 * k + 1
        if b >= n:
            break
        groups[a] = groups[b] = 5000 + k
        c = lo + 0.5 * (hi - lo)
        # the midpoint just off the face (so its owner is clear), the ends either side
        c[0] = lo[0] + f * (hi[0] - lo[0]) + 0.05 * pair_length * (1 if k % 2 else -1)
        off = np.zeros(box.dim)
        off[0] = 0.4 * pair_length
        x[a], x[b] = c - off, c + off
        if f == 0.0 and box.periodic[0]:
            x[a, 0] += hi[0] - lo[0]  # wrapped into the box: the pair straddles the wrap
    # keep pair ends inside on non-periodic axes
    for ax in range(box.dim):
        if not box.periodic[ax]:
            x[:, ax] = np.clip(x[:, ax], lo[ax], np.nextafter(hi[ax], lo[ax]))
    ids = np.arange(n, dtype=np.int64) * 7 + 3  # ids need not be 0..n-1
    return {"id": ids, "group": groups, "x": x, "payload": payload(ids),
            "tag": (ids % 5).astype(np.int8)}


def payload(ids: np.ndarray) -> np.ndarray:
    return np.stack([np.sin(ids * 0.37), np.cos(ids * 0.11)], axis=1)


def scatter_arbitrarily(comm, fields: dict[str, np.ndarray]) -> ParticleSet:
    """Each rank takes every size-th particle (a group goes where its first member
    goes): a distribution unrelated to space."""
    n = len(fields["id"])
    home = np.arange(n) % comm.size
    g = fields["group"]
    for gid in np.unique(g[g >= 0]):
        m = np.flatnonzero(g == gid)
        home[m] = home[m[0]]
    sel = np.flatnonzero(home == comm.rank)
    return ParticleSet({k: v[sel] for k, v in fields.items()})


def gather(comm, ps: ParticleSet) -> dict[str, np.ndarray]:
    """All ranks' particles on every rank, with the rank that held each."""
    parts = comm.allgather({k: v for k, v in ps.items()})
    out = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    out["rank"] = np.concatenate([np.full(len(p["id"]), r) for r, p in enumerate(parts)])
    return out


def shift_combos(box: Box):
    opts = [(-1, 0, 1) if p else (0,) for p in box.periodic]
    return list(itertools.product(*opts))


def parse_box(spec: str, dim: int = 3) -> Box:
    """'ppn' -> a unit-ish box periodic on the axes marked p."""
    return Box(lo=(0.0,) * dim, hi=(1.0, 0.6, 0.4)[:dim], periodic=tuple(c == "p" for c in spec))
