r"""Images of a cut section: render the fibre traces of a simulated section, and analyse
an image (rendered, or a photo of a sawn specimen) back into traces and orientation
factors (DESIGN §3).

Image geometry. A greyscale image of H x W pixels of size s (m) covers the plane
rectangle [u0, u0 + W s] x [v0, v0 + H s] of the section's (u, v) axes, u along the
columns, v up the image: pixel (row i, column j) is centred at
u = u0 + (j + 1/2) s, v = v0 + (H - i - 1/2) s. An in-plane angle is measured from u
(the image's rightward axis) towards v (upward), in [0, 180) degrees.

Rendering (:func:`render_section`). Each trace is a filled ellipse (fibre level on the
matrix level) anti-aliased by area coverage: pixels within 1.5 px of the outline are
supersampled on an n x n grid (n = 16), so the grey level of a pixel is the fraction of
it covered (a box filter), quantised to uint8.

Analysis (:func:`analyse_section_image`):

1. threshold (Otsu), the traces being the minority phase (bright or dark);
2. coverage c = (g - g_matrix) / (g_fibre - g_matrix) clipped to [0, 1], with the two
   levels the medians of the background and of the eroded traces;
3. connected components (8-connectivity) of the thresholded traces. A component is
   *merged* (touching or overlapping traces) when its moment ellipse has a minor axis
   above 1.25 d_f, or holds less than 0.9 of its area, or its sub-pixel outline has a
   solidity below 0.95 (one ellipse is convex and fills its moment ellipse; two touching
   ones do neither). A merged component is taken apart by :mod:`parsph.trace_fit`
   (watershed first guesses, then a joint least-squares fit of ellipses of minor axis
   d_f to its coverage); it counts as *split* when that finds two traces or more;
4. every other component is one trace, grown by 2 px so that it holds its anti-aliased
   rim (``skimage.segmentation.expand_labels``), and fitted from its coverage-weighted
   moments: with the covariance C of the coverage (Sheppard's correction: the box
   filter of a pixel adds 1/12 px^2 to each variance, subtracted here), a uniform
   ellipse of full axes D_1 >= D_2 has C eigenvalues D^2 / 16, so major = 4 sqrt(lambda_1),
   minor = 4 sqrt(lambda_2), cos theta_n = minor / major, in-plane angle = the direction
   of the first eigenvector. A nearly round trace (minor/major > 0.9, theta_n < 26 deg)
   is refined by a least-squares fit of its coverage with the box-filter profile of the
   edge (:func:`parsph.trace_fit.refine_ellipse`): the moments of a sampled outline err
   by a few 1e-3 in minor/major depending on where the outline falls between pixel
   centres, which near theta_n = 0 means degrees;
5. the frame. A trace whose grown pixels reach the image border is *on the border*,
   and is always counted and reported. What happens to it depends on what the image is:

   - a window cut out of a larger section (the default): the trace is cut by the frame,
     its fit is of a part only, so it is left out of every statistic, and the others
     carry the Miles-Lantuejoul edge correction: a trace whose box is b_w x b_h lies
     wholly inside a W x H frame only when its centre falls in a (W - b_w)(H - b_h)
     window, so it stands for W H / ((W - b_w)(H - b_h)) traces. Without it, the long
     traces (small |cos theta_n|, heavily weighted) would be lost more often than the
     round ones;
   - the whole section (``whole_section=True``: the frame is the section's edge, a
     specimen face or a rendered section with nothing beyond it): traces cannot extend
     past the frame, so every trace counts once, with no correction.

Accuracy. theta_n = arccos(minor/major) has the sensitivity
d theta_n = -d(minor/major) / sin(theta_n), unbounded as theta_n -> 0: nearly round
traces have uncertain theta_n (the tests measure it). The in-plane angle of a round
trace is undefined (the covariance's two eigenvalues are equal): it is reported as NaN
when minor/major > ``round_ratio`` (default 0.97, theta_n < 14 deg).

References
----------
R. E. Miles, On the elimination of edge effects in planar sampling (1974);
C. Lantuejoul, Computation of the histograms of the number of edges and neighbours of
cells in a tessellation (1978).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .section import Traces, eta_crossing_mean, eta_crossing_weighted, eta_section_count
from .trace_fit import ellipse_level, fit_blob, refine_ellipse

__all__ = [
    "ImageTraces",
    "SectionImageResult",
    "analyse_section_image",
    "load_image",
    "render_section",
    "save_image",
    "save_overlay",
]

MATRIX_LEVEL = 80
FIBRE_LEVEL = 220
#: Rim grown around each thresholded component to collect its anti-aliased edge (px).
_RIM_PX = 2
#: Merged-component criteria (see the module notes).
_MERGED_MINOR_FACTOR = 1.25
_MERGED_FILL = 0.9
_MERGED_SOLIDITY = 0.95
#: Above this minor/major a trace's moment fit is refined (see the module notes).
_ROUND_REFINE = 0.9


# ---------------------------------------------------------------------------
# rendering
# ---------------------------------------------------------------------------


def render_section(traces: Traces, pixel_size_m: float, extent_m=None, supersample: int = 16,
                   matrix_level: int = MATRIX_LEVEL, fibre_level: int = FIBRE_LEVEL):
    """Render the traces of a section as filled ellipses on the matrix, anti-aliased.

    Parameters
    ----------
    traces : Traces
        From :func:`parsph.section.section_traces` (centres in the (u, v) plane axes).
    pixel_size_m : float
    extent_m : (u0, u1, v0, v1), optional
        The plane rectangle to render (m); default the traces' bounding box plus one
        fibre diameter. It is rounded up to whole pixels from (u0, v0).
    supersample : int
        Sub-samples per pixel side on the outline band.

    Returns
    -------
    image : (H, W) uint8 array
    origin_m : (u0, v0), the plane coordinates of the image's bottom-left corner
    """
    s = float(pixel_size_m)
    if not s > 0:
        raise ValueError("pixel size must be > 0")
    if extent_m is None:
        if len(traces) == 0:
            raise ValueError("no traces to render and no extent given")
        half = 0.5 * traces.major_m.max() + traces.diameter_m
        lo = traces.uv_m.min(axis=0) - half
        hi = traces.uv_m.max(axis=0) + half
        extent_m = (lo[0], hi[0], lo[1], hi[1])
    u0, u1, v0, v1 = map(float, extent_m)
    w = int(np.ceil((u1 - u0) / s))
    h = int(np.ceil((v1 - v0) / s))
    if w < 1 or h < 1:
        raise ValueError("empty extent")
    cover = np.zeros((h, w))
    sub = (np.arange(supersample) + 0.5) / supersample - 0.5
    for (uc, vc), major, minor, ang in zip(traces.uv_m, traces.major_m, traces.minor_m,
                                           traces.in_plane_deg):
        a, b = 0.5 * major / s, 0.5 * minor / s  # semi-axes in px
        # centre in pixel coordinates: column x = (u - u0)/s - 1/2 at the pixel centre,
        # row y = (v1' - v)/s - 1/2 with v1' = v0 + h s the top edge.
        xc = (uc - u0) / s - 0.5
        yc = (v0 + h * s - vc) / s - 0.5
        t = np.radians(ang)
        ca, sa = np.cos(t), np.sin(t)
        rx = np.hypot(a * ca, b * sa) + 2
        ry = np.hypot(a * sa, b * ca) + 2
        j0, j1 = max(int(np.floor(xc - rx)), 0), min(int(np.ceil(xc + rx)) + 1, w)
        i0, i1 = max(int(np.floor(yc - ry)), 0), min(int(np.ceil(yc + ry)) + 1, h)
        if j0 >= j1 or i0 >= i1:
            continue
        jj, ii = np.meshgrid(np.arange(j0, j1), np.arange(i0, i1))
        du, dv = jj - xc, -(ii - yc)  # v points up the image
        f, dist = ellipse_level(du, dv, a, b, ca, sa)
        c = (f <= 1.0).astype(float)
        band = np.abs(dist) < 1.5
        if band.any():
            su = du[band][:, None, None] + sub[None, None, :]
            sv = dv[band][:, None, None] - sub[None, :, None]
            fs, _ = ellipse_level(su, sv, a, b, ca, sa)
            c[band] = (fs <= 1.0).mean(axis=(1, 2))
        # Overlapping traces: the union (a pixel is at most fully steel).
        cover[i0:i1, j0:j1] = np.maximum(cover[i0:i1, j0:j1], c)
    img = np.rint(matrix_level + (fibre_level - matrix_level) * cover)
    return np.clip(img, 0, 255).astype(np.uint8), (u0, v0)


def save_image(path, image) -> Path:
    """Write a greyscale uint8 image as PNG."""
    import skimage.io

    path = Path(path)
    skimage.io.imsave(path, np.asarray(image, dtype=np.uint8), check_contrast=False)
    return path


def load_image(path) -> np.ndarray:
    """A greyscale float image (0..255) from a file; colour is converted to luminance.

    Raises OSError (or ValueError) when the file is missing or not an image.
    """
    import skimage.color
    import skimage.io

    img = skimage.io.imread(str(path))
    img = np.asarray(img)
    if img.ndim == 3:
        if img.shape[2] == 4:
            img = img[..., :3]
        scale = 255.0 if img.dtype == np.uint8 else (65535.0 if img.dtype == np.uint16 else 1.0)
        img = skimage.color.rgb2gray(img.astype(float) / scale) * 255.0
    elif img.ndim == 2:
        if img.dtype == np.uint16:
            img = img / 257.0
        elif img.dtype == bool:
            img = img * 255.0
    else:
        raise ValueError(f"not a 2D image (shape {img.shape})")
    return img.astype(float)


# ---------------------------------------------------------------------------
# analysis
# ---------------------------------------------------------------------------


@dataclass(frozen=True)
class ImageTraces:
    """The fitted traces of an image, one row each (lengths in m, angles in deg).

    ``uv_m`` are plane coordinates (u right, v up from the image's bottom-left corner
    plus the given origin). ``border`` marks the traces that reach the image border,
    ``split`` those separated from a merged component, ``edge_weight`` the weight of
    each trace in the factors (0 for a trace left out; see the module notes).
    """

    uv_m: np.ndarray
    centre_px: np.ndarray  # (row, column)
    major_m: np.ndarray
    minor_m: np.ndarray
    cos_theta_n: np.ndarray
    theta_n_deg: np.ndarray
    in_plane_deg: np.ndarray
    border: np.ndarray
    split: np.ndarray
    edge_weight: np.ndarray
    area_px: np.ndarray

    def __len__(self) -> int:
        return len(self.major_m)


@dataclass(frozen=True)
class SectionImageResult:
    """What :func:`analyse_section_image` found (see ``to_dict`` for the named factors)."""

    traces: ImageTraces
    pixel_size_m: float
    diameter_m: float
    shape: tuple[int, int]
    threshold: float
    levels: tuple[float, float]  # (matrix, fibre) grey levels
    merged_components: int
    split_components: int
    traces_from_splits: int
    whole_section: bool = False
    volume_fraction: float | None = None
    factors: dict = field(default_factory=dict)

    @property
    def area_m2(self) -> float:
        return self.shape[0] * self.shape[1] * self.pixel_size_m ** 2

    def to_dict(self) -> dict:
        t = self.traces
        inner = t.edge_weight > 0
        return {
            "image_shape_px": list(self.shape),
            "pixel_size_m": self.pixel_size_m,
            "fibre_diameter_m": self.diameter_m,
            "section_area_m2": self.area_m2,
            "traces": int(len(t)),
            "whole_section": self.whole_section,
            "traces_used": int(inner.sum()),
            "traces_on_border": int(t.border.sum()),
            "merged_components": self.merged_components,
            "merged_components_split": self.split_components,
            "traces_from_splits": self.traces_from_splits,
            "minor_axis_median_m": float(np.median(t.minor_m[inner])) if inner.any() else None,
            "threshold": self.threshold,
            "matrix_level": self.levels[0],
            "fibre_level": self.levels[1],
            **self.factors,
        }


def _moments(cov_w, rows, cols):
    """Coverage-weighted centroid (row, col) and covariance in (x right, y up) px^2."""
    m = cov_w.sum()
    r = (cov_w * rows).sum() / m
    c = (cov_w * cols).sum() / m
    dx, dy = cols - c, -(rows - r)
    sxx = (cov_w * dx * dx).sum() / m - 1.0 / 12.0  # Sheppard: the pixel's box filter
    syy = (cov_w * dy * dy).sum() / m - 1.0 / 12.0
    sxy = (cov_w * dx * dy).sum() / m
    return m, r, c, np.array([[sxx, sxy], [sxy, syy]])


def _fit(cov_w, rows, cols):
    """(area, row, col, major_px, minor_px, angle_deg, fill) of one trace's coverage."""
    m, r, c, cmat = _moments(cov_w, rows, cols)
    vals, vecs = np.linalg.eigh(cmat)
    l2, l1 = np.maximum(vals, 1e-12)
    major, minor = 4.0 * np.sqrt(l1), 4.0 * np.sqrt(l2)
    vx, vy = vecs[:, 1]
    ang = np.degrees(np.arctan2(vy, vx)) % 180.0
    fill = m / (np.pi * major * minor / 4.0)
    return m, r, c, major, minor, ang, fill


