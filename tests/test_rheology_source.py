"""Which velocity a step takes the Bingham strain rate from (``solver.rheology_from_prediction``),
on one rank: a resting column whose projected velocity carries a particle-scale noise and
whose last viscous prediction is at rest. From the prediction the column stays a plug (the
apparent viscosity eta + tau0 m everywhere); from the projected velocity the noise yields it."""
import numpy as np
import pytest
from mpi4py import MPI

from parsph.config import load_config
from parsph.isph import PREDICTED, step
from parsph.kinds import WALL
from parsph.rheology import apparent_viscosity
from parsph.simulation import initial_particles, physics_from_config

ETA_PA_S, TAU0_PA, M_S = 40.0, 200.0, 1e5
PLUG_PA_S = ETA_PA_S + TAU0_PA * M_S
NOISE_M_S = 1e-3
DT_S = 1e-3


def _column(predicted: bool):
    cfg = load_config("hydrostatic", [f"fluid.viscosity_pa_s={ETA_PA_S}", f"fluid.yield_stress_pa={TAU0_PA}",
                                      f"fluid.regularisation_s={M_S}", "spacing_m=0.012",
                                      "geometry.column_height_m=0.12", "geometry.box_width_m=0.12",
                                      f"solver.rheology_from_prediction={str(predicted).lower()}"])
    _, dist, ps, _ = initial_particles(cfg, MPI.COMM_SELF)
    fluid = ps["kind"] != WALL
    noise = np.zeros_like(ps["v"])
    noise[fluid] = np.random.default_rng(7).normal(0.0, NOISE_M_S, (int(fluid.sum()), 3))
    ps["v"] = noise
    return physics_from_config(cfg), dist, ps


def test_the_plug_holds_when_the_strain_rate_comes_from_the_prediction():
    ph, dist, ps = _column(predicted=True)
    ps[PREDICTED] = np.zeros_like(ps["v"])
    out, _ = step(ps, dist, ph, DT_S)
    eta = out["eta"][out["kind"] != WALL]
    assert np.all(out["gdot"][out["kind"] != WALL] == 0.0)
    assert eta == pytest.approx(np.full(len(eta), PLUG_PA_S), rel=1e-12)
    # the step leaves its own prediction for the next one, not the projected velocity
    assert not np.allclose(out[PREDICTED], out["v"])


def test_the_noise_yields_the_plug_when_the_strain_rate_comes_from_the_projected_velocity():
    ph, dist, ps = _column(predicted=False)
    # a prediction at rest, which the step must ignore without the option
    ps[PREDICTED] = np.zeros_like(ps["v"])
    out, _ = step(ps, dist, ph, DT_S)
    inner = out["kind"] != WALL
    gdot, eta = out["gdot"][inner], out["eta"][inner]
    # about NOISE_M_S / dx = 0.08/s: the viscosity of a yielded Bingham fluid
    assert np.median(gdot) > 0.01
    assert eta == pytest.approx(apparent_viscosity(gdot, ETA_PA_S, TAU0_PA, M_S, 0.0), rel=1e-12)
    assert np.median(eta) < 1e-3 * PLUG_PA_S


def test_a_set_without_a_prediction_starts_from_its_velocity():
    """A fresh set (or a checkpoint written before the field) has no prediction yet: its
    first step takes the strain rate of ``v``, as without the option."""
    ph, dist, ps = _column(predicted=True)
    without, _ = step(ps, dist, ph, DT_S)
    ph_off, dist_off, ps_off = _column(predicted=False)
    reference, _ = step(ps_off, dist_off, ph_off, DT_S)
    assert without["eta"] == pytest.approx(reference["eta"], rel=1e-12)
