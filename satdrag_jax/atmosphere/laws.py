"""Density laws, in units of the density ``rho1`` at the drag radius ``r1``.

Each law is a ``NamedTuple`` of its parameters (a pytree) with three pure methods of a
nondimensional radius ``r`` (units of ``r1``):

- ``atm.density(r)``: the density over ``rho1``;
- ``atm.cutoff_radius(rp, x)``: a radius (units of ``r1``) beyond which ``density(r) /
  density(rp) < exp(-x)``, used to pass the drag-free part of an orbit in closed form. For
  the default ``x = 40`` the neglected density is below ``4e-18`` of the perigee density,
  under the float64 round-off of the perigee pulse it would be added to.
- ``atm.scale_height(r)``: the local scale height ``-1 / (d ln rho / dr)`` over ``r1``.

Time: ``atm.at(tau)`` is the law at the nondimensional time ``tau`` (the state's ``tau``
entry, from the start of the run), a law with the three methods above. Every model asks for
the density through it, so a law may change over a run. The static laws return themselves (no
cost, nothing traced); [`MsisActivity`][satdrag_jax.atmosphere.msis_activity.MsisActivity] (NRLMSIS driven by its daily inputs)
returns the [`TabulatedLogSpline`][satdrag_jax.atmosphere.laws.TabulatedLogSpline] of that moment; [`FactorHistory`][satdrag_jax.atmosphere.laws.FactorHistory] (any law
times a smooth factor of time, fitted to a decay by [`fit`][satdrag_jax.estimation.decay.fit]) returns the
law of that moment, [`Scaled`][satdrag_jax.atmosphere.laws.Scaled].

The jittable laws do not validate their parameters (the scenario file and
[`log_spline_table`][satdrag_jax.atmosphere.laws.log_spline_table] do): a non-positive ``h`` or a table whose density does not fall
with height gives meaningless or non-finite values, not an error.

The laws: [`Exponential`][satdrag_jax.atmosphere.laws.Exponential] (isothermal, eq. (1.3)), [`PiecewiseExponential`][satdrag_jax.atmosphere.laws.PiecewiseExponential] (a
standard table, ``ln rho`` piecewise linear), [`TabulatedLogSpline`][satdrag_jax.atmosphere.laws.TabulatedLogSpline] (``ln rho`` a
cubic spline, here the global-mean NRLMSIS 2.1 profile of [`msis_table`][satdrag_jax.atmosphere.msis.msis_table], tabulated once
per solar and geomagnetic activity with the optional package ``pymsis``) and
[`MsisActivity`][satdrag_jax.atmosphere.msis_activity.MsisActivity] (that profile tabulated over NRLMSIS's daily inputs too, and
driven by them day by day, [`activity_series`][satdrag_jax.atmosphere.activity.activity_series]); any of them times a density factor in time,
[`FactorHistory`][satdrag_jax.atmosphere.laws.FactorHistory].

Height: a law is a function of the geocentric radius, the paper's spherical atmosphere.
NRLMSIS's heights are geodetic, above the WGS-84 ellipsoid, which lies up to 21 km inside the
equatorial sphere: [`Geodetic`][satdrag_jax.atmosphere.laws.Geodetic] reads a law at the height above the
ellipsoid of each point of the orbit (its latitude from the inclination and the argument of
latitude), and every NRLMSIS law of the library is read through it.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax.numpy as jnp

from ..constants import R_E_KM, WGS84_FLATTENING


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
        """Radius (units of ``r1``) where the density has fallen by ``exp(-x)`` from ``rp``.

        ``rp + x h``: ``rp`` in units of ``r1``, ``x`` nondimensional.
        """
        return rp + x * self.h

    def scale_height(self, r):
        """Local scale height over ``r1`` at radius ``r`` (constant here)."""
        return self.h + 0.0 * r

    def at(self, tau):
        """The law at time ``tau``: itself (a static atmosphere)."""
        return self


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
"""A standard piecewise-exponential atmosphere: base altitude (km), density (kg/m^3) and scale
height (km) of each layer, from D. A. Vallado, "Fundamentals of Astrodynamics and
Applications" (4th ed., 2013), Table 8-4, itself built on CIRA-72 (25-500 km) and the
U.S. Standard Atmosphere 1976 (0-25 km); above 1000 km the last layer is extended."""


def standard_log_density_nodes(r_earth_km: float, far_km: float = 2.0e5):
    """Nodes ``(radius km, ln density kg/m^3)`` of [`STANDARD_TABLE`][satdrag_jax.atmosphere.laws.STANDARD_TABLE], continuous in ``r``.

    The table's densities are taken at its base altitudes and ``ln rho`` is interpolated
    linearly between them (an exponential law inside each layer whose scale height joins the
    two tabulated densities, so the profile has no jumps); one last node far out continues
    the top layer with its tabulated scale height.

    Args:
        r_earth_km: radius the table's altitudes are measured from, km.
        far_km: altitude of the last node, km.

    Returns:
        ``(r_km, ln_rho)``: geocentric node radii, km, and ``ln`` of the density in kg/m^3
        (NumPy arrays).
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
        """[`STANDARD_TABLE`][satdrag_jax.atmosphere.laws.STANDARD_TABLE] normalised at ``r1`` (traceable in ``r1_km``).

        Args:
            r1_km: the drag radius (geocentric), km: the unit of radius and the point where
                the density is 1.
            r_earth_km: radius the table's altitudes are measured from, km.
        """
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
        """Radius (units of ``r1``) where the density has fallen by ``exp(-x)`` from ``rp``."""
        target = self._ln_density(rp) - x
        # ln rho decreases with r: interpolate r against -ln rho (increasing).
        return jnp.interp(-target, -self.ln_rho_nodes, self.r_nodes)

    def scale_height(self, r):
        """Local scale height over ``r1``: ``-1 / (d ln rho / dr)`` of the layer holding ``r``."""
        j = jnp.clip(jnp.searchsorted(self.r_nodes, r, side="right") - 1, 0, self.r_nodes.shape[0] - 2)
        dr = self.r_nodes[j + 1] - self.r_nodes[j]
        return -dr / (self.ln_rho_nodes[j + 1] - self.ln_rho_nodes[j])

    def at(self, tau):
        """The law at time ``tau``: itself (a static atmosphere)."""
        return self


