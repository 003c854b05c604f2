"""The orientation results of a run or of a section image, as one dict and as text.

:func:`run_orientation` is what ``parsph orientation DIR`` computes (and what a run's
``summary.json`` can hold under ``orientation``); :func:`image_orientation` is
``parsph section-image IMAGE``. The factor names are those of :mod:`parsph.section`.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from .orientation import (angles, axis_directions, isotropy_chi_square, orientation_pdf,
                          orientation_tensor, point3, principal, reference_frames, ring_stats,
                          unit)
from .run_reader import load_fibres
from .section import CONCRETE_KINDS, Section, concrete_section_area, section_factors

__all__ = ["FACTOR_DOCS", "format_image_report", "format_run_report", "image_orientation",
           "parse_reference", "run_orientation"]

#: What each factor averages, for the printed report.
FACTOR_DOCS = {
    "eta_volume": "<|p.n|> over all {fibres} fibres (the volume orientation factor)",
    "eta_section_count": "N_f A_f / (V_f A) from the {crossing} traces (Soroushian & Lee)",
    "eta_crossing_mean": "mean |cos theta_n| over the {crossing} crossing fibres (biased: 2/3 isotropic)",
    "eta_crossing_weighted": "N / sum(1/|cos theta_n|) over the {crossing} crossing fibres, "
                             "1/|cos| capped at {cap:.3g} (estimates eta_volume)",
}

_AXES = {"x": (1.0, 0.0, 0.0), "y": (0.0, 1.0, 0.0), "z": (0.0, 0.0, 1.0)}


def parse_reference(text: str | None):
    """``radial``, ``x``, ``y``, ``z`` or ``ax,ay,az`` -> "radial" or a unit 3-vector;
    None -> None. ValueError with a message for anything else."""
    if text is None:
        return None
    t = text.strip().lower()
    if t == "radial":
        return "radial"
    if t in _AXES:
        return np.array(_AXES[t])
    try:
        return unit([float(v) for v in t.split(",")], "reference")
    except ValueError:
        raise ValueError(f"--reference {text!r}: expected radial, x, y, z or three numbers "
                         f"ax,ay,az (not all zero)") from None


def _clean(a):
    """Numbers and arrays as JSON-ready floats and lists, NaN as None."""
    a = np.asarray(a, dtype=float)
    if a.ndim == 0:
        return float(a) if np.isfinite(a) else None
    return [_clean(x) for x in a]


def run_orientation(run_dir, normal, point, reference=None, centre=None, rings_m=None,
                    figures: bool = True, n_theta: int = 9, n_phi: int = 18) -> dict:
    """Every orientation result of a run for one section, as a JSON-ready dict.

    Parameters
    ----------
    run_dir : path
        A run directory (or its ``final_state.h5``).
    normal, point : 3-vectors
        The section's normal and a point of it (m).
    reference : "radial", 3-vector or None
        Reference direction of the angles; None is the section normal.
    centre : 3-vector, optional
        Centre of the radial reference and of the rings (m); default the horizontal
        centroid of the concrete particles.
    rings_m : sequence of float, optional
        Ring edges (m) about the centre for :func:`parsph.orientation.ring_stats`.
    figures : bool
        Write ``orientation_pdf.png``, ``orientation_theta.png`` and
        ``section_traces.png`` into the run directory.

    Raises
    ------
    parsph.run_reader.RunReadError, ValueError, OSError
    """
    fs = load_fibres(run_dir)
    section = Section(normal, point)
    if fs.spacing_m is not None:
        area, n_area = concrete_section_area(fs.x_m, fs.kind, section, fs.spacing_m)
    else:
        area, n_area = None, 0
    vf = fs.volume_fraction if np.isfinite(fs.volume_fraction) else None
    factors, traces = section_factors(fs.ends_a_m, fs.ends_b_m, section, fs.length_m,
                                      fs.diameter_m, vf, area if area else None)
    p = axis_directions(fs.ends_a_m, fs.ends_b_m)
    mid = fs.midpoints_m
    ref = section.normal if reference is None else reference
    concrete = np.isin(fs.kind, CONCRETE_KINDS)
    if centre is None and (isinstance(ref, str) or rings_m is not None):
        c = fs.x_m[concrete].mean(axis=0) if concrete.any() else mid.mean(axis=0)
        centre = np.array([c[0], c[1], 0.0])  # the horizontal centroid, on z = 0
    e, u, w = reference_frames(mid, ref, centre)
    theta, phi = angles(p, e, u, w)
    pdf = orientation_pdf(theta, phi, n_theta, n_phi)
    a2 = orientation_tensor(p)
    vals, vec = principal(a2)
    try:
        # Bins of equal solid angle, as many as keep 5 expected fibres in each (<= 6 x 12).
        nb = max(1, min(6, int(np.sqrt(len(p) / 10))))
        chi2, dof, p_iso = isotropy_chi_square(theta, phi, nb, 2 * nb, equal_solid_angle=True)
    except ValueError:  # too few fibres for the test
        chi2, dof, p_iso = float("nan"), 0, float("nan")
    su, sv = section.axes
    out = {
        "run_dir": str(Path(run_dir)),
        "fibres": factors["fibres"],
        "fibre_length_m": fs.length_m,
        "fibre_diameter_m": fs.diameter_m,
        "volume_fraction": vf,
        "volume_fraction_source": fs.volume_fraction_source,
        "section": {"normal": factors["normal"], "point_m": factors["point_m"],
                    "u": su.tolist(), "v": sv.tolist(), "crossing_fibres": factors["crossing_fibres"],
                    "area_m2": area, "area_particles": n_area},
        "eta_volume": factors["eta_volume"],
        "eta_section_count": factors["eta_section_count"],
        "eta_crossing_mean": factors["eta_crossing_mean"],
        "eta_crossing_weighted": factors["eta_crossing_weighted"],
        "crossing_weight_cap": factors["crossing_weight_cap"],
        "reference": {"kind": "radial" if isinstance(ref, str) else "axis",
                      "axis": None if isinstance(ref, str) else unit(ref).tolist(),
                      "centre_m": None if centre is None else point3(centre).tolist()},
        "theta_mean_deg": _clean(np.degrees(theta.mean())),
        "theta_mean_isotropic_deg": float(np.degrees(1.0)),
        "isotropy_chi2": _clean(chi2), "isotropy_dof": dof, "isotropy_p_value": _clean(p_iso),
        "a2": _clean(a2), "a2_eigenvalues": _clean(vals), "a2_principal_direction": _clean(vec),
    }
    if isinstance(ref, str):  # a2 in each fibre's own (r, t, z) frame
        local = np.stack([np.einsum("ij,ij->i", p, b) for b in (e, u, w)], axis=1)
        a2l = orientation_tensor(local)
        lv, lvec = principal(a2l)
        out.update(a2_local_rtz=_clean(a2l), a2_local_eigenvalues=_clean(lv),
                   a2_local_principal_direction=_clean(lvec))
    if rings_m is not None:
        out["rings"] = [r.to_dict() for r in ring_stats(p, mid, centre, rings_m)]
    if figures:
        from .orientation_plots import plot_pdf, plot_theta_marginal, plot_traces

        d = fs.path.parent
        names = "radial" if isinstance(ref, str) else "(" + ", ".join(f"{x:.3g}" for x in unit(ref)) + ")"
        figs = [plot_pdf(pdf, d / "orientation_pdf.png",
                         f"psi(theta, phi) about {names}, {len(p)} fibres (isotropic 1/(2 pi): white line)"),
                plot_theta_marginal(theta, d / "orientation_theta.png",
                                    title=f"theta about {names}: {len(p)} fibres vs isotropic sin(theta)")]
        near = concrete & (np.abs(section.signed_distance_m(fs.x_m)) < 0.5 * (fs.spacing_m or 0))
        figs.append(plot_traces(traces.uv_m, traces.major_m, traces.minor_m, traces.in_plane_deg,
                                d / "section_traces.png", section.plane_coordinates_m(fs.x_m[near]),
                                f"{len(traces)} traces on the section (normal {factors['normal']})"))
        out["figures"] = [str(f) for f in figs]
    return out


def _num(x, fmt=".4f") -> str:
    return "n/a" if x is None else format(x, fmt)


def _vec(v, fmt=".3g") -> str:
    return "(" + ", ".join("n/a" if x is None else format(x, fmt) for x in v) + ")"


def format_run_report(r: dict) -> str:
    """The text that ``parsph orientation`` prints."""
    s = r["section"]
    vf = (f"V_f = {r['volume_fraction']:.4g} ({r['volume_fraction_source']})"
          if r["volume_fraction"] is not None else "V_f unknown")
    lines = [f"{r['run_dir']}: {r['fibres']} fibres, L = {r['fibre_length_m'] * 1e3:.4g} mm, "
             f"d_f = {r['fibre_diameter_m'] * 1e3:.4g} mm, {vf}",
             f"section: normal {_vec(s['normal'])} through {_vec(s['point_m'])} m "
             f"(in-plane axes u = {_vec(s['u'])}, v = {_vec(s['v'])})",
             f"  {s['crossing_fibres']} fibres cross it; concrete area "
             + (f"{s['area_m2']:.4g} m^2 ({s['area_particles']} particles within dx/2 x dx^2)"
                if s["area_m2"] is not None else "unknown (no spacing_m in the file)")]
    kw = dict(fibres=r["fibres"], crossing=s["crossing_fibres"], cap=r["crossing_weight_cap"])
    for name, doc in FACTOR_DOCS.items():
        lines.append(f"  {name:<22}= {_num(r[name]):>7}   {doc.format(**kw)}")
    ref = r["reference"]
    about = (f"the radial direction from the vertical through {_vec(ref['centre_m'])} m"
             if ref["kind"] == "radial" else f"the axis {_vec(ref['axis'])}")
    lines += [f"angles about {about}:",
              f"  theta mean {_num(r['theta_mean_deg'], '.1f')} deg (isotropic "
              f"{r['theta_mean_isotropic_deg']:.1f}); isotropy chi-square p = "
              f"{_num(r['isotropy_p_value'], '.3g')}",
              f"  a2 = <p p> eigenvalues {_vec(r['a2_eigenvalues'], '.3f')}, principal direction "
              f"{_vec(r['a2_principal_direction'], '.3f')} (x, y, z)"]
    if "a2_local_eigenvalues" in r:
        lines.append(f"  a2 in (radial, tangential, vertical): diagonal "
                     f"{_vec(np.diag(np.array(r['a2_local_rtz'], dtype=float)).tolist(), '.3f')}, "
                     f"eigenvalues {_vec(r['a2_local_eigenvalues'], '.3f')}")
    for ring in r.get("rings", []):
        diag = np.diag(np.array(ring["a2_local_rtz"], dtype=float)) if ring["count"] else [np.nan] * 3
        lines.append(f"  ring {ring['r_inner_m']:.4g}-{ring['r_outer_m']:.4g} m: {ring['count']} fibres, "
                     f"eta_radial {_num(ring['eta_radial'], '.3f')}, a2 (r, t, z) diagonal "
                     f"{_vec([None if not np.isfinite(x) else x for x in diag], '.3f')}")
    if r.get("figures"):
        lines.append("figures: " + ", ".join(r["figures"]))
    return "\n".join(lines)


def image_orientation(path, pixel_size_m: float, diameter_m: float, volume_fraction=None,
                      whole_section: bool = False, overlay=None) -> dict:
    """``parsph section-image``: analyse an image file; write the overlay when asked."""
    from .section_image import analyse_section_image, load_image, save_overlay

    try:
        img = load_image(path)
    except (OSError, ValueError, SyntaxError) as e:
        raise OSError(f"cannot read image {str(path)!r}: {str(e).splitlines()[0] if str(e) else type(e).__name__}") from None
    res = analyse_section_image(img, pixel_size_m, diameter_m, volume_fraction,
                                whole_section=whole_section)
    out = {"image": str(path), **res.to_dict()}
    t = res.traces
    used = t.edge_weight > 0
    out["theta_n_mean_deg"] = _clean(t.theta_n_deg[used].mean()) if used.any() else None
    out["in_plane_angle_defined"] = int(np.isfinite(t.in_plane_deg[used]).sum())
    if overlay is not None:
        out["overlay"] = str(save_overlay(overlay, img, res))
    return out


def format_image_report(r: dict) -> str:
    """The text that ``parsph section-image`` prints."""
    h, w = r["image_shape_px"]
    px = r["pixel_size_m"]
    n = r["traces_used"]
    frame = ("the whole section (every trace counts)" if r["whole_section"] else
             "a window of a larger section (border traces left out, Miles-Lantuejoul correction)")
    lines = [f"{r['image']}: {w} x {h} px of {px * 1e3:.4g} mm = {r['section_area_m2'] * 1e6:.4g} mm^2, "
             f"{frame}",
             f"  {r['traces']} traces: {n} used, {r['traces_on_border']} on the border; "
             f"{r['merged_components']} merged blobs, {r['merged_components_split']} split into "
             f"{r['traces_from_splits']} traces",
             f"  minor axis median {_num(r['minor_axis_median_m'] and r['minor_axis_median_m'] * 1e3, '.4g')} mm "
             f"(fibre diameter {r['fibre_diameter_m'] * 1e3:.4g} mm)"]
    docs = {
        "eta_section_count": f"N_f A_f / (V_f A), N_f = {r['traces_edge_corrected']:.4g} traces on the "
                             f"image area (Soroushian & Lee)"
                             + ("" if r["eta_section_count"] is not None else "; needs --volume-fraction"),
        "eta_crossing_mean": f"mean minor/major over the {n} traces (biased: 2/3 isotropic)",
        "eta_crossing_weighted": f"N / sum(major/minor) over the {n} traces (estimates eta_n)",
    }
    for name, doc in docs.items():
        lines.append(f"  {name:<22}= {_num(r[name]):>7}   {doc}")
    lines.append(f"  traces per m^2 {r['traces_per_m2']:.4g}; theta_n mean "
                 f"{_num(r['theta_n_mean_deg'], '.1f')} deg; in-plane angle defined for "
                 f"{r['in_plane_angle_defined']} traces (minor/major <= 0.97)")
    if r.get("overlay"):
        lines.append(f"overlay: {r['overlay']}")
    return "\n".join(lines)
