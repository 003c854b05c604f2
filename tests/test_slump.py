"""The slump's metrics on one rank, on its own particles (no steps), and what a short run imports."""
import numpy as np
import pytest
from mpi4py import MPI

from decomposition import Distributor, ParticleSet
from parsph.cases import slump
from parsph.config import load_config
from parsph.kinds import WALL


def _cone(dx):
    cfg = load_config("slump-bingham", [], spacing=dx)
    box, fields = slump.setup(cfg)
    return cfg, Distributor(box, comm=MPI.COMM_SELF), ParticleSet(fields)


@pytest.mark.parametrize("dx", [0.02, 0.012])
def test_profile_volume_of_the_filled_cone_is_its_particles_volume(dx):
    """On the lattice of the filled cone every plate cell under the mix holds a full
    column from z = 0 up to its top particle + dx/2: the profile volume is the
    particles' volume exactly; crowded to 80% of its height, 80% of it."""
    cfg, dist, ps = _cone(dx)
    mix = ps["kind"] != WALL
    volume = ps["vol"][mix].sum()
    assert slump.profile_volume(ps, dist, cfg) == pytest.approx(volume, rel=1e-12)
    # crowded together: every column's particles 0.8 dx apart, the lowest at 0.3 dx (so
    # that its top, half a spacing above the highest, is at 80% of the lattice's)
    x = ps["x"].copy()
    x[mix, 2] = 0.8 * x[mix, 2] - 0.1 * dx
    ps["x"] = x
    assert slump.profile_volume(ps, dist, cfg) == pytest.approx(0.8 * volume, rel=1e-12)


def test_profile_volume_counts_a_cell_once_whatever_it_holds():
    """Two particles in one plate cell, at z = 1 and 3 spacings, and one alone at 2:
    (3.5 + 2.5) dx^3."""
    cfg, dist, ps = _cone(0.02)
    dx = cfg.spacing_m
    wall = ps.take(np.flatnonzero(ps["kind"] == WALL))
    mix = ps.take(np.flatnonzero(ps["kind"] != WALL)[:3])
    mix["x"] = np.array([[0.5, 0.5, 1.0], [0.5, 0.5, 3.0], [1.5, 0.5, 2.0]]) * dx
    both = ParticleSet.concatenate([wall, mix])
    assert slump.profile_volume(both, dist, cfg) == pytest.approx(6.0 * dx ** 3, rel=1e-12)


def test_progress_text_gives_the_spread_and_its_growth_over_the_rest_window():
    """A spread growing by 4 mm/s: 'spread 612 mm (+4.0 mm/s)' over the last 2 s (the
    rest test's window), whatever came before it; the L-box's line gives the front, H1
    and H2 in mm."""
    from parsph.cases import lbox
    cfg = load_config("slump-mix1", [], spacing=0.02)
    t = np.arange(0.0, 5.001, 0.01)
    d = np.where(t < 2.0, 0.2 + 0.2 * t, 0.6 + 0.004 * (t - 2.0))
    history = [(ti, (di, di, di)) for ti, di in zip(t, d)]
    assert slump.progress_text(history, cfg) == "spread 612 mm (+4.0 mm/s)"
    assert slump.progress_text(history[:1], cfg) == "spread 200 mm"
    assert slump.progress_text([], cfg) == ""
    cfg = load_config("lbox-mix1", [], spacing=0.02)
    assert lbox.progress_text([(1.0, (0.4123, 0.0734, 0.0593))], cfg) == "front 412 mm, H1 73 mm, H2 59 mm"


def test_fitted_growth_reads_a_creep_through_the_jitter():
    """A spread creeping by 1.4 mm/s, jittering by +-0.3 mm step by step (10 ms steps):
    its growth fitted over the last 2 s is 1.4 mm/s within 0.05, where a difference of
    two values 0.5 s apart (the rest test's before) may read anything in 1.4 +- 1.2 mm/s;
    with fewer than three entries in the window, NaN."""
    t = np.round(np.arange(0.0, 50.0001, 0.01), 10)
    jitter = np.where(np.arange(len(t)) % 2 == 0, 0.3e-3, -0.3e-3)
    d = 0.7 + 1.4e-3 * t + jitter
    assert slump.fitted_growth(t, d) == pytest.approx(1.4e-3, abs=5e-5)
    assert np.isnan(slump.fitted_growth(t[:2], d[:2]))


