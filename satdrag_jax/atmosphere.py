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


# A standard piecewise-exponential atmosphere: base altitude (km), density (kg/m^3) and scale
# height (km) of each layer, from D. A. Vallado, "Fundamentals of Astrodynamics and
# Applications" (4th ed., 2013), Table 8-4, itself built on CIRA-72 (25-500 km) and the
# U.S. Standard Atmosphere 1976 (0-25 km); above 1000 km the last layer is extended.
STANDARD_TABLE = (
    (0.0, 1.225, 7.249), (25.0, 3.899e-2, 6.349), (30.0, 1.774e-2, 6.682),
    (40.0, 3.972e-3, 7.554), (50.0, 1.057e-3, 8.382), (60.0, 3.206e-4, 7.714),
    (70.0, 8.770e-5, 6.549), (80.0, 1.905e-5, 5.799), (90.0, 3.396e-6, 5.382),
    (100.0, 5.297e-7, 5.877), (110.0, 9.661e-8, 7.263), (120.0, 2.438e-8, 9.473),
    (130.0, 8.484e-9, 12.636), (140.0, 3.845e-9, 16.149), (150.0, 2.070e-9, 22.523),
    (180.0, 5.464e-10, 29.740), (200.0, 2.789e-10, 37.105), (250.0, 7.248e-11, 45.546),
    (300.0, 2.418e-11, 53.628), (350.0, 9.518e-12, 53.298), (400.0, 3.725e-12, 58.515),
    (450.0, 1.585e-12, 60.828), (500.0, 6.967e-13, 63.822), (600.0, 1.454e-13, 71.835),
    (700.0, 3.614e-14, 88.667), (800.0, 1.170e-14, 124.64), (900.0, 5.245e-15, 181.05),
    (1000.0, 3.019e-15, 268.00),
)


def standard_log_density_nodes(r_earth_km: float, far_km: float = 2.0e5):
    """Nodes ``(radius km, ln density kg/m^3)`` of :data:`STANDARD_TABLE`, continuous in ``r``.

    The table's densities are taken at its base altitudes and ``ln rho`` is interpolated
    linearly between them (an exponential law inside each layer whose scale height joins the
    two tabulated densities, so the profile has no jumps); one last node far out continues
    the top layer with its tabulated scale height.
    """
    import numpy as np

    alt = np.array([row[0] for row in STANDARD_TABLE])
    ln_rho = np.log([row[1] for row in STANDARD_TABLE])
    top_h = STANDARD_TABLE[-1][2]
    alt = np.append(alt, far_km)
    ln_rho = np.append(ln_rho, ln_rho[-1] - (far_km - alt[-2]) / top_h)
    return r_earth_km + alt, ln_rho


class PiecewiseExponential(NamedTuple):
    """A non-isothermal atmosphere: ``ln rho`` piecewise linear in ``r`` (scale height by layer).

    Densities are over the density at ``r1`` (the unit of eq. (1.4)), radii over ``r1``.

    Attributes:
        r_nodes: node radii over ``r1``, increasing.
        ln_rho_nodes: ``ln(rho / rho(r1))`` at the nodes.
    """

    r_nodes: jnp.ndarray
    ln_rho_nodes: jnp.ndarray

    @classmethod
    def standard(cls, r1_km, r_earth_km):
        """:data:`STANDARD_TABLE` normalised at ``r1`` (traceable in ``r1_km``)."""
        r_km, ln_rho = standard_log_density_nodes(r_earth_km)
        r = jnp.asarray(r_km) / r1_km
        ln_rho = jnp.asarray(ln_rho)
        return cls(r, ln_rho - jnp.interp(1.0, r, ln_rho))

    def _ln_density(self, r):
        # Below the lowest node the lowest layer continues (only reached inside the Earth).
        slope0 = (self.ln_rho_nodes[1] - self.ln_rho_nodes[0]) / (self.r_nodes[1] - self.r_nodes[0])
        inside = jnp.interp(r, self.r_nodes, self.ln_rho_nodes)
        return jnp.where(r < self.r_nodes[0], self.ln_rho_nodes[0] + slope0 * (r - self.r_nodes[0]), inside)

    def density(self, r):
        """Density over ``rho(r1)`` at nondimensional radius ``r``."""
        return jnp.exp(self._ln_density(r))

    def cutoff_radius(self, rp, x):
        """Radius where the density has fallen by ``exp(-x)`` from its value at ``rp``."""
        target = self._ln_density(rp) - x
        # ln rho decreases with r: interpolate r against -ln rho (increasing).
        return jnp.interp(-target, -self.ln_rho_nodes, self.r_nodes)

    def scale_height(self, r):
        """Local scale height over ``r1``: ``-1 / (d ln rho / dr)`` of the layer holding ``r``."""
        j = jnp.clip(jnp.searchsorted(self.r_nodes, r, side="right") - 1, 0, self.r_nodes.shape[0] - 2)
        dr = self.r_nodes[j + 1] - self.r_nodes[j]
        return -dr / (self.ln_rho_nodes[j + 1] - self.ln_rho_nodes[j])