def _rim_box(shape, bbox, rim: int):
    """The bounding box ``bbox`` widened by ``rim`` pixels, clipped to the image."""
    r0, c0, r1, c1 = bbox
    return max(r0 - rim, 0), max(c0 - rim, 0), min(r1 + rim, shape[0]), min(c1 + rim, shape[1])


def _rim_coverage(coverage, labels, reg):
    """The coverage around one component, its rim included and other components zeroed,
    and the (row, col) offset of that window."""
    import scipy.ndimage as ndi

    r0, c0, r1, c1 = _rim_box(coverage.shape, reg.bbox, _RIM_PX)
    lab = labels[r0:r1, c0:c1]
    near = ndi.binary_dilation(lab == reg.label, iterations=_RIM_PX) & ((lab == 0) | (lab == reg.label))
    return coverage[r0:r1, c0:c1] * near, (r0, c0)


def _outline(cov):
    """The longest sub-pixel outline (coverage 1/2) of a window, as (row, col) points."""
    from skimage import measure

    contours = measure.find_contours(np.pad(cov, 1), 0.5)
    return max(contours, key=len) - 1.0 if contours else np.zeros((0, 2))


def _solidity(cov) -> float:
    """Area inside the sub-pixel outline (coverage 1/2) over the area of its convex hull.

    The binary ``regionprops`` solidity of a pixelised ellipse falls to 0.87 at 5 px
    across; the sub-pixel outline keeps one ellipse above 0.96 at any size, while two
    touching ellipses stay below 0.9 (two touching circles: 2 pi / (pi + 4) = 0.88).
    """
    from scipy.spatial import ConvexHull, QhullError

    pts = _outline(cov)
    if len(pts) < 4:
        return 1.0
    x, y = pts[:, 1], pts[:, 0]
    area = 0.5 * abs(np.dot(x, np.roll(y, 1)) - np.dot(y, np.roll(x, 1)))
    try:
        hull = ConvexHull(pts).volume  # the area, in 2D
    except QhullError:  # degenerate (collinear) outline: a line is convex
        return 1.0
    return float(area / hull) if hull > 0 else 1.0