def test_the_slump_rests_by_its_growth_fitted_over_two_seconds():
    """The rest test reads the least-squares growth over the last 2 s against 1 mm/s. A
    spread creeping by 1.4 mm/s whose jitter (+-0.3 mm, at random, 10 ms steps) lowers
    its last value and raises the one 0.5 s before (a difference of 0.2 mm/s, which the
    0.5 s test of before called rest, as it did Mix 1's slump creeping by 1.4 mm/s at
    45.40 s) is not at rest; one creeping by 0.8 mm/s with the same jitter is, at its
    last time; so is a still one; none is before the lift's end plus 2 s; a spread
    that grew by 20 mm/s up to 0.6 s before the end (still over the last 0.5 s) is not."""
    cfg = load_config("slump-mix1", [], spacing=0.02)
    assert cfg.geometry.lift_time_s == 2.0
    t = np.round(np.arange(0.0, 30.0001, 0.01), 10)
    jitter = np.random.default_rng(3).choice([-0.3e-3, 0.3e-3], len(t))
    jitter[-1], jitter[-51] = -0.3e-3, 0.3e-3

    def history(d):
        return [(ti, (di, di, di)) for ti, di in zip(t, d)]

    creep = 0.7 + 1.4e-3 * t + jitter
    assert (creep[-1] - creep[-51]) / 0.5 == pytest.approx(0.2e-3, abs=1e-9)
    assert slump.at_rest(history(creep), cfg) is None
    assert slump.at_rest(history(0.7 + 0.8e-3 * t + jitter), cfg) == pytest.approx(30.0)
    still = history(0.7 + jitter)
    assert slump.at_rest(still, cfg) == pytest.approx(30.0)
    assert slump.at_rest(still[:399], cfg) is None
    assert slump.at_rest(still[:401], cfg) == pytest.approx(4.0)
    late = 0.7 + np.minimum(t, 29.4) * 0.02
    assert slump.at_rest(history(late), cfg) is None


def test_lbox_channel_formula_against_its_equation_integrated():
    """The H1 of a Bingham layer at rest in a channel (floor and side walls at tau0)
    against the balance rho g W h dh/dx = tau0 (W + 2 h) integrated numerically from H2
    over L (the trapezoid rule on x(h), 20,000 intervals); as the width grows, against
    H1^2 - H2^2 = 2 tau0 L / (rho g); NaN for a layer that does not reach the end. For
    Mix 1 at 10 mm (H2 68.2 mm, tau0 16.7 Pa, 2,505 kg/m^3): about 79 mm with the side
    walls, 75 mm without."""
    from parsph.cases import lbox
    rho, g, L, tau0, h2 = 2504.57, 9.81, 0.7, 16.69, 0.0682
    for W in (0.2, 0.5):
        h1 = lbox.channel_h1_m(h2, tau0, rho, g, L, W)
        h = np.linspace(h2, h1, 20001)
        dxdh = rho * g * W * h / (tau0 * (W + 2 * h))
        assert np.sum(0.5 * (dxdh[1:] + dxdh[:-1]) * np.diff(h)) == pytest.approx(L, rel=1e-8)
    assert lbox.channel_h1_m(h2, tau0, rho, g, L, 0.2) == pytest.approx(0.0796, abs=5e-4)
    assert lbox.channel_h1_m(h2, tau0, rho, g, L, 1e4) == pytest.approx(
        np.sqrt(h2 ** 2 + 2 * tau0 * L / (rho * g)), rel=1e-5)
    assert np.isnan(lbox.channel_h1_m(0.0, tau0, rho, g, L, 0.2))
    cfg = load_config("lbox-mix1", [], spacing=0.01)
    m = lbox.channel_metrics(cfg, h2)
    assert m["h1_channel_m"] == pytest.approx(lbox.channel_h1_m(h2, tau0, rho, g, L, 0.2), rel=1e-3)
    assert m["passing_ratio_channel"] == pytest.approx(h2 / m["h1_channel_m"])
    slip = lbox.channel_metrics(load_config("lbox-mix1", ["walls.slip=true"], spacing=0.01), h2)
    assert np.isnan(slip["h1_channel_m"]) and np.isnan(slip["passing_ratio_channel"])


