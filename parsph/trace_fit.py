r"""Fitting ellipses to fibre traces where moments are not enough: blobs of touching or
overlapping traces (:func:`fit_blob`), and nearly round traces (:func:`refine_ellipse`).

In a section every fibre trace is an ellipse whose minor axis is the fibre diameter d_f
(DESIGN §3). Where traces touch or overlap, thresholding leaves one blob, and its
moments describe none of them. The blob is taken apart by analysis by synthesis:

1. first guesses: a distance-transform watershed of the blob, with one marker per
   connected core deeper than 0.35 d_f (a long trace's core is one strip, however
   long; the neck between two touching traces is shallower), each piece's moments
   giving a centre, angle and length;
2. a joint least-squares fit of K ellipses of minor axis d_f (known) to the observed
   coverage of the blob's window: the model coverage of ellipse k is
   clip(1/2 - delta_k, 0, 1) with delta_k the first-order distance (px) of a pixel
   centre to the outline (a one-pixel anti-aliasing ramp), and K ellipses combine as
   1 - prod_k (1 - c_k);
3. growth: candidates with one more ellipse -- one placed where the observed coverage
   exceeds the model by more than 1/2 on at least a third of a trace's cross-section,
   or one ellipse split in two by a 2-means of its pixels (two traces side by side that
   one compromise ellipse covers) -- are fitted, and the best is kept when it lowers
   the cost by a third;
4. pruning: an ellipse is dropped, or two are replaced by one, when the cost rises by
   less than a tenth of a round trace's area (px) without it (a single trace the
   watershed cut in two).

Each ellipse has 4 parameters (centre x, y in px with y up, q = ln(a/b) >= 0 and the
angle of the major axis), b = d_f / 2 fixed.
"""
from __future__ import annotations

import numpy as np

__all__ = ["ellipse_level", "fit_blob", "refine_ellipse", "render_ellipses"]

#: Largest number of traces fitted to one blob.
K_MAX = 8
#: Depth (in fibre diameters) of the distance map that marks a trace's core.
_CORE_DEPTH = 0.35
#: Cores smaller than this (px) are specks, not traces.
_MIN_CORE_PX = 4


def ellipse_level(du, dv, a, b, ca, sa):
    """(x/a)^2 + (y/b)^2 in the ellipse's own axes, and the first-order distance
    (F - 1) / |grad F| to its outline, for offsets (du, dv) from its centre (v up) and
    cos/sin of its angle."""
    x = du * ca + dv * sa
    y = -du * sa + dv * ca
    f = (x / a) ** 2 + (y / b) ** 2
    grad = 2.0 * np.hypot(x / a ** 2, y / b ** 2)
    return f, (f - 1.0) / np.maximum(grad, 1e-12)


def _coverage_of(p, b: float, x, y):
    """Model coverage of one ellipse p = (xc, yc, q, theta) at (x, y)."""
    xc, yc, q, th = p
    _, dist = ellipse_level(x - xc, y - yc, b * np.exp(q), b, np.cos(th), np.sin(th))
    return np.clip(0.5 - dist, 0.0, 1.0)


def render_ellipses(params, b: float, x, y):
    """Model coverage at pixel centres (x right, y up) of ellipses ``params`` (K, 4) =
    (xc, yc, q, theta), semi-axes a = b e^q and b: 1 - prod_k (1 - c_k)."""
    keep = np.ones(np.shape(x))
    for p in np.reshape(params, (-1, 4)):
        keep *= 1.0 - _coverage_of(p, b, x, y)
    return 1.0 - keep


def _moment_params(w, x, y, b):
    """(xc, yc, q, theta) of the moment ellipse of weights w at (x, y)."""
    m = w.sum()
    xc, yc = (w * x).sum() / m, (w * y).sum() / m
    dx, dy = x - xc, y - yc
    c = np.array([[(w * dx * dx).sum(), (w * dx * dy).sum()],
                  [(w * dx * dy).sum(), (w * dy * dy).sum()]]) / m
    vals, vecs = np.linalg.eigh(c)
    a = max(2.0 * np.sqrt(max(vals[1], 0.0)), b)
    return np.array([xc, yc, np.log(a / b), np.arctan2(vecs[1, 1], vecs[0, 1])])