class TabulatedLogSpline(NamedTuple):
    """A tabulated atmosphere: ``ln rho`` a cubic Hermite spline in ``r``.

    Between nodes ``ln rho`` is the cubic with the tabulated values and slopes at both ends, so
    ``ln rho`` and the local scale height ``H = -1 / (d ln rho / dr)`` are continuous (and
    differentiable) in ``r``; with the slopes of [`spline_slopes`][satdrag_jax.atmosphere.laws.spline_slopes] (the clamped cubic
    spline) ``ln rho`` is twice continuously differentiable. Beyond the end nodes ``ln rho`` continues linearly with the end
    slope: a constant scale height (below the lowest node only inside the Earth's re-entry
    region, above the top node where the density is negligible against the perigee's).

    Attributes:
        r_nodes: node radii over ``r1``, increasing.
        ln_rho_nodes: ``ln(rho / rho(r1))`` at the nodes.
        slope_nodes: ``d ln rho / dr`` at the nodes (``r`` in units of ``r1``), negative.
    """

    r_nodes: jnp.ndarray
    ln_rho_nodes: jnp.ndarray
    slope_nodes: jnp.ndarray

    @classmethod
    def from_km(cls, r_km, ln_rho, slope_per_km, r1_km):
        """The spline of a table in km normalised at ``r1`` (traceable in ``r1_km``).

        Args:
            r_km: node radii (geocentric), km, increasing.
            ln_rho: ``ln`` of the density at the nodes (any unit: it is normalised at ``r1``).
            slope_per_km: ``d ln rho / dr`` at the nodes, per km.
            r1_km: the drag radius, km.

        Returns:
            The spline with radii over ``r1``, ``ln(rho / rho(r1))`` and slopes per unit of
            ``r1``.
        """
        unscaled = cls(jnp.asarray(r_km) / r1_km, jnp.asarray(ln_rho),
                       jnp.asarray(slope_per_km) * r1_km)
        return unscaled._replace(ln_rho_nodes=unscaled.ln_rho_nodes - unscaled.ln_density(1.0))

    def _interval(self, r):
        """Index ``j`` of the interval ``[r_j, r_{j+1}]`` holding ``r`` (clamped to the table)."""
        # A comparison against every node (a few hundred): no loop inside the integrators'.
        j = jnp.searchsorted(self.r_nodes, r, side="right", method="compare_all") - 1
        return jnp.clip(j, 0, self.r_nodes.shape[0] - 2)

    def _hermite(self, r):
        """Value and slope of the cubic piece at ``r`` (inside the table)."""
        j = self._interval(r)
        r0, h = self.r_nodes[j], self.r_nodes[j + 1] - self.r_nodes[j]
        y0, y1 = self.ln_rho_nodes[j], self.ln_rho_nodes[j + 1]
        m0, m1 = self.slope_nodes[j] * h, self.slope_nodes[j + 1] * h
        t = (r - r0) / h
        # Cubic Hermite basis: y = y0 h00 + m0 h10 + y1 h01 + m1 h11.
        t2 = t * t
        value = y0 + t * (m0 + t * (3.0 * (y1 - y0) - 2.0 * m0 - m1 + t * (2.0 * (y0 - y1) + m0 + m1)))
        dvalue_dt = m0 + 2.0 * t * (3.0 * (y1 - y0) - 2.0 * m0 - m1) + 3.0 * t2 * (2.0 * (y0 - y1) + m0 + m1)
        return value, dvalue_dt / h

    def _value_and_slope(self, r):
        """``ln rho`` and ``d ln rho / dr`` at ``r``, continued linearly beyond the end nodes."""
        inside = jnp.clip(r, self.r_nodes[0], self.r_nodes[-1])
        value, slope = self._hermite(inside)
        return value + slope * (r - inside), slope

    def ln_density(self, r):
        """``ln(rho / rho(r1))`` at nondimensional radius ``r``."""
        return self._value_and_slope(r)[0]

    def log_density_slope(self, r):
        """``d ln rho / dr`` at nondimensional radius ``r`` (the end slope beyond the table)."""
        return self._value_and_slope(r)[1]

    def density(self, r):
        """Density over ``rho(r1)`` at nondimensional radius ``r``."""
        return jnp.exp(self.ln_density(r))

    def cutoff_radius(self, rp, x):
        """Radius (units of ``r1``) where the density has fallen by ``exp(-x)`` from ``rp``.

        The node-wise linear inverse (exact beyond the top node, where ``ln rho`` is linear)
        refined by one Newton step on the spline; ``ln rho`` is strictly decreasing
        ([`log_spline_table`][satdrag_jax.atmosphere.laws.log_spline_table] checks it). The step leaves an error quadratic in the
        linear inverse's (measured under 2e-8 in ``ln rho``), and a derivative in ``rp``
        close to the exact one: enough for a radius where the density is ``exp(-x)`` of the
        perigee's.
        """
        target = self.ln_density(rp) - x
        top_r, top_y, top_m = self.r_nodes[-1], self.ln_rho_nodes[-1], self.slope_nodes[-1]
        r = jnp.where(target < top_y, top_r + (target - top_y) / top_m,
                      jnp.interp(-target, -self.ln_rho_nodes, self.r_nodes))
        value, slope = self._value_and_slope(r)
        return r - (value - target) / slope

    def scale_height(self, r):
        """Local scale height over ``r1``: ``-1 / (d ln rho / dr)``, continuous in ``r``."""
        return -1.0 / self.log_density_slope(r)

    def at(self, tau):
        """The law at time ``tau``: itself (a static atmosphere)."""
        return self


