r"""The seed paper's mixes (Deeb, Karihaloo & Kulasegaram 2014, Tables 1 and 2) as the
material parameters of a case, from ``data/seed_mixes.csv``.

- **Plastic viscosity**: Table 1 (42.1 and 54.3 Pa s).
- **Density**: the table's constituent masses are per m^3 of concrete; the matrix
  density is their sum plus the superplasticiser (its mass ratio to the water times the
  water), without the fibres, which the fibre end particles carry on top
  (:mod:`parsph.fibres`). The mix density adds the fibres' steel, Vf x 7850 kg/m^3.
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


def seed_mix(name: str) -> Mix:
    """``mix1`` or ``mix2`` of the seed paper."""
    t = _table()[name]
    binder_etc = ("cement", "micro_silica", "ggbs", "limestone_powder_lt_2mm",
                  "coarse_aggregate_crushed_limestone_lt_10mm", "sand_lt_2mm", "quartz_sand_9_300um",
                  "quartz_sand_250_600um", "water")
    matrix = sum(t[k] for k in binder_etc) + t["superplasticiser_over_water"] * t["water"]
    vf = t["fibre_volume_fraction"] / 100.0
    density = matrix + vf * STEEL_DENSITY
    spread = t["flow_spread"] / 1000.0
    return Mix(name, matrix, density, t["plastic_viscosity"], yield_stress_from_spread(spread, density),
               vf, t["fibre_length"] / 1000.0, spread, t["t500"], t["coarse_aggregate_crushed_limestone_lt_10mm"])