def _initial(own, d_px: float, x, y, obs, near):
    """First guesses from a watershed of the blob ``own`` (see the module notes)."""
    import scipy.ndimage as ndi
    from skimage import measure, segmentation

    b = 0.5 * d_px
    pad = np.pad(own, 1)
    dist = ndi.distance_transform_edt(pad)
    # Markers: the cores of the blob deeper than 0.35 d_f. A trace's core is one strip
    # along its axis however long the trace (the regional maxima of its distance map
    # are not: along a slanted ridge they break into dozens of equal pixels); the neck
    # between two touching traces is shallower, so each keeps its own core.
    # A slanted thin core breaks into pixel fragments: close one-pixel gaps, drop specks.
    core = ndi.binary_dilation(dist > _CORE_DEPTH * d_px, structure=np.ones((3, 3), bool))
    peaks = measure.label(core & pad)
    size = np.bincount(peaks.ravel())
    peaks = measure.label((size >= _MIN_CORE_PX)[peaks] & (peaks > 0))
    ws = segmentation.watershed(-dist, peaks, mask=pad)[1:-1, 1:-1] if peaks.max() > 1 else own.astype(int)
    out = []
    for k in range(1, ws.max() + 1):
        sel = (ws == k)[near]
        if sel.sum() >= 3:
            out.append((obs[sel].sum(), _moment_params(obs[sel], x[sel], y[sel], b)))
    out.sort(key=lambda t: -t[0])  # the largest pieces first, if there are too many
    return [p for _, p in out[:K_MAX]]


#: Finite-difference steps of (xc, yc, q, theta) for the Jacobian.
_STEPS = np.array([1e-3, 1e-3, 1e-4, 1e-4])


def _fit(params, b, x, y, obs, q_max):
    """Joint least-squares fit of the ellipses; returns (params (K, 4), cost).

    The Jacobian is built ellipse by ellipse: d model / d p_k = prod_{j != k} (1 - c_j)
    d c_k / d p_k, so it costs 5K single-ellipse renders instead of 4K^2.
    """
    from scipy.optimize import least_squares

    p0 = np.reshape(params, (-1, 4)).copy()
    k = len(p0)
    lo = np.tile([x.min() - 1, y.min() - 1, 0.0, -np.inf], k)
    hi = np.tile([x.max() + 1, y.max() + 1, q_max, np.inf], k)
    p0 = np.clip(p0.ravel(), lo + 1e-9, hi - 1e-9)

    def parts(p):
        return [_coverage_of(pk, b, x, y) for pk in p.reshape(-1, 4)]

    def resid(p):
        keep = np.ones_like(x)
        for c in parts(p):
            keep *= 1.0 - c
        return 1.0 - keep - obs

    def jac(p):
        pk = p.reshape(-1, 4)
        cs = parts(p)
        jm = np.empty((len(x), p.size))
        for i in range(len(pk)):
            others = np.ones_like(x)
            for j, c in enumerate(cs):
                if j != i:
                    others *= 1.0 - c
            for m in range(4):
                q = pk[i].copy()
                step = _STEPS[m] if q[m] + _STEPS[m] <= hi[4 * i + m] else -_STEPS[m]
                q[m] += step
                jm[:, 4 * i + m] = others * (_coverage_of(q, b, x, y) - cs[i]) / step
        return jm

    r = least_squares(resid, p0, jac=jac, bounds=(lo, hi), x_scale=np.tile([1.0, 1.0, 0.1, 0.1], k),
                      max_nfev=50 * (k + 1))
    return r.x.reshape(-1, 4), float(np.sum(r.fun ** 2))


def _two_means(px, py, w, start):
    """Two clusters of the weighted points (px, py) from the centres ``start`` (2, 2)."""
    c = np.array(start, dtype=float)
    lab = np.zeros(len(px), dtype=int)
    for _ in range(20):
        d = (px[:, None] - c[None, :, 0]) ** 2 + (py[:, None] - c[None, :, 1]) ** 2
        lab = np.argmin(d, axis=1)
        if np.any(np.bincount(lab, minlength=2) == 0):
            return None
        new = np.array([[np.average(px[lab == k], weights=w[lab == k]),
                         np.average(py[lab == k], weights=w[lab == k])] for k in (0, 1)])
        if np.allclose(new, c):
            break
        c = new
    return lab


