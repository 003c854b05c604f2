"""Figures of the orientation analysis (PNG, off-screen matplotlib)."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from .orientation import OrientationPDF

__all__ = ["plot_pdf", "plot_theta_marginal", "plot_traces"]


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_pdf(pdf: OrientationPDF, path, title: str = "") -> Path:
    """psi(theta, phi) as a heat map, on the colour scale of the isotropic 1/(2 pi)."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(7, 4), dpi=100)
    iso = 1.0 / (2.0 * np.pi)
    m = ax.pcolormesh(np.degrees(pdf.phi_edges), np.degrees(pdf.theta_edges), pdf.psi,
                      cmap="viridis", vmin=0.0, vmax=max(float(pdf.psi.max()), 2 * iso))
    cb = fig.colorbar(m, ax=ax)
    cb.set_label("psi (1/sr)")
    cb.ax.axhline(iso, color="w", lw=1.5)
    ax.set_xlabel("phi (deg)")
    ax.set_ylabel("theta (deg)")
    ax.set_title(title or f"orientation PDF psi(theta, phi) ({int(pdf.counts.sum())} fibres; "
                          f"isotropic = 1/(2 pi), white line)", fontsize=9)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path)
    plt.close(fig)
    return path


def plot_theta_marginal(theta, path, n_bins: int = 9, title: str = "") -> Path:
    """Density of theta (1/deg) against the isotropic reference sin(theta) (pi/180)."""
    plt = _pyplot()
    theta = np.asarray(theta, dtype=float)
    edges = np.linspace(0.0, 90.0, n_bins + 1)
    dens, _ = np.histogram(np.degrees(theta), bins=edges, density=True)
    fig, ax = plt.subplots(figsize=(6, 4), dpi=100)
    ax.stairs(dens, edges, fill=True, alpha=0.5, label=f"fibres ({len(theta)})")
    t = np.linspace(0, 90, 181)
    ax.plot(t, np.sin(np.radians(t)) * np.pi / 180.0, "k--", label="isotropic: sin(theta)")
    ax.set_xlabel("theta (deg)")
    ax.set_ylabel("probability density (1/deg)")
    ax.set_xlim(0, 90)
    ax.legend()
    ax.set_title(title or "theta marginal of psi", fontsize=9)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path)
    plt.close(fig)
    return path


def plot_traces(uv_m, major_m, minor_m, angle_deg, path, concrete_uv_m=None, title: str = "",
                axes_names=("u", "v")) -> Path:
    """The traces of a section as ellipses in its plane (mm), with the concrete behind."""
    plt = _pyplot()
    from matplotlib.patches import Ellipse

    fig, ax = plt.subplots(figsize=(6, 6), dpi=100)
    if concrete_uv_m is not None and len(concrete_uv_m):
        ax.plot(concrete_uv_m[:, 0] * 1e3, concrete_uv_m[:, 1] * 1e3, ".", color="0.8", ms=2,
                zorder=0, label="concrete particles within dx/2")
    for (u, v), a, b, g in zip(np.asarray(uv_m), major_m, minor_m, angle_deg):
        ax.add_patch(Ellipse((u * 1e3, v * 1e3), a * 1e3, b * 1e3, angle=g, color="k"))
    pts = [np.asarray(uv_m)] + ([np.asarray(concrete_uv_m)] if concrete_uv_m is not None else [])
    pts = np.concatenate([p for p in pts if len(p)]) if any(len(p) for p in pts) else np.zeros((1, 2))
    pad = 0.05 * max(np.ptp(pts[:, 0]), np.ptp(pts[:, 1]), 1e-3)
    ax.set_xlim((pts[:, 0].min() - pad) * 1e3, (pts[:, 0].max() + pad) * 1e3)
    ax.set_ylim((pts[:, 1].min() - pad) * 1e3, (pts[:, 1].max() + pad) * 1e3)
    ax.set_aspect("equal")
    ax.set_xlabel(f"{axes_names[0]} (mm)")
    ax.set_ylabel(f"{axes_names[1]} (mm)")
    ax.set_title(title or f"{len(major_m)} fibre traces", fontsize=9)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path)
    plt.close(fig)
    return path