def test_lbox_rest_is_a_still_fit_over_the_window():
    """The L-box is at rest when the front, H1 and H2 each change by less than 1 mm/s by
    a least-squares fit over the last 2 s and stay within 4 mm there. H1 jittering by
    1.5 mm step by step about a constant is rest; so is a drift of 0.8 mm/s, not one of
    1.2 mm/s. A swing of H1 by 20 mm and back in the middle of the window (no rate) is
    not rest, nor is H1 falling by 4 mm/s in 2 mm steps every half second (still over
    each 0.5 s between them, which the range over 0.5 s, the test before, took for
    rest)."""
    from parsph.cases import lbox
    cfg = load_config("lbox-mix1", [], spacing=0.02)
    t = np.round(np.arange(0.0, 5.001, 0.01), 10)
    jitter = np.where(np.arange(len(t)) % 2 == 0, 0.75e-3, -0.75e-3)

    def history(h1):
        return [(ti, (0.7, hi, 0.055)) for ti, hi in zip(t, h1)]

    still = np.full_like(t, 0.06)
    assert lbox.at_rest(history(still), cfg) == pytest.approx(5.0)
    assert lbox.at_rest(history(still + jitter), cfg) == pytest.approx(5.0)
    assert lbox.at_rest(history(0.06 + 0.8e-3 * t + jitter), cfg) == pytest.approx(5.0)
    assert lbox.at_rest(history(0.06 + 1.2e-3 * t), cfg) is None
    swing = still + 0.02 * np.exp(-((t - 4.0) / 0.05) ** 2)
    assert abs(swing[-1] - swing[-201]) < 1e-9
    assert lbox.at_rest(history(swing), cfg) is None
    stairs = 0.08 - 2e-3 * np.floor(t / 0.5)
    assert lbox.at_rest(history(stairs), cfg) is None
    # the window starts after the gate's lift (1 s): not at rest before 3 s
    assert lbox.at_rest(history(still)[:290], cfg) is None
    assert lbox.at_rest(history(still)[:301], cfg) == pytest.approx(3.0)


def test_lbox_window_heights_are_the_means_and_ranges_over_the_rest_window():
    """H1 alternating 60 and 64 mm step by step over the last 2 s (after 100 mm
    before it), H2 a steady 61 mm: means 62 and 61 mm, ranges 4 and 0 mm, PL 61/62,
    where the last H1 alone (64 mm, or 60) would give 0.95 or 1.02."""
    from parsph.cases import lbox
    t = np.round(np.arange(0.0, 5.001, 0.01), 10)
    h1 = np.where(t < 3.0 - 1e-9, 0.1, np.where(np.arange(len(t)) % 2 == 0, 0.060, 0.064))
    history = [(ti, (0.7, a, 0.061)) for ti, a in zip(t, h1)]
    w = lbox.window_heights(history)
    inside = t >= 3.0 - 1e-9
    assert w["h1_window_mean_m"] == pytest.approx(h1[inside].mean(), rel=1e-12)
    assert w["h1_window_mean_m"] == pytest.approx(0.062, abs=1e-4)
    assert w["h2_window_mean_m"] == pytest.approx(0.061, rel=1e-12)
    assert w["h1_window_range_m"] == pytest.approx(0.004, rel=1e-9)
    assert w["h2_window_range_m"] == 0.0
    assert w["passing_ratio_window_mean"] == pytest.approx(0.061 / w["h1_window_mean_m"], rel=1e-12)


def test_lbox_depth_is_the_median_top_of_the_mass_over_the_columns():
    """H1 behind the gate over a mass ten layers deep: a skin up the two side walls that
    joins the mass (to 0.3 m), two columns with a gap of 1.8 spacings left in the mass
    by the particles' disorder, one column cut at its third layer by a gap of 2.5
    spacings, and a skin above the whole mass beyond a gap of 3 spacings. The columns'
    tops: 15 at 0.10 m, two at 0.108 m, one at 0.03 m and two at 0.30 m, whose median is
    the mass's depth, 0.10 m, and whose mean would be 0.117 m."""
    from decomposition import Box
    from parsph.cases import lbox
    from parsph.kinds import FLUID
    dx = 0.01
    cfg = load_config("lbox-mix1", [], spacing=dx)
    n = int(round(cfg.geometry.width_m / dx))
    assert lbox.GAP_LAYERS == 2.0 and n == 20
    pts = []
    for c in range(n):
        y = (c + 0.5) * dx
        z = list((np.arange(10) + 0.5) * dx)
        if c in (0, n - 1):
            z += list((np.arange(10, 30) + 0.5) * dx)
        elif c in (5, 11):
            z = [zi + (0.8 * dx if zi > 0.05 else 0.0) for zi in z]
        elif c == 8:
            z = z[:3] + [zi + 1.5 * dx for zi in z[3:]]
        if c not in (0, n - 1):
            z.append(z[-1] + 3.01 * dx)
        for x in (-1.5 * dx, -0.5 * dx):
            pts += [(x, y, zi) for zi in z]
    x = np.array(pts)
    ps = {"x": x, "kind": np.full(len(x), FLUID, np.int8)}
    dist = Distributor(Box((-1, -1, -1), (1, 1, 1)), comm=MPI.COMM_SELF)
    assert lbox.depth_m(ps, dist, cfg, -2 * dx, 0.0) == pytest.approx(0.10, abs=1e-12)
    tops = lbox.column_tops_m(x[:, 1:], dx, cfg.geometry.width_m)
    assert sorted(np.round(tops, 9)) == [0.03] + [0.10] * 15 + [0.108] * 2 + [0.30] * 2
    assert tops.mean() == pytest.approx(0.1173, abs=1e-12)
    # no mix in the band: every column counts 0
    assert lbox.depth_m(ps, dist, cfg, 0.0, 2 * dx) == 0.0