def _proposals(params, b, x, y, obs, shape):
    """Candidate sets of one more ellipse: one where the data most exceed the model, and
    each ellipse split in two (2-means of its pixels, started along either axis; this
    takes apart two traces side by side that one compromise ellipse covers)."""
    from skimage import measure

    rows, cols = (-y).astype(int), x.astype(int)
    excess = np.zeros(shape)
    excess[rows, cols] = obs - render_ellipses(params, b, x, y)
    blobs = measure.label(excess > 0.5)
    out = []
    if blobs.max() > 0:
        areas = np.bincount(blobs.ravel())[1:]
        k = int(np.argmax(areas)) + 1
        if areas[k - 1] >= np.pi * b * b / 3.0:
            sel = blobs[rows, cols] == k
            out.append(np.vstack([params, _moment_params(obs[sel], x[sel], y[sel], b)]))
    full = obs > 0.5
    owner = np.argmax([_coverage_of(p, b, x, y) for p in params], axis=0)
    for i, (xc, yc, q, th) in enumerate(params):
        sel = full & (owner == i)
        if sel.sum() < 8:
            continue
        a = b * np.exp(q)
        for h, ang in ((0.5 * a, th), (b, th + np.pi / 2)):
            dx, dy = h * np.cos(ang), h * np.sin(ang)
            lab = _two_means(x[sel], y[sel], obs[sel], [[xc - dx, yc - dy], [xc + dx, yc + dy]])
            if lab is None:
                continue
            halves = [_moment_params(obs[sel][lab == k], x[sel][lab == k], y[sel][lab == k], b)
                      for k in (0, 1)]
            out.append(np.vstack([np.delete(params, i, axis=0), *halves]))
    return out


def _grow(params, cost, b, x, y, obs, q_max, shape):
    """Add ellipses while that lowers the cost by a third (see the module notes)."""
    while len(params) < K_MAX:
        best = None
        for trial in _proposals(params, b, x, y, obs, shape):
            t, c = _fit(trial, b, x, y, obs, q_max)
            if best is None or c < best[1]:
                best = (t, c)
        if best is None or best[1] > (2.0 / 3.0) * cost:
            break
        params, cost = best
    return params, cost


def _prune(params, cost, b, x, y, obs, q_max):
    """Drop ellipses, or merge pairs, that the data do not need (see the module notes)."""
    tol = 0.1 * np.pi * b * b
    changed = True
    while changed and len(params) > 1:
        changed = False
        best = None
        for i in range(len(params)):
            rest = np.delete(params, i, axis=0)
            c = float(np.sum((render_ellipses(rest, b, x, y) - obs) ** 2))
            if c < cost + tol and (best is None or c < best[1]):
                best = (rest, c)
        for i in range(len(params)):
            for j in range(i + 1, len(params)):
                both = render_ellipses(params[[i, j]], b, x, y)
                if both.sum() <= 0:
                    continue
                one = _moment_params(both, x, y, b)
                trial, c = _fit(np.vstack([np.delete(params, [i, j], axis=0), one]), b, x, y, obs, q_max)
                if c < cost + tol and (best is None or c < best[1]):
                    best = (trial, c)
        if best is not None:
            params, cost = _fit(best[0], b, x, y, obs, q_max)
            changed = True
    return params, cost


def fit_blob(obs, own, d_px: float, q_max: float):
    """Ellipses of the traces in one blob.

    Parameters
    ----------
    obs : (h, w) array
        Observed coverage in [0, 1] of the blob's window (other blobs zeroed).
    own : (h, w) bool array
        The blob's thresholded pixels in that window.
    d_px : float
        Fibre diameter in px (the minor axis of every trace).
    q_max : float
        Largest ln(major/minor), e.g. ln(sqrt(1 + (L/d_f)^2)) or that of the window.

    Returns
    -------
    list of (row, col, major_px, minor_px, angle_deg)
        In window coordinates; angle from the columns' axis towards up, in [0, 180).
    """
    import scipy.ndimage as ndi

    b = 0.5 * d_px
    # Fit on the pixels near the blob only (a slanted long trace has a window of 1e5
    # px but a blob of a few thousand); the margin of half a diameter penalises an
    # ellipse that grows out of the blob.
    near = ndi.binary_dilation(own, iterations=max(3, int(np.ceil(b))))
    rows, cols = np.nonzero(near)
    x, y = cols.astype(float), -rows.astype(float)
    o = obs[rows, cols].astype(float)
    init = _initial(own, d_px, x, y, o, near)
    if not init:
        return []
    params, cost = _fit(np.array(init), b, x, y, o, q_max)
    params, cost = _grow(params, cost, b, x, y, o, q_max, obs.shape)
    params, cost = _prune(params, cost, b, x, y, o, q_max)
    out = []
    for xc, yc, q, th in params:
        out.append((-yc, xc, 2.0 * b * np.exp(q), 2.0 * b, np.degrees(th) % 180.0))
    return out