class LogDensityTable(NamedTuple):
    """A density profile tabulated in altitude (NumPy arrays, read-only).

    Attributes:
        alt_km: node altitudes above ``R_E``, km, increasing.
        ln_rho: ``ln`` of the density at the nodes, ``rho`` in kg/m^3.
        slope_per_km: ``d ln rho / dh`` at the nodes, per km (those of the clamped spline).
    """

    alt_km: object
    ln_rho: object
    slope_per_km: object


def spline_slopes(x, y):
    """Node slopes of the clamped cubic spline through ``(x, y)`` (NumPy, at table time).

    The interior slopes make the piecewise cubic Hermite interpolant twice continuously
    differentiable (the tridiagonal system of the C2 spline); each end slope is that of the
    cubic through the four end nodes, so the spline keeps its fourth-order accuracy up to the
    ends (the "natural" end condition, zero curvature, would be wrong to second order there).

    Args:
        x: node abscissae, increasing (altitudes, km, for the density tables).
        y: node values (``ln rho``).

    Returns:
        ``dy/dx`` at the nodes, in the units of ``y`` per unit of ``x`` (per km).

    Raises:
        ValueError: with fewer than 4 nodes.
    """
    import numpy as np

    x, y = np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64)
    n = x.size
    if n < 4:
        raise ValueError(f"spline table: {n} nodes; at least 4 are needed")
    h = np.diff(x)
    d = np.diff(y) / h

    def end_slope(xs, ys):
        return np.polynomial.polynomial.polyfit(xs - xs[0], ys, 3)[1]

    m = np.empty(n)
    m[0] = end_slope(x[:4], y[:4])
    m[-1] = end_slope(x[::-1][:4], y[::-1][:4])
    # Rows i = 1..n-2: h_i m_{i-1} + 2 (h_{i-1} + h_i) m_i + h_{i-1} m_{i+1}
    #                  = 3 (h_i d_{i-1} + h_{i-1} d_i).
    lower, diag, upper = h[1:].copy(), 2.0 * (h[:-1] + h[1:]), h[:-1].copy()
    rhs = 3.0 * (h[1:] * d[:-1] + h[:-1] * d[1:])
    rhs[0] -= lower[0] * m[0]
    rhs[-1] -= upper[-1] * m[-1]
    # Thomas algorithm (the system is diagonally dominant).
    for i in range(1, n - 2):
        w = lower[i] / diag[i - 1]
        diag[i] -= w * upper[i - 1]
        rhs[i] -= w * rhs[i - 1]
    inner = np.empty(n - 2)
    inner[-1] = rhs[-1] / diag[-1]
    for i in range(n - 4, -1, -1):
        inner[i] = (rhs[i] - upper[i] * inner[i + 1]) / diag[i]
    m[1:-1] = inner
    return m


