r"""Is the mix one homogeneous mass? Counts of fibres and of aggregate per zone of the
spread (radial rings of a slump, lengths of an L-box trough) against a uniform spread.

For a component (fibres, or aggregate particles) with O_k items in zone k, where a
uniform spread would put E_k = N w_k (w_k the zone's share of the mix, sum w_k = 1,
N = sum O_k):

- the zone ratio O_k / E_k, with its sampling error sqrt((1 - w_k) / (N w_k)) (binomial);
- the segregation index S = sqrt(sum_k w_k (O_k / E_k - 1)^2), the mix-weighted rms
  deviation of the zone concentrations from the mean: 0 for a perfectly even spread;
  a uniform random spread of N items gives E[S^2] = (K - 1) / N over K zones, so
  S_sampling = sqrt((K - 1) / N) is the index that sampling alone produces;
- Pearson's chi^2 = sum_k (O_k - E_k)^2 / E_k (the multinomial test, K - 1 degrees of
  freedom) and its p-value: above 0.05, the counts are consistent with a uniform spread
  within their sampling error.

Settlement, the vertical segregation that the column segregation test (ASTM C1610)
measures: each particle's height in the layer as a share of the layer's depth where it
stands (0 at the floor, 1 at the top; :func:`relative_heights`), and
for the aggregate and the fibre ends the shift of their mean height from the matrix's
(the paste and mortar particles) with its sampling error
s_matrix sqrt(1/n + 1/n_matrix): a component that sinks through the matrix has a
negative shift, well beyond its sampling error.
"""
from __future__ import annotations

import numpy as np

from .kinds import AGGREGATE, FIBRE_END, FLUID


def zone_of(coordinate: np.ndarray, edges: np.ndarray) -> np.ndarray:
    """The zone index k of each coordinate in [edges[k], edges[k+1]); -1 outside."""
    k = np.searchsorted(edges, coordinate, side="right") - 1
    return np.where((k >= 0) & (k < len(edges) - 1), k, -1)


def uniformity(observed: np.ndarray, share: np.ndarray) -> dict:
    """The statistics of the module docstring for counts ``observed`` (K zones) against
    the zones' shares ``share`` of the mix (normalised here)."""
    # scipy.special's chi-square survival function is what scipy.stats.chi2.sf calls;
    # importing scipy.stats raised a slump's peak memory by about 20 MB a rank
    from scipy.special import chdtrc

    o = np.asarray(observed, dtype=float)
    w = np.asarray(share, dtype=float)
    w = w / w.sum()
    n = o.sum()
    k = len(o)
    if n == 0:
        return {"count": 0}
    e = n * w
    ratio = np.where(e > 0, o / np.where(e > 0, e, 1.0), np.nan)
    error = np.sqrt((1.0 - w) / (n * np.where(w > 0, w, np.nan)))
    use = e > 0
    s = float(np.sqrt(np.sum(w[use] * (ratio[use] - 1.0) ** 2)))
    chi2 = float(np.sum((o[use] - e[use]) ** 2 / e[use]))
    dof = int(use.sum()) - 1
    return {
        "count": int(n),
        "zone_counts": o.astype(int).tolist(),
        "zone_expected": e.tolist(),
        "zone_ratio": [None if not np.isfinite(r) else float(r) for r in ratio],
        "zone_ratio_error": [None if not np.isfinite(r) else float(r) for r in error],
        "segregation_index": s,
        "segregation_index_sampling": float(np.sqrt((k - 1) / n)),
        "chi2": chi2,
        "chi2_dof": dof,
        "chi2_p_value": float(chdtrc(dof, chi2)) if dof > 0 else float("nan"),
    }


def _tops(ij, z):
    """The distinct cells of ``ij`` (sorted) and the highest ``z`` in each."""
    cells, at = np.unique(ij, axis=0, return_inverse=True)
    top = np.full(len(cells), -np.inf)
    np.maximum.at(top, at.ravel(), z)
    return cells, top


def column_tops(x, cell, dist) -> tuple[np.ndarray, np.ndarray]:
    """The columns over the floor (the plane z = 0), cells of ``cell`` x ``cell`` m, that
    hold any of the points ``x`` on any rank, as (i, j) rows sorted, and the highest z in
    each; the same on every rank."""
    # this rank's cells first: the rows gathered are cells, not particles
    cells, top = _tops(np.floor(x[:, :2] / cell).astype(np.int64), x[:, 2])
    rows = dist.concatenate(np.column_stack([cells.astype(np.float64), top]))
    if len(rows) == 0:
        return np.empty((0, 2), np.int64), np.empty(0)
    return _tops(rows[:, :2].astype(np.int64), rows[:, 2])


#: edge of the floor's columns over which a particle's height in the layer is read
#: (:func:`relative_heights`), in spacings: a column of one spacing holds one to four
#: particles of a late slump spread, whose highest is a poor gauge of the layer's top
SETTLEMENT_COLUMN_DX = 2.0


def relative_heights(x, dx, dist) -> np.ndarray:
    """The height of each point of ``x`` in the layer, z / (z_top + dx/2), with the
    floor (a slump's plate, an L-box's floor) at z = 0 and z_top the highest of the
    points (on all ranks) in its column (:data:`SETTLEMENT_COLUMN_DX` spacings square):
    about uniform on (0, 1) for any component of a well-mixed layer."""
    cell = SETTLEMENT_COLUMN_DX * dx
    cells, top = column_tops(x, cell, dist)
    if len(x) == 0:
        return np.empty(0)
    ij = np.floor(x[:, :2] / cell).astype(np.int64)
    lo = cells.min(axis=0)
    span = int(cells[:, 1].max() - lo[1]) + 1
    keys = (cells[:, 0] - lo[0]) * span + (cells[:, 1] - lo[1])  # sorted, as the rows are
    at = np.searchsorted(keys, (ij[:, 0] - lo[0]) * span + (ij[:, 1] - lo[1]))
    return x[:, 2] / (top[at] + 0.5 * dx)


def settlement(x: np.ndarray, kind: np.ndarray, dx: float, dist) -> dict:
    """The settlement statistics of the module docstring for the local mix particles at
    ``x`` of kinds ``kind`` on a floor at z = 0, the lattice spacing ``dx`` (summed over
    the ranks of ``dist``): the columns' edge ``column_m``, the matrix's count and mean
    height in the layer (:func:`relative_heights`), and for the aggregate and the fibre
    ends where there are any, their count, mean height, shift from the matrix's and its
    sampling error."""
    relative_height = relative_heights(x, dx, dist)

    def moments(rows):
        h = relative_height[rows]
        n, s1, s2 = dist.sum(np.array([float(len(h)), h.sum(), (h * h).sum()]))
        return n, (s1 / n if n else float("nan")), (s2 / n if n else float("nan"))

    n_m, mean_m, sq_m = moments(kind == FLUID)
    out = {"column_m": SETTLEMENT_COLUMN_DX * dx,
           "matrix": {"count": int(n_m), "relative_height_mean": float(mean_m)}}
    sd_m = np.sqrt(max(sq_m - mean_m ** 2, 0.0)) * np.sqrt(n_m / max(n_m - 1, 1))
    for name, code in (("aggregate", AGGREGATE), ("fibre_ends", FIBRE_END)):
        n, mean, _ = moments(kind == code)
        if n == 0:
            continue
        out[name] = {"count": int(n), "relative_height_mean": float(mean), "shift": float(mean - mean_m),
                     "shift_sampling_error": float(sd_m * np.sqrt(1.0 / n + 1.0 / max(n_m, 1)))}
    return out
