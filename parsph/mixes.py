r"""The seed paper's mixes (Deeb, Karihaloo & Kulasegaram 2014, Tables 1 and 2) as the
material parameters of a case, from ``data/seed_mixes.csv``; a user-defined mix
(:func:`user_mix`, the ``[mix]`` table of a TOML configuration) has the same quantities
and goes through the same rules.

- **Plastic viscosity**: Table 1 (42.1 and 54.3 Pa s).
- **Density**: the table's constituent masses are per m^3 of concrete; their sum plus
  the superplasticiser (its mass ratio to the water times the water) is the matrix
  density (without the fibres), and the mix density adds the fibres' steel,
  rho = rho_matrix + Vf x 7850 kg/m^3 (Mix 1: 2,465.3 + 39.3 = 2,504.6; Mix 2: 2,249.6 +
  196.3 = 2,445.9 kg/m^3). Every particle of a mix case carries the mix density, and a
  fibre end the mass of the particle it replaces (``fibres.end_mass = "matrix"``,
  :mod:`parsph.fibres`): the seed's count rule makes far fewer fibres than the mix holds
  (590 for the about 19,300 of Mix 2's cone), so ends that carried their own fibre's
  steel on a matrix without it would leave the simulated mix 8% (Mix 2) and 1.6% (Mix 1)
  lighter than the concrete whose spread gives tau0 below, and would sink where the
  real mix holds its fibres (docs/slump-notes.md, "The mix settles").
- **Coarse aggregate** (Mix 1: 833 kg of crushed limestone below 10 mm per m^3): a
  share 833 / 2700 = 30.9% of the particles, of kind aggregate at the limestone's
  density 2700 kg/m^3 (an assumed value; the paper gives the mass only), the others
  carrying the mortar (:mod:`parsph.aggregates`). Mix 2 has none.
- **Yield stress**: not in the paper. It is inferred from each mix's laboratory spread
  SF through the pancake limit of Roussel & Coussot (2005),
  R = (225 rho g Omega^2 / (128 pi^2 tau0))^(1/5), solved for tau0 with R = SF/2, Omega
  the Abrams cone's 5.50 L and rho the mix density: 16.7 Pa for Mix 1 (760 mm) and
  9.3 Pa for Mix 2 (850 mm).
"""
from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path

import numpy as np

DATA = Path(__file__).resolve().parent / "data" / "seed_mixes.csv"
#: the Abrams cone: base and top diameters, height (EN 12350-8), m
CONE = (0.2, 0.1, 0.3)
STEEL_DENSITY = 7850.0  # kg/m^3
#: particle density of crushed limestone (the seed's coarse aggregate), kg/m^3: the
#: paper gives only the mass per m^3; 2700 is the usual value for limestone
LIMESTONE_DENSITY = 2700.0
G = 9.81  # m/s^2


def cone_volume(base_d: float = CONE[0], top_d: float = CONE[1], height: float = CONE[2]) -> float:
    """Volume of a truncated cone, pi h (R^2 + R r + r^2) / 3, m^3 (5.50 L for Abrams)."""
    R, r = base_d / 2, top_d / 2
    return np.pi * height * (R * R + R * r + r * r) / 3.0


def yield_stress_from_spread(spread_m: float, density: float, volume: float = None, g: float = G) -> float:
    """tau0 = 225 rho g Omega^2 / (128 pi^2 R^5), R = spread / 2 (Roussel & Coussot 2005), Pa."""
    volume = cone_volume() if volume is None else volume
    return 225.0 * density * g * volume ** 2 / (128.0 * np.pi ** 2 * (spread_m / 2) ** 5)


def spread_radius(tau0: float, density: float, volume: float = None, g: float = G) -> float:
    """R = (225 rho g Omega^2 / (128 pi^2 tau0))^(1/5), m: the final radius of a thin
    spread of a yield-stress fluid (Roussel & Coussot 2005)."""
    volume = cone_volume() if volume is None else volume
    return (225.0 * density * g * volume ** 2 / (128.0 * np.pi ** 2 * tau0)) ** 0.2


#: the constant of the axisymmetric similarity solution below, (1024 / (81 pi^3))^(1/8)
HUPPERT_CONSTANT = (1024.0 / (81.0 * np.pi ** 3)) ** 0.125


def viscous_spread_radius(t: float, viscosity: float, density: float, volume: float = None,
                          g: float = G) -> float:
    r"""R(t) = 0.894 (rho g Omega^3 t / (3 eta))^(1/8), m: the front of a Newtonian fluid of
    volume Omega released at once at t = 0 on a no-slip plate, from the similarity
    solution of lubrication theory (Huppert 1982, J. Fluid Mech. 121:43, the axisymmetric
    current of constant volume). Its profile is h = (4 Omega / (3 pi R^2)) (1 - r^2/R^2)^(1/3);
    substituting it into dh/dt = (rho g / 3 eta) r^-1 d/dr (r h^3 dh/dr) gives
    R^7 dR/dt = 128 rho g Omega^3 / (243 pi^3 eta), whence the constant
    (1024 / (81 pi^3))^(1/8). It holds once the layer is thin and inertia negligible
    (after about 0.3 s for the slump's 40 Pa s fluids); with a yield stress the spread is
    slower and stops (:func:`spread_radius`)."""
    volume = cone_volume() if volume is None else volume
    return HUPPERT_CONSTANT * (density * g * volume ** 3 * t / (3.0 * viscosity)) ** 0.125