def log_spline_table(alt_km, ln_rho) -> LogDensityTable:
    """A [`LogDensityTable`][satdrag_jax.atmosphere.laws.LogDensityTable] from node values, with the clamped spline's slopes.

    Args:
        alt_km: node altitudes above ``R_E``, km, increasing.
        ln_rho: ``ln`` of the density at the nodes, ``rho`` in kg/m^3.

    Raises:
        ValueError: with fewer than 4 nodes, if the nodes do not increase, or the spline's
            ``ln rho`` is not strictly decreasing on every interval (Fritsch-Carlson: its node
            slopes ``m`` and secant ``d`` satisfy ``m < 0`` and ``(m_j / d)^2 + (m_{j+1} /
            d)^2 <= 9``), which [`TabulatedLogSpline.cutoff_radius`][satdrag_jax.atmosphere.laws.TabulatedLogSpline.cutoff_radius] needs.
    """
    import numpy as np

    alt = np.asarray(alt_km, dtype=np.float64)
    y = np.asarray(ln_rho, dtype=np.float64)
    if np.any(np.diff(alt) <= 0.0):
        raise ValueError("spline table: the altitudes must increase")
    m = spline_slopes(alt, y)
    d = np.diff(y) / np.diff(alt)
    a, b = m[:-1] / d, m[1:] / d
    if np.any(m >= 0.0) or np.any(d >= 0.0) or np.any(a * a + b * b > 9.0):
        raise ValueError("spline table: ln rho must decrease strictly with altitude")
    out = LogDensityTable(alt, y, m)
    for arr in out:
        arr.setflags(write=False)
    return out