def _coverage(image):
    """Otsu threshold, trace mask (the minority phase) and coverage in [0, 1].

    Returns (mask, coverage, threshold, matrix level, fibre level) with the levels the
    medians of the background away from the traces and of their eroded cores.
    """
    import scipy.ndimage as ndi
    from skimage import filters, morphology

    g = np.asarray(image, dtype=float)
    t = float(filters.threshold_otsu(g))
    mask = g > t
    sign = 1.0
    if mask.mean() > 0.5:  # traces darker than the matrix: work on the negative
        sign, mask = -1.0, ~mask
    gs = sign * g
    grown = ndi.binary_dilation(mask, morphology.disk(_RIM_PX))
    matrix = float(np.median(gs[~grown])) if (~grown).any() else float(gs.min())
    core = ndi.binary_erosion(mask, morphology.disk(1))
    fibre = float(np.median(gs[core])) if core.any() else float(gs.max())
    coverage = np.clip((gs - matrix) / (fibre - matrix), 0.0, 1.0)
    return mask, coverage, t, sign * matrix, sign * fibre


def _segment(mask, coverage, d_px: float):
    """Trace labels and the fitted traces of merged blobs (see the module notes).

    Returns (labels, fitted, merged count, split count, pieces count): ``labels`` holds
    one label per single trace, and the merged blobs that were split under labels
    listed in ``fitted`` with their ellipses (row, col, major_px, minor_px, angle_deg)
    in image pixel coordinates.
    """
    from skimage import measure

    labels = measure.label(mask, connectivity=2)
    final = np.zeros_like(labels)
    fitted = {}
    n_merged = n_split = n_pieces = 0
    for k, reg in enumerate(measure.regionprops(labels), start=1):
        sl, own = reg.slice, reg.image
        final[sl][own] = k
        rows, cols = np.nonzero(own)
        _, _, _, _, minor, _, fill = _fit(coverage[sl][own], rows.astype(float), cols.astype(float))
        rim_cov, (r0, c0) = _rim_coverage(coverage, labels, reg)
        if not (reg.area > 4 and (minor > _MERGED_MINOR_FACTOR * d_px or fill < _MERGED_FILL
                                  or _solidity(rim_cov) < _MERGED_SOLIDITY)):
            continue
        n_merged += 1
        own_w = np.zeros(rim_cov.shape, dtype=bool)
        own_w[sl[0].start - r0:sl[0].stop - r0, sl[1].start - c0:sl[1].stop - c0] = own
        q_max = float(np.log(max(rim_cov.shape) / (0.5 * d_px) + 1.0))
        ellipses = fit_blob(rim_cov, own_w, d_px, q_max)
        if len(ellipses) > 1:
            n_split += 1
            n_pieces += len(ellipses)
            fitted[k] = [(r + r0, c + c0, major, minor, ang) for r, c, major, minor, ang in ellipses]
    return final, fitted, int(n_merged), n_split, n_pieces


