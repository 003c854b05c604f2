"""Groups of particles that move as one (the two ends of a fibre)."""
from __future__ import annotations

import numpy as np

from .box import Box


def group_members(groups: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """CSR view of the local groups.

    Returns ``(labels, offsets, members)``: the distinct group ids present (>= 0,
    ascending), and for the k-th of them the local indices
    ``members[offsets[k]:offsets[k+1]]`` (ascending).
    """
    grouped = np.flatnonzero(groups >= 0)
    order = grouped[np.argsort(groups[grouped], kind="stable")]
    labels, counts = np.unique(groups[order], return_counts=True)
    offsets = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
    return labels, offsets, order


def anchors(x: np.ndarray, groups: np.ndarray, box: Box) -> np.ndarray:
    """The anchor of each particle: its own position, or for a group member the
    midpoint (mean) of its group, found with minimum-image separations on periodic
    axes so that a group split by the wrap gets a midpoint next to its members."""
    a = np.array(x, dtype=np.float64, copy=True)
    labels, offsets, members = group_members(groups)
    if len(labels) == 0:
        return a
    sizes = np.diff(offsets)
    first = members[offsets[:-1]]
    ref = np.repeat(first, sizes)
    d = box.minimum_image(x[members] - x[ref])
    gid = np.repeat(np.arange(len(labels)), sizes)
    mean = np.zeros((len(labels), x.shape[1]))
    np.add.at(mean, gid, d)
    mean /= sizes[:, None]
    a[members] = x[first][gid] + mean[gid]
    return a