# --- NRLMSIS 2.1 through pymsis ------------------------------------------------------------


# --- NRLMSIS driven by the solar-flux history ----------------------------------------------


# --- A density factor in time ----------------------------------------------------------------


def hermite_weights(t, h):
    """Cubic Hermite basis ``(h00, h10 h, h01, h11 h)`` at ``t`` in ``[0, 1]``, spacing ``h``."""
    t2 = t * t
    t3 = t2 * t
    return 2.0 * t3 - 3.0 * t2 + 1.0, (t3 - 2.0 * t2 + t) * h, 3.0 * t2 - 2.0 * t3, (t3 - t2) * h


def daily_series(nodes, x):
    """A series given at evenly spaced nodes (``nodes[j]`` at ``x = j``), read at ``x``:
    continuously differentiable (C1) in ``x``, held at its end values beyond the nodes.

    Between nodes it is the cubic Hermite interpolant with the centred-difference slopes
    ``(y[j+1] - y[j-1]) / 2`` (Catmull-Rom) and slope zero at the two end nodes, so the value
    and its first derivative are continuous everywhere, across the ends too: a right-hand side
    read from it has no kink in time for an integrator to stumble on, and a cost integrated
    through it is smooth in the times it depends on. Local (four nodes per point), exact for a
    linear series away from the two end intervals, and traceable.

    Args:
        nodes: the series, ``(n,)``, ``n >= 2``.
        x: where to read it, in units of the node spacing from the first node (any shape).
    """
    n = nodes.shape[0]
    x = jnp.clip(x, 0.0, n - 1.0)
    j = jnp.clip(jnp.floor(x), 0, n - 2).astype(jnp.int32)
    t = x - j
    y0, y1 = nodes[j], nodes[j + 1]
    m0 = jnp.where(j > 0, 0.5 * (y1 - nodes[jnp.maximum(j - 1, 0)]), 0.0)
    m1 = jnp.where(j + 1 < n - 1, 0.5 * (nodes[jnp.minimum(j + 2, n - 1)] - y0), 0.0)
    a, b, c, d = hermite_weights(t, 1.0)
    return a * y0 + b * m0 + c * y1 + d * m1


class Scaled(NamedTuple):
    """A static law with its density multiplied by ``exp(ln_factor)`` at every height.

    The scale height and the cutoff radius (which depend on ratios of densities) are the
    law's own. [`FactorHistory.at`][satdrag_jax.atmosphere.laws.FactorHistory.at] returns one of these.

    Attributes:
        law: a static density law (one whose ``at`` returns itself).
        ln_factor: ``ln`` of the factor, nondimensional (scalar).
    """

    law: object
    ln_factor: jnp.ndarray

    def density(self, r):
        """Density over ``rho1`` at nondimensional radius ``r``: the law's times the factor."""
        return jnp.exp(self.ln_factor) * self.law.density(r)

    def cutoff_radius(self, rp, x):
        """Radius (units of ``r1``) where the density has fallen by ``exp(-x)`` from ``rp``."""
        return self.law.cutoff_radius(rp, x)

    def scale_height(self, r):
        """Local scale height over ``r1`` (the law's: a factor does not change it)."""
        return self.law.scale_height(r)

    def at(self, tau):
        """The law at time ``tau``: itself (already taken at one time)."""
        return self