def _box_edge_coverage(s, nx, ny):
    """Coverage of a unit pixel by the half-plane {signed distance < 0} whose outline
    passes at signed distance ``s`` (px) from the pixel centre with unit normal
    (nx, ny): the CDF at -s of U1 + U2, U1 ~ U(+-|nx|/2), U2 ~ U(+-|ny|/2) (the exact
    box filter of a straight edge; piecewise quadratic in s)."""
    p = np.maximum(np.abs(nx), np.abs(ny))
    q = np.minimum(np.abs(nx), np.abs(ny))
    t = np.clip(-s + 0.5 * (p + q), 0.0, p + q)  # from the lower end of the support [0, p + q]
    qs = np.maximum(q, 1e-9)
    low = t * t / (2 * p * qs)
    mid = (t - 0.5 * q) / p
    high = 1.0 - (p + q - t) ** 2 / (2 * p * qs)
    out = np.where(t <= q, low, np.where(t <= p, mid, high))
    return np.clip(np.where(q < 1e-9, np.clip(t / p, 0, 1), out), 0.0, 1.0)


def _shape_coverage(params, x, y):
    """Coverage of the pixels at (x, y) by the ellipse (xc, yc, m11, m12, m22): the points
    with d^T M d <= 1, M = [[m11, m12], [m12, m22]]; the distance to the outline is
    (sqrt(F) - 1) / |grad sqrt(F)|, exact for a circle."""
    xc, yc, m11, m12, m22 = params
    dx, dy = x - xc, y - yc
    gx, gy = m11 * dx + m12 * dy, m12 * dx + m22 * dy
    f = np.maximum(dx * gx + dy * gy, 1e-12)
    r = np.sqrt(f)
    gn = np.hypot(gx, gy) / r  # |grad sqrt(F)|
    s = (r - 1.0) / np.maximum(gn, 1e-12)
    return _box_edge_coverage(s, gx / np.maximum(np.hypot(gx, gy), 1e-12),
                              gy / np.maximum(np.hypot(gx, gy), 1e-12))


def refine_ellipse(obs, x, y, xc, yc, major, minor, angle_deg):
    """Least-squares ellipse through the coverage ``obs`` at pixel centres (x, y), with
    the exact box-filter profile of a straight edge at every outline pixel.

    For nearly round traces: there theta_n = arccos(minor/major) is ill-conditioned
    (d theta_n = -d ratio / sin theta_n), and the moments of a sampled outline carry
    errors of a few 1e-3 in the ratio that depend on where the outline falls between
    pixel centres (Sheppard's correction is exact only on average). The fit is in the
    shape matrix M (so that a circle is not a singular point of the angle).

    Returns (xc, yc, major, minor, angle_deg) (px, deg from x towards y).
    """
    from scipy.optimize import least_squares

    t = np.radians(angle_deg)
    rot = np.array([[np.cos(t), -np.sin(t)], [np.sin(t), np.cos(t)]])
    m = rot @ np.diag([4.0 / major ** 2, 4.0 / minor ** 2]) @ rot.T
    p0 = np.array([xc, yc, m[0, 0], m[0, 1], m[1, 1]])
    r = least_squares(lambda p: _shape_coverage(p, x, y) - obs, p0,
                      x_scale=np.array([0.1, 0.1, 1e-3 * p0[2], 1e-3 * p0[2], 1e-3 * p0[2]]),
                      diff_step=1e-6, max_nfev=100)
    xc, yc, m11, m12, m22 = r.x
    vals, vecs = np.linalg.eigh(np.array([[m11, m12], [m12, m22]]))
    if not (r.success and vals[0] > 0):
        return None
    major, minor = 2.0 / np.sqrt(vals[0]), 2.0 / np.sqrt(vals[1])
    return xc, yc, major, minor, np.degrees(np.arctan2(vecs[1, 0], vecs[0, 0])) % 180.0