def test_huppert_radius_solves_the_lubrication_equation():
    """viscous_spread_radius's R(t) with the profile h = (4 Omega / (3 pi R^2))
    (1 - r^2/R^2)^(1/3) keeps the volume Omega and solves the thin-layer equation
    dh/dt = (rho g / 3 eta) r^-1 d/dr (r h^3 dh/dr) (Huppert 1982), by finite differences
    inside the current; its constant is Huppert's 0.894, and viscous_spread_time is its
    inverse (1.16 s to 250 mm for Mix 1: 2504.6 kg/m3, 42.1 Pa s, 5.50 L)."""
    from parsph.mixes import HUPPERT_CONSTANT, cone_volume, viscous_spread_radius, viscous_spread_time

    rho, eta, omega, g = 2300.0, 40.0, cone_volume(), 9.81
    beta = rho * g / (3 * eta)

    def h(r, t):
        R = viscous_spread_radius(t, eta, rho, omega, g)
        return 4 * omega / (3 * np.pi * R ** 2) * np.clip(1 - (r / R) ** 2, 0, None) ** (1 / 3)

    t, dt = 0.8, 1e-6
    R = viscous_spread_radius(t, eta, rho, omega, g)
    r = np.linspace(0.05, 0.9, 200) * R
    dr = 1e-6 * R
    ht = (h(r, t + dt) - h(r, t - dt)) / (2 * dt)

    def flux(rr):  # r h^3 dh/dr
        return rr * h(rr, t) ** 3 * (h(rr + dr, t) - h(rr - dr, t)) / (2 * dr)

    rhs = beta / r * (flux(r + dr) - flux(r - dr)) / (2 * dr)
    assert np.abs(ht - rhs).max() < 1e-3 * np.abs(ht).max()  # 0.13 with a constant 1.6% off
    fine = np.linspace(0, R, 200001)
    assert np.trapezoid(2 * np.pi * fine * h(fine, t), fine) == pytest.approx(omega, rel=1e-4)
    assert HUPPERT_CONSTANT == pytest.approx(0.894, abs=5e-4)
    assert viscous_spread_time(R, eta, rho, omega, g) == pytest.approx(t, rel=1e-12)
    assert viscous_spread_time(0.25, 42.1, 2504.57) == pytest.approx(1.158, abs=1e-3)


def test_a_run_leaves_the_heavy_scipy_modules_unimported(tmp_path):
    """A slump run to its metrics (fibre rings, orientation, chi-square p values) in a
    fresh interpreter imports neither scipy.stats nor scipy.sparse: with them a slump's
    peak memory was 24 MB a rank higher, and every rank's start 0.2 s longer
    (docs/performance-log.md)."""
    import sys

    from mpirun import run_command

    code = ("import sys\nfrom parsph.config import load_config\nfrom parsph.simulation import run\n"
            "s = run(load_config('slump-mix1', ['spacing_m=0.02', 'solver.max_steps=2', "
            f"'output.quiet=true']), r'{tmp_path}')\n"
            "assert 'chi2_p_value' in s['fibre_rings'], s['fibre_rings']\n"
            "print('loaded', [m for m in ('scipy.stats', 'scipy.sparse') if m in sys.modules])\n")
    r = run_command([sys.executable, "-c", code], timeout=300)
    assert r.returncode == 0, r.stderr
    assert "loaded []" in r.stdout, r.stdout
