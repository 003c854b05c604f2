"""Built-in cases: each builds its particles and box from the configuration and
computes its metrics against its reference."""
from __future__ import annotations

from . import dam_break, hydrostatic, jring, lbox, poiseuille, shear_fibre, slump

BUILDERS = {
    "hydrostatic": hydrostatic,
    "poiseuille-bingham": poiseuille,
    "dam-break": dam_break,
    "shear-fibre": shear_fibre,
    "slump-mix1": slump,
    "slump-mix2": slump,
    "slump-bingham": slump,
    "jring-mix1": jring,
    "jring-mix2": jring,
    "lbox-mix1": lbox,
    "lbox-mix2": lbox,
}