def analyse_section_image(image, pixel_size_m: float, diameter_m: float,
                          volume_fraction: float | None = None, origin_m=(0.0, 0.0),
                          whole_section: bool = False,
                          round_ratio: float = 0.97) -> SectionImageResult:
    """Segment and fit the fibre traces of a section image; the orientation factors.

    Parameters
    ----------
    image : (H, W) array
        Greyscale (any range); the traces are the minority phase, bright or dark.
    pixel_size_m, diameter_m : float
        Pixel size and fibre diameter d_f (m).
    volume_fraction : float, optional
        Fibre volume fraction V_f, for ``eta_section_count`` (None without it).
    origin_m : (u0, v0)
        Plane coordinates of the bottom-left corner of the image.
    whole_section : bool
        True when the image is the whole section (its frame is the section's edge):
        every trace counts, with no edge correction. False (default) for a window cut
        out of a larger section: traces on the border are left out and the others
        carry the Miles-Lantuejoul correction (see the module notes).
    round_ratio : float
        Above this minor/major the in-plane angle is NaN (undefined for a round trace).

    Returns
    -------
    SectionImageResult
        Its ``factors`` hold ``eta_crossing_mean``, ``eta_crossing_weighted``,
        ``eta_section_count`` (None without V_f), ``traces_edge_corrected`` and
        ``traces_per_m2``; ``to_dict()`` adds the counts.
    """
    from skimage import measure, segmentation

    s = float(pixel_size_m)
    if not s > 0 or not diameter_m > 0:
        raise ValueError("pixel size and fibre diameter must be > 0")
    g = np.asarray(image, dtype=float)
    if g.ndim != 2 or min(g.shape) < 3:
        raise ValueError(f"need a 2D greyscale image, got shape {g.shape}")
    if np.ptp(g) == 0:
        raise ValueError("the image is uniform: no traces to find")
    mask, coverage, threshold, matrix, fibre = _coverage(g)
    d_px = diameter_m / s
    final, fitted, n_merged, n_split, n_pieces = _segment(mask, coverage, d_px)
    # Every trace's label grows into its rim, so that each anti-aliased edge pixel
    # counts for the nearest trace.
    grown = segmentation.expand_labels(final, distance=_RIM_PX)

    h, w = g.shape

    def edge_weight(r0, c0, r1, c1):
        """Border flag and weight of a trace with this (grown) box: 1 in a whole section,
        else 0 on the border and the Miles-Lantuejoul weight inside."""
        border = r0 <= 0 or c0 <= 0 or r1 >= h or c1 >= w
        if whole_section:
            return border, 1.0
        bw, bh = c1 - c0, r1 - r0
        return border, (0.0 if border or bw >= w or bh >= h else (w * h) / ((w - bw) * (h - bh)))

    rows_out = []
    for reg in measure.regionprops(grown):
        if reg.label in fitted:
            for r, c, major, minor, ang in fitted[reg.label]:
                t = np.radians(ang)
                rx = np.hypot(0.5 * major * np.cos(t), 0.5 * minor * np.sin(t)) + 0.5 + _RIM_PX
                ry = np.hypot(0.5 * major * np.sin(t), 0.5 * minor * np.cos(t)) + 0.5 + _RIM_PX
                border, ew = edge_weight(int(np.floor(r - ry + 0.5)), int(np.floor(c - rx + 0.5)),
                                         int(np.ceil(r + ry + 0.5)), int(np.ceil(c + rx + 0.5)))
                rows_out.append((r, c, major, minor, ang, border, True, ew, np.pi * major * minor / 4))
            continue
        rr, cc = np.nonzero(reg.image)
        rr, cc = rr + reg.slice[0].start, cc + reg.slice[1].start
        cw = coverage[rr, cc]
        if cw.sum() <= 0:
            continue
        area, r, c, major, minor, ang, _ = _fit(cw, rr.astype(float), cc.astype(float))
        border, ew = edge_weight(*reg.bbox)
        if minor > _ROUND_REFINE * major and not border:
            # nearly round: the moments' ratio errors (~3e-3 at 11 px) would make theta_n
            # err by degrees; a fit of the edge profile brings them to ~1e-3
            fit = refine_ellipse(cw, cc.astype(float), -rr.astype(float), c, -r, major, minor, ang)
            if fit is not None and 0.5 * minor < fit[3] <= fit[2] < 2 * major:
                c, r, major, minor, ang = fit[0], -fit[1], fit[2], fit[3], fit[4]
        rows_out.append((r, c, major, minor, ang, border, False, ew, area))
    arr = np.array(rows_out, dtype=float).reshape(-1, 9)
    r, c, major, minor, ang = (arr[:, k] for k in range(5))
    border, split, edge_w = arr[:, 5].astype(bool), arr[:, 6].astype(bool), arr[:, 7]
    ratio = np.clip(minor / np.maximum(major, 1e-12), 0.0, 1.0)
    u0, v0 = map(float, origin_m)
    traces = ImageTraces(np.column_stack([u0 + (c + 0.5) * s, v0 + (h - r - 0.5) * s]),
                         np.column_stack([r, c]), major * s, minor * s, ratio,
                         np.degrees(np.arccos(ratio)), np.where(ratio > round_ratio, np.nan, ang),
                         border, split, edge_w, arr[:, 8])
    return SectionImageResult(traces, s, float(diameter_m), (h, w), threshold, (matrix, fibre),
                              n_merged, n_split, n_pieces, bool(whole_section), volume_fraction,
                              _image_factors(traces, (h, w), s, diameter_m, volume_fraction))