def viscous_spread_time(radius: float, viscosity: float, density: float, volume: float = None,
                        g: float = G) -> float:
    """The time, s, at which :func:`viscous_spread_radius` reaches ``radius``: for
    radius = 0.25 m the t500 of a Newtonian fluid of the plastic viscosity released at
    once, which grows as the viscosity (1.16 s for Mix 1's 42.1 Pa s)."""
    volume = cone_volume() if volume is None else volume
    return (radius / HUPPERT_CONSTANT) ** 8 * 3.0 * viscosity / (density * g * volume ** 3)


@dataclass(frozen=True)
class Mix:
    name: str
    matrix_density_kg_m3: float
    density_kg_m3: float          # with the fibres
    plastic_viscosity_pa_s: float
    yield_stress_pa: float        # inferred (module docstring)
    fibre_volume_fraction: float
    fibre_length_m: float
    lab_spread_m: float
    lab_t500_s: float
    coarse_aggregate_kg_m3: float
    aggregate_density_kg_m3: float = LIMESTONE_DENSITY

    @property
    def aggregate_volume_fraction(self) -> float:
        """The coarse aggregate's share of a m^3 of concrete: its mass over its density."""
        return self.coarse_aggregate_kg_m3 / self.aggregate_density_kg_m3


def _table() -> dict[str, dict[str, float]]:
    with open(DATA, newline="") as f:
        rows = [r for r in csv.reader(f) if r and not r[0].startswith("#")]
    head = rows[0]
    return {mix: {r[0]: float(r[i]) for r in rows[1:]} for i, mix in enumerate(head) if i >= 2}


#: the constituents of a mix, kg per m^3 of concrete (the rows of ``data/seed_mixes.csv``)
CONSTITUENTS = ("cement", "micro_silica", "ggbs", "limestone_powder_lt_2mm",
                "coarse_aggregate_crushed_limestone_lt_10mm", "sand_lt_2mm", "quartz_sand_9_300um",
                "quartz_sand_250_600um", "water")
#: the other quantities a mix needs, with their units (as in the table)
QUANTITIES = {**{k: "kg" for k in CONSTITUENTS}, "fibre_volume_fraction": "percent",
              "fibre_length": "mm", "superplasticiser_over_water": "-", "flow_spread": "mm",
              "t500": "s", "plastic_viscosity": "Pa s"}
#: rows of the table a mix may carry that parsph does not use
IGNORED = ("water_over_binder", "compressive_strength_28d", "simulated_particles",
           "simulated_fibres", "simulated_fibre_end_particles")


class MixError(ValueError):
    """A user-defined mix table that cannot be used: the message names the quantity."""


def seed_mix(name: str) -> Mix:
    """``mix1`` or ``mix2`` of the seed paper."""
    return mix_from_quantities(name, _table()[name])


def user_mix(name: str, table) -> Mix:
    """A mix from a table of the quantities of ``data/seed_mixes.csv`` (the ``[mix]``
    table of a TOML configuration), in the table's units: every one of :data:`QUANTITIES`
    is required; the rows of :data:`IGNORED` are allowed and not used. Raises MixError."""
    import difflib

    known = (*QUANTITIES, *IGNORED)
    for k in table:
        if k not in known:
            close = difflib.get_close_matches(k, known, n=1, cutoff=0.6)
            hint = f"; did you mean {close[0]!r}?" if close else f" (known: {', '.join(QUANTITIES)})"
            raise MixError(f"mix.{k}: not a quantity of a mix{hint}")
    missing = [k for k in QUANTITIES if k not in table]
    if missing:
        raise MixError(f"mix: missing {', '.join(missing)} (the rows of data/seed_mixes.csv, "
                       f"in its units)")
    values = {}
    for k, unit in QUANTITIES.items():
        v = table[k]
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v):
            raise MixError(f"mix.{k} = {v!r}: must be a number [{unit}]")
        if v < 0:
            raise MixError(f"mix.{k} = {v!r}: must be at least 0 [{unit}]")
        values[k] = float(v)
    for k in ("plastic_viscosity", "flow_spread", "fibre_length", "water"):
        if not values[k] > 0:
            raise MixError(f"mix.{k} = {table[k]!r}: must be above 0 [{QUANTITIES[k]}]")
    if not values["fibre_volume_fraction"] < 20:
        raise MixError(f"mix.fibre_volume_fraction = {table['fibre_volume_fraction']!r}: must be "
                       f"below 20 [percent]")
    mix = mix_from_quantities(name, values)
    if not mix.aggregate_volume_fraction <= 0.6:
        raise MixError(f"mix.coarse_aggregate_crushed_limestone_lt_10mm = "
                       f"{table['coarse_aggregate_crushed_limestone_lt_10mm']!r}: at "
                       f"{LIMESTONE_DENSITY:g} kg/m^3 that is {100 * mix.aggregate_volume_fraction:.0f}% "
                       f"of the volume, above 60%")
    return mix


def mix_from_quantities(name: str, t) -> Mix:
    """The material parameters of a mix from its quantities (module docstring)."""
    matrix = sum(t[k] for k in CONSTITUENTS) + t["superplasticiser_over_water"] * t["water"]
    vf = t["fibre_volume_fraction"] / 100.0
    density = matrix + vf * STEEL_DENSITY
    spread = t["flow_spread"] / 1000.0
    return Mix(name, matrix, density, t["plastic_viscosity"], yield_stress_from_spread(spread, density),
               vf, t["fibre_length"] / 1000.0, spread, t["t500"], t["coarse_aggregate_crushed_limestone_lt_10mm"])