class Geodetic(NamedTuple):
    """A law whose height is geodetic: the density at radius ``r`` and geocentric latitude
    ``phi`` is the wrapped law's at the radius ``R + h``, ``h`` the height above the reference
    ellipsoid of equatorial radius ``R`` and flattening ``f``.

    To second order in ``f`` (within 0.1 m of the exact conversion from 80 to 1000 km),

        h = r - R (1 - f s^2 - 2 f^2 s^2 (1 - s^2) (R / r - 1/4)),   s = sin(phi),

    so a point at latitude ``phi`` is read ``R f s^2`` higher than on the equator: 4.8 km on
    average over an orbit inclined at 42 deg, 10.5 km at 97 deg. Below 200 km the scale
    height falls to 8 km at 120 km, so a reading above the sphere makes drag too strong by a
    factor that grows as an object descends. The models take the latitude of each point from
    the state (``sin(phi) = sin(i) sin(u)``, [`effective_radius`][satdrag_jax.atmosphere.laws.effective_radius]); read without
    one (``density(r)``: the paper's closed forms, the start checks) the law is the
    wrapped law, the equator's. The density is normalised at ``r1`` on the equator.

    Attributes:
        law: the wrapped law, in geocentric radius above the sphere of radius ``R``.
        r_eq: ``R`` over ``r1`` (the equatorial radius, [`R_E_KM`][satdrag_jax.constants.R_E_KM]).
        flattening: ``f``, [`WGS84_FLATTENING`][satdrag_jax.constants.WGS84_FLATTENING].
    """

    law: object
    r_eq: jnp.ndarray
    flattening: float = WGS84_FLATTENING

    def effective_radius(self, r, sin_lat):
        """``R + h``: the radius at which the wrapped law gives the density at radius ``r``
        (units of ``r1``) and geocentric latitude ``asin(sin_lat)``."""
        s2 = sin_lat * sin_lat
        f = self.flattening
        return r + self.r_eq * f * s2 * (1.0 + 2.0 * f * (1.0 - s2) * (self.r_eq / r - 0.25))

    def density(self, r):
        """Density over ``rho1`` at radius ``r`` on the equator."""
        return self.law.density(r)

    def cutoff_radius(self, rp, x):
        """A radius beyond which the density at any latitude is below ``exp(-x)`` of the
        perigee's at any latitude: the wrapped law's from a perigee raised by the largest
        offset, ``R f`` (pole over equator), which never cuts the arc shorter."""
        return self.law.cutoff_radius(rp + self.r_eq * self.flattening, x)

    def scale_height(self, r):
        """Local scale height over ``r1`` (the wrapped law's at ``r``)."""
        return self.law.scale_height(r)

    def at(self, tau):
        """The law at time ``tau``: the wrapped law's, read on the ellipsoid."""
        return self._replace(law=self.law.at(tau))


def is_geodetic(law) -> bool:
    """Whether ``law`` (taken at a time) reads geodetic heights: a
    [`Geodetic`][satdrag_jax.atmosphere.laws.Geodetic] law, or one scaled by a factor. Static: the models compute the latitude of
    each point only where it is needed."""
    return isinstance(law, Geodetic) or (isinstance(law, Scaled) and is_geodetic(law.law))


def effective_radius(law, r, sin_lat):
    """The radius at which ``law.density`` gives the density at radius ``r`` and geocentric
    latitude ``asin(sin_lat)``: ``r`` itself for a spherical law, ``R + h`` (the height
    above the ellipsoid) for a [`Geodetic`][satdrag_jax.atmosphere.laws.Geodetic] one."""
    if isinstance(law, Geodetic):
        return law.effective_radius(r, sin_lat)
    if isinstance(law, Scaled):
        return effective_radius(law.law, r, sin_lat)
    return r


def geodetic(law, r1_km):
    """``law`` read at geodetic heights ([`Geodetic`][satdrag_jax.atmosphere.laws.Geodetic]) for the drag radius ``r1_km`` (km,
    traceable)."""
    return Geodetic(law, jnp.asarray(R_E_KM, dtype=jnp.float64) / r1_km)


