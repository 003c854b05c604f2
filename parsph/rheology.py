r"""The regularised Bingham law of the seed paper, as an apparent viscosity.

.. math::

    \tau = \eta \dot\gamma + \tau_0 \left(1 - e^{-m \dot\gamma}\right)
    \quad\Rightarrow\quad
    \eta_{app}(\dot\gamma) = \eta + \tau_0 \frac{1 - e^{-m\dot\gamma}}{\dot\gamma},

which tends to :math:`\eta + m \tau_0` as :math:`\dot\gamma \to 0` (Papanastasiou 1987;
Deeb, Karihaloo & Kulasegaram 2014, with m = 1e5 s). An optional cap bounds
:math:`\eta_{app}`; 0 means no cap.
"""
from __future__ import annotations

import numpy as np
from numba import njit
from .compiled import use_compiled


@njit(cache=True)
def apparent_viscosity(gdot, eta, tau0, m, cap):
    """eta_app for each shear rate in ``gdot`` (1/s), in Pa s."""
    out = np.empty(len(gdot))
    for i in range(len(gdot)):
        g = gdot[i]
        x = m * g
        if x < 1e-8:
            # the series 1 - e^-x = x - x^2/2 keeps full precision near gdot = 0
            yielded = m * (1.0 - 0.5 * x)
        else:
            yielded = -np.expm1(-x) / g
        e = eta + tau0 * yielded
        if cap > 0.0 and e > cap:
            e = cap
        out[i] = e
    return out


def stress(gdot: np.ndarray, eta: float, tau0: float, m: float) -> np.ndarray:
    """tau(gdot) of the regularised law, in Pa."""
    gdot = np.asarray(gdot, dtype=np.float64)
    return eta * gdot + tau0 * -np.expm1(-m * gdot)


# the kernels compiled ahead of time, where they are built from these sources
use_compiled(globals())