def _image_factors(traces: ImageTraces, shape, s: float, diameter_m: float,
                   volume_fraction: float | None) -> dict:
    """The factors of the traces used (edge weight > 0), weighted by their edge weights."""
    use = traces.edge_weight > 0
    sw = traces.edge_weight[use]
    c = traces.cos_theta_n[use]
    n_eff = float(sw.sum())
    area_m2 = shape[0] * shape[1] * s * s
    count = (eta_section_count(n_eff, diameter_m, volume_fraction, area_m2)
             if volume_fraction is not None else np.nan)
    return {
        "eta_crossing_mean": _none(eta_crossing_mean(c, sw) if use.any() else np.nan),
        "eta_crossing_weighted": _none(eta_crossing_weighted(1.0 / np.maximum(c, 1e-12), sw)
                                       if use.any() else np.nan),
        "eta_section_count": _none(count),
        "traces_edge_corrected": n_eff,
        "traces_per_m2": n_eff / area_m2,
    }


def _none(x):
    return float(x) if np.isfinite(x) else None


def save_overlay(path, image, result: SectionImageResult) -> Path:
    """PNG of the image with the fitted ellipses drawn on it: green a trace used, magenta
    one split from a merged component, orange one left out (cut by the border)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Ellipse

    g = np.asarray(image, dtype=float)
    h, w = g.shape
    dpi = 100
    scale = min(1.0, 2000.0 / max(h, w))  # keep the overlay a reasonable size
    fig = plt.figure(figsize=(max(w * scale / dpi, 2), max(h * scale / dpi, 2)), dpi=dpi)
    ax = fig.add_axes([0, 0, 1, 1])
    lo, hi = (0, 255) if g.min() >= 0 and g.max() <= 255 else (g.min(), g.max())
    ax.imshow(g, cmap="gray", vmin=lo, vmax=hi, interpolation="nearest")
    t = result.traces
    s = result.pixel_size_m
    for k in range(len(t)):
        colour = "orange" if t.edge_weight[k] == 0 else ("magenta" if t.split[k] else "lime")
        ang = 0.0 if np.isnan(t.in_plane_deg[k]) else t.in_plane_deg[k]
        # imshow's y axis points down: an angle from u towards v (up) is -angle on screen.
        ax.add_patch(Ellipse((t.centre_px[k, 1], t.centre_px[k, 0]), t.major_m[k] / s,
                             t.minor_m[k] / s, angle=-ang, fill=False, edgecolor=colour,
                             linewidth=0.8))
    ax.set_xlim(-0.5, w - 0.5)
    ax.set_ylim(h - 0.5, -0.5)
    ax.axis("off")
    path = Path(path)
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    return path