@functools.lru_cache(maxsize=32)
def natural_spline_slope_matrix(n: int):
    """``G`` with ``m = G @ y``: node slopes of the natural cubic spline through ``n`` nodes.

    Nodes at unit spacing (divide the slopes by the spacing for other units). The natural
    spline (zero curvature at both ends) is the interpolant of least ``integral of s''^2``,
    the roughness the density-history fit penalises; with two nodes it is the straight line.
    The slopes are linear in the values, so the matrix is formed once per ``n`` (NumPy,
    read-only) and the spline stays linear, hence trivially differentiable, in ``y``.

    Raises:
        ValueError: for ``n < 2``.
    """
    import numpy as np

    if n < 2:
        raise ValueError(f"natural spline: {n} nodes; at least 2 are needed")
    # Rows: 2 m0 + m1 = 3 (y1 - y0); m_{i-1} + 4 m_i + m_{i+1} = 3 (y_{i+1} - y_{i-1});
    # m_{n-2} + 2 m_{n-1} = 3 (y_{n-1} - y_{n-2}).
    a = np.zeros((n, n))
    b = np.zeros((n, n))
    a[0, :2] = (2.0, 1.0)
    b[0, :2] = (-3.0, 3.0)
    a[-1, -2:] = (1.0, 2.0)
    b[-1, -2:] = (-3.0, 3.0)
    for i in range(1, n - 1):
        a[i, i - 1:i + 2] = (1.0, 4.0, 1.0)
        b[i, i - 1] = -3.0
        b[i, i + 1] = 3.0
    g = np.linalg.solve(a, b)
    g.setflags(write=False)
    return g


class FactorHistory(NamedTuple):
    """A law whose density is multiplied by a smooth factor of time, ``exp(s(tau))``.

    ``s`` is the natural cubic spline through the values ``ln_factor[k]`` at the evenly spaced
    knots ``t0 + k dt`` ([`natural_spline_slope_matrix`][satdrag_jax.atmosphere.laws.natural_spline_slope_matrix]), held at its end values before the
    first knot and after the last. ``at`` returns the base law at ``tau``
    (``base.at(tau)``, so a law that already changes in time, [`MsisActivity`][satdrag_jax.atmosphere.msis_activity.MsisActivity], keeps
    doing so) scaled by ``exp(s(tau))``: [`Scaled`][satdrag_jax.atmosphere.laws.Scaled]. Linear in ``ln_factor`` and smooth
    in it and in ``tau`` inside the knots; [`fit`][satdrag_jax.estimation.decay.fit] fits ``ln_factor``
    (``density_history``).

    Attributes:
        base: any density law of this module.
        ln_factor: ``s`` at the knots, ``(K,)``, ``K >= 2``, nondimensional.
        t0: time of the first knot (tau, from the start of the run).
        dt: knot spacing (tau), positive.
    """

    base: object
    ln_factor: jnp.ndarray
    t0: jnp.ndarray
    dt: jnp.ndarray

    def log_factor(self, tau):
        """``s(tau)``: ``ln`` of the density factor at time ``tau`` (nondimensional)."""
        n = self.ln_factor.shape[0]
        slopes = jnp.asarray(natural_spline_slope_matrix(n)) @ self.ln_factor  # per knot
        x = (tau - self.t0) / self.dt
        j = jnp.clip(jnp.floor(x), 0, n - 2).astype(jnp.int32)
        a, b, c, d = hermite_weights(jnp.clip(x - j, 0.0, 1.0), 1.0)
        y, m = self.ln_factor, slopes
        return a * y[j] + b * m[j] + c * y[j + 1] + d * m[j + 1]

    def at(self, tau):
        """The base law at ``tau`` with its density times ``exp(s(tau))``: [`Scaled`][satdrag_jax.atmosphere.laws.Scaled]."""
        return Scaled(self.base.at(tau), self.log_factor(tau))
