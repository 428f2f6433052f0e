"""Density laws, in units of the density ``rho1`` at the drag radius ``r1``.

Each law is a pair of pure functions of a nondimensional radius ``r`` (units of ``r1``) and the
law's parameters:

- ``density(r, atm)``: the density over ``rho1``;
- ``cutoff_radius(rp, x, atm)``: a radius beyond which ``density(r) / density(rp) <
  exp(-x)``, used to pass the drag-free part of an orbit in closed form. For the default
  ``x = 40`` the neglected density is below ``4e-18`` of the perigee density, under the
  float64 round-off of the perigee pulse it would be added to.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp


class Exponential(NamedTuple):
    """The isothermal exponential atmosphere, eq. (1.3): ``rho = exp((1 - r) / h)``.

    Attributes:
        h: scale height over ``r1`` (``H_km / r1_km``), nondimensional.
    """

    h: jnp.ndarray

    def density(self, r):
        """Density over ``rho1`` at nondimensional radius ``r``, eq. (1.3)."""
        return jnp.exp((1.0 - r) / self.h)

    def cutoff_radius(self, rp, x):
        """Radius where the density has fallen by ``exp(-x)`` from its value at ``rp``."""
        return rp + x * self.h

    def scale_height(self, r):
        """Local scale height over ``r1`` at radius ``r`` (constant here)."""
        return self.h + 0.0 * r
