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
stands (0 at the plate, 1 at the top; :func:`parsph.cases.slump.relative_heights`), and
for the aggregate and the fibre ends the shift of their mean height from the matrix's
(the paste and mortar particles) with its sampling error
s_matrix sqrt(1/n + 1/n_matrix): a component that sinks through the matrix has a
negative shift, well beyond its sampling error.
"""
from __future__ import annotations

import numpy as np
from scipy import stats

from .kinds import AGGREGATE, FIBRE_END, FLUID


def zone_of(coordinate: np.ndarray, edges: np.ndarray) -> np.ndarray:
    """The zone index k of each coordinate in [edges[k], edges[k+1]); -1 outside."""
    k = np.searchsorted(edges, coordinate, side="right") - 1
    return np.where((k >= 0) & (k < len(edges) - 1), k, -1)


def uniformity(observed: np.ndarray, share: np.ndarray) -> dict:
    """The statistics of the module docstring for counts ``observed`` (K zones) against
    the zones' shares ``share`` of the mix (normalised here)."""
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
        "chi2_p_value": float(stats.chi2.sf(chi2, dof)) if dof > 0 else float("nan"),
    }


def settlement(relative_height: np.ndarray, kind: np.ndarray, dist) -> dict:
    """The settlement statistics of the module docstring from the heights in the layer
    ``relative_height`` of the local mix particles of kinds ``kind`` (summed over the
    ranks of ``dist``): the matrix's count and mean height, and for the aggregate and the
    fibre ends where there are any, their count, mean height, shift from the matrix's
    and its sampling error."""
    def moments(rows):
        h = relative_height[rows]
        n, s1, s2 = dist.sum(np.array([float(len(h)), h.sum(), (h * h).sum()]))
        return n, (s1 / n if n else float("nan")), (s2 / n if n else float("nan"))

    n_m, mean_m, sq_m = moments(kind == FLUID)
    out = {"matrix": {"count": int(n_m), "relative_height_mean": float(mean_m)}}
    sd_m = np.sqrt(max(sq_m - mean_m ** 2, 0.0)) * np.sqrt(n_m / max(n_m - 1, 1))
    for name, code in (("aggregate", AGGREGATE), ("fibre_ends", FIBRE_END)):
        n, mean, _ = moments(kind == code)
        if n == 0:
            continue
        out[name] = {"count": int(n), "relative_height_mean": float(mean), "shift": float(mean - mean_m),
                     "shift_sampling_error": float(sd_m * np.sqrt(1.0 / n + 1.0 / max(n_m, 1)))}
    return out
