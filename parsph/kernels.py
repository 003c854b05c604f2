r"""Wendland C2 smoothing kernel in three dimensions.

Why Wendland C2
---------------
Wendland functions have a non-negative Fourier transform. Because of this,
SPH with these kernels does not suffer from the *pairing instability*, in
which particles clump together in pairs once the number of neighbours is
large. Cubic or quintic B-splines do suffer from it. So the smoothing length
can be increased to reduce the zeroth-order (E0) error without the particle
distribution degrading. See W. Dehnen & H. Aly, "Improving convergence in
smoothed particle hydrodynamics simulations without pairing instability",
MNRAS 425:1068-1082 (2012).

Formulas
--------
The kernel uses the smoothing length :math:`h` and has compact support of
radius ``h_support = 2h``. With :math:`q = r/h \in [0, 2]`,

.. math::

    W(r, h) = \alpha_D \left(1 - \frac{q}{2}\right)^4 (2q + 1),
    \qquad \alpha_D = \frac{21}{16 \pi h^3},

and :math:`W = 0` for :math:`q \ge 2`. It is normalised so that
:math:`4\pi \int_0^{2h} W(r, h)\, r^2\, dr = 1`, and
:math:`W(0, h) = \alpha_D`. Its radial derivative is

.. math::

    \frac{\partial W}{\partial r} = -\frac{5 \alpha_D}{h}\,
    q \left(1 - \frac{q}{2}\right)^3 \le 0 .

With :math:`\mathbf{r}_{ij} = \mathbf{x}_i - \mathbf{x}_j`, the gradient is
:math:`\nabla_i W_{ij} = \mathbf{r}_{ij} F(r_{ij})`, where

.. math::

    F(r, h) = \frac{1}{r} \frac{\partial W}{\partial r}
            = -\frac{5 \alpha_D}{h^2} \left(1 - \frac{q}{2}\right)^3 .

This closed form has no division by :math:`r`. It is finite at :math:`r = 0`,
where it equals :math:`-5\alpha_D / h^2`. It is the factor used in the
pressure-Laplacian and gradient sums.

All functions are scalar ``numba.njit`` functions. They can be called from
other jitted code or from plain Python.
"""

import math

from numba import njit

from .compiled import use_compiled

__all__ = ["w_wendland", "dwdr_wendland", "f_wendland", "SUPPORT_FACTOR"]

#: Support radius in units of the smoothing length: ``h_support = 2 h``.
SUPPORT_FACTOR = 2.0

_ALPHA_COEF = 21.0 / (16.0 * math.pi)


@njit(cache=True, fastmath=False)
def w_wendland(r, h):
    """Wendland C2 kernel value W(r, h) in 3D.

    Parameters
    ----------
    r : float
        Distance between the two particles (>= 0).
    h : float
        Smoothing length (> 0). The support radius is ``2 h``.

    Returns
    -------
    float
        ``21/(16 pi h^3) (1 - q/2)^4 (2 q + 1)`` for ``q = r/h < 2``, else 0.
    """
    q = r / h
    if q >= 2.0:
        return 0.0
    t = 1.0 - 0.5 * q
    t2 = t * t
    return _ALPHA_COEF / (h * h * h) * t2 * t2 * (2.0 * q + 1.0)


@njit(cache=True, fastmath=False)
def dwdr_wendland(r, h):
    """Radial derivative dW/dr of the Wendland C2 kernel in 3D.

    Parameters
    ----------
    r : float
        Distance between the two particles (>= 0).
    h : float
        Smoothing length (> 0).

    Returns
    -------
    float
        ``-5 alpha_D / h * q (1 - q/2)^3`` for ``q = r/h < 2``, else 0.
        Always <= 0.
    """
    q = r / h
    if q >= 2.0:
        return 0.0
    t = 1.0 - 0.5 * q
    return -5.0 * _ALPHA_COEF / (h * h * h * h) * q * t * t * t


@njit(cache=True, fastmath=False)
def f_wendland(r, h):
    """Gradient factor F = (dW/dr) / r of the Wendland C2 kernel in 3D.

    The kernel gradient is ``grad_i W_ij = r_ij * F(|r_ij|)`` with
    ``r_ij = x_i - x_j``. The closed form has no division by ``r``, so it
    is finite at ``r = 0``.

    Parameters
    ----------
    r : float
        Distance between the two particles (>= 0).
    h : float
        Smoothing length (> 0).

    Returns
    -------
    float
        ``-5 alpha_D / h^2 * (1 - q/2)^3`` for ``q = r/h < 2``, else 0.
    """
    q = r / h
    if q >= 2.0:
        return 0.0
    t = 1.0 - 0.5 * q
    return -5.0 * _ALPHA_COEF / (h * h * h * h * h) * t * t * t


# the kernels compiled ahead of time, where they are built from these sources
use_compiled(globals())
