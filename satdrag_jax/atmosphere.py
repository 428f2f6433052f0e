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
cost, nothing traced); :class:`ActivityLogSpline` (NRLMSIS driven by the solar-flux history)
returns the :class:`TabulatedLogSpline` of that moment; :class:`FactorHistory` (any law
times a smooth factor of time, fitted to a decay by :func:`satdrag_jax.fit.fit`) returns the
law of that moment, :class:`Scaled`.

The jittable laws do not validate their parameters (the scenario file and
:func:`log_spline_table` do): a non-positive ``h`` or a table whose density does not fall
with height gives meaningless or non-finite values, not an error.

The laws: :class:`Exponential` (isothermal, eq. (1.3)), :class:`PiecewiseExponential` (a
standard table, ``ln rho`` piecewise linear), :class:`TabulatedLogSpline` (``ln rho`` a
cubic spline, here the global-mean NRLMSIS 2.1 profile of :func:`msis_table`, tabulated once
per solar and geomagnetic activity with the optional package ``pymsis``) and
:class:`ActivityLogSpline` (that profile tabulated over the 81-day mean solar flux too, and
driven by its history, :func:`flux_history`, optionally times the response to the daily Ap,
:func:`ap_log_factor_history`); any of them times a density factor in time,
:class:`FactorHistory`.
"""

from __future__ import annotations

import functools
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
        """:data:`STANDARD_TABLE` normalised at ``r1`` (traceable in ``r1_km``).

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
    differentiable) in ``r``; with the slopes of :func:`spline_slopes` (the clamped cubic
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
        (:func:`log_spline_table` checks it). The step leaves an error quadratic in the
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
    """A :class:`LogDensityTable` from node values, with the clamped spline's slopes.

    Args:
        alt_km: node altitudes above ``R_E``, km, increasing.
        ln_rho: ``ln`` of the density at the nodes, ``rho`` in kg/m^3.

    Raises:
        ValueError: with fewer than 4 nodes, if the nodes do not increase, or the spline's
            ``ln rho`` is not strictly decreasing on every interval (Fritsch-Carlson: its node
            slopes ``m`` and secant ``d`` satisfy ``m < 0`` and ``(m_j / d)^2 + (m_{j+1} /
            d)^2 <= 9``), which :meth:`TabulatedLogSpline.cutoff_radius` needs.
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

#: Activity used by ``atmosphere.model = "msis"`` when neither the scenario nor a date gives
#: it: moderate (mid-cycle) activity, F10.7 = F10.7a = 150 sfu and Ap = 15.
MSIS_DEFAULT_ACTIVITY = {"f107": 150.0, "f107a": 150.0, "ap": 15.0}
#: Latitudes of the global average: Gauss-Legendre nodes in ``sin(latitude)`` (area weights).
#: 16 would give the mean to 2e-5 (against 48 x 48 points); 64 average down pymsis's
#: single-precision noise, which is independent between latitudes (see msis_node_altitudes).
MSIS_LATITUDES = 64
#: Longitudes (local times) of the global average at 00 UT: every 3 h of local time (the
#: diurnal, semidiurnal and terdiurnal tides; measured within 5e-6 of 48 local times).
MSIS_LONGITUDES = 8
#: Days of the year averaged when no date is given: a quarter-year apart (1 Jan, 2 Apr,
#: 2 Jul, 1 Oct), exact for the annual and semiannual terms alone (measured: within 0.6 % of
#: the mean over all 365 days at 100-1500 km, against +20 % for a single equinox day).
MSIS_ANNUAL_DAYS = (1, 92, 183, 274)


def msis_node_altitudes():
    """Table nodes, km above ``R_E``: 80-130 by 0.25, -200 by 0.625, -300 by 2.5, -2000 by 10.

    The spacing follows a convergence study: the clamped spline on a uniform spacing ``dz``
    against :func:`msis_global_mean` itself (the same average, annual mean, moderate activity)
    at 3000 random altitudes (float32-exact, as pymsis reads them), max relative error of rho
    by altitude band:

    ========  ========  ========  ========  ========  ========  ========  ========
    dz (km)   80-100    100-130   130-150   150-200   200-300   300-600   600-2000
    ========  ========  ========  ========  ========  ========  ========  ========
    10        5.9e-3    8.4e-3    1.9e-4    2.7e-5    3.0e-6    2.4e-7    2.6e-7
    5         2.2e-3    5.0e-4    2.4e-5    2.6e-6    2.1e-7    2.4e-7    2.7e-7
    2.5       7.4e-5    8.9e-5    2.4e-6    2.7e-7    2.1e-7    2.8e-7    2.5e-7
    1.25      1.8e-5    1.0e-5    6.2e-7    1.7e-7    1.8e-7    2.3e-7    3.0e-7
    0.625     1.1e-6    9.0e-7    2.1e-7    1.6e-7    1.9e-7    2.3e-7    3.0e-7
    0.3125    6.2e-7    6.8e-7    1.9e-7    1.7e-7    1.7e-7    1.9e-7    2.8e-7
    chosen    7.4e-7    5.4e-7    2.2e-7    1.6e-7    2.3e-7    2.9e-7    2.6e-7
    ========  ========  ========  ========  ========  ========  ========  ========

    Where the profile is smooth the error falls as ``dz^4`` down to a floor of 2e-7 to 7e-7:
    pymsis computes in single precision, and its output carries white noise in altitude
    (about 1e-6 rms at one point, correlated across longitude but not across latitude: the
    64-latitude average brings it to 1e-7 to 3e-7 rms), which no table spacing removes.
    Below 130 km the short structure of the lower thermosphere (NRLMSIS 2's B-spline
    temperature profile, smeared over latitude by the geopotential) needs 0.25 km, and the
    error falls only about as ``dz^3``. The test ``tests/test_msis.py`` checks 1e-6.
    """
    import numpy as np

    bands = ((80.0, 130.0, 0.25), (130.0, 200.0, 0.625), (200.0, 300.0, 2.5), (300.0, 2000.0, 10.0))
    parts = [np.arange(lo, hi, step) for lo, hi, step in bands]
    # Every node is a multiple of 0.25 km, exact in the float32 that pymsis computes in.
    return np.concatenate(parts + [np.array([bands[-1][1]])])


def msis_global_mean(alt_km, f107, f107a, ap, day_of_year=None):
    """NRLMSIS 2.1 total mass density averaged over the globe, kg/m^3, at altitudes ``alt_km``.

    Why a global mean: the models see the density as a function of the radius alone (the
    paper's spherically symmetric atmosphere), so the latitude, local time and season of each
    perigee pass are averaged out. A mean over the orbit's latitude band would depend on the
    inclination and on the line of apsides, which drift during a run, and would make the
    inclination a compile-time constant (one table per value, no gradient in ``orbit.i0_deg``);
    the diurnal bulge and the seasons move the density by +-20 % to 30 % about this mean, an
    uncertainty of the same order as NRLMSIS's own.

    The average is over area (:data:`MSIS_LATITUDES` Gauss-Legendre latitudes in ``sin``
    latitude) and local time (:data:`MSIS_LONGITUDES` longitudes at 00 UT), on one day of the
    year, or over :data:`MSIS_ANNUAL_DAYS` when ``day_of_year`` is ``None``. Altitudes are
    geodetic in NRLMSIS; here they are read as heights above a sphere of radius ``R_E``.

    Args:
        alt_km: altitudes, km (1-D).
        f107: daily F10.7 of the previous day, sfu (1e-22 W m^-2 Hz^-1).
        f107a: 81-day mean F10.7 centred on the day, sfu.
        ap: daily geomagnetic Ap index (units of 2 nT).
        day_of_year: 1-366, or ``None`` for the annual mean.

    Returns:
        The mean density at each altitude, kg/m^3, shape ``(len(alt_km),)`` (NumPy float64).

    Raises:
        ImportError: if the optional package ``pymsis`` is not installed.
    """
    import numpy as np

    try:
        import pymsis
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise ImportError(
            "the msis atmosphere needs the optional package pymsis: pip install 'satdrag_jax[msis]'"
        ) from exc
    alt = np.atleast_1d(np.asarray(alt_km, dtype=np.float64))
    x, w = np.polynomial.legendre.leggauss(MSIS_LATITUDES)
    lat = np.degrees(np.arcsin(x))
    lon = np.arange(MSIS_LONGITUDES) * (360.0 / MSIS_LONGITUDES)
    days = MSIS_ANNUAL_DAYS if day_of_year is None else (int(day_of_year),)
    total = np.zeros(alt.size)
    for day in days:
        date = np.datetime64("2001-01-01T00:00") + np.timedelta64(day - 1, "D")  # not a leap year
        out = pymsis.calculate(date, lon, lat, alt, f107, f107a, [[ap] * 7], version=2.1)
        rho = out[0, :, :, :, pymsis.Variable.MASS_DENSITY].astype(np.float64)  # (lon, lat, alt)
        total += np.einsum("ijk,j->k", rho, 0.5 * w) / lon.size
    return total / len(days)


@functools.lru_cache(maxsize=32)
def msis_table(f107: float, f107a: float, ap: float, day_of_year: int | None = None) -> LogDensityTable:
    """The global-mean NRLMSIS 2.1 profile of :func:`msis_global_mean` at :func:`msis_node_altitudes`.

    Computed once per activity (cached): about 0.25 s of pymsis per day averaged.

    Args:
        f107, f107a, ap, day_of_year: as for :func:`msis_global_mean` (sfu, sfu, Ap, 1-366 or
            ``None``).

    Returns:
        A :class:`LogDensityTable`: altitudes in km, ``ln rho`` with ``rho`` in kg/m^3.

    Raises:
        ImportError: if the optional package ``pymsis`` is not installed.
        ValueError: if the tabulated profile is not strictly decreasing
            (:func:`log_spline_table`).
    """
    import numpy as np

    alt = msis_node_altitudes()
    return log_spline_table(alt, np.log(msis_global_mean(alt, f107, f107a, ap, day_of_year)))


@functools.lru_cache(maxsize=1)
def _space_weather():
    import csv
    from importlib import resources

    text = (resources.files("satdrag_jax") / "data" / "space_weather.csv").read_text()
    rows = sorted(csv.DictReader(text.splitlines()), key=lambda row: row["date"])
    return [row["date"] for row in rows], rows


def space_weather_activity(date: str) -> dict[str, float | None]:
    """F10.7 (of the day before), its 81-day mean and Ap on ``date`` from the packaged file.

    Reads ``satdrag_jax/data/space_weather.csv`` (CelesTrak SW-All: observed to 2023-05-15,
    then daily and monthly forecasts). NRLMSIS takes the F10.7 of the previous day and the
    81-day mean and daily Ap of the day itself; a day without its own row (in the monthly
    forecast) takes the latest row before it. A missing value (Ap in the monthly forecast) is ``None``.

    Args:
        date: ISO date ``YYYY-MM-DD``.

    Returns:
        ``{"f107": ..., "f107a": ..., "ap": ...}``, sfu and Ap.

    Raises:
        ValueError: for a malformed date or one outside the file.
    """
    import bisect
    import datetime

    day = datetime.date.fromisoformat(date)
    dates, rows = _space_weather()
    last = datetime.date.fromisoformat(dates[-1])
    end = datetime.date(last.year + (last.month == 12), last.month % 12 + 1, 1)  # its month

    def row(d):
        # The latest row on or before d: a monthly row holds for its whole month.
        j = bisect.bisect_right(dates, d.isoformat()) - 1
        if j < 0 or d >= end:
            raise ValueError(f"no space weather on {d.isoformat()}; the file covers {dates[0]} "
                             f"to {(end - datetime.timedelta(days=1)).isoformat()}")
        return rows[j]

    def num(text):
        return float(text) if text.strip() else None

    today, before = row(day), row(day - datetime.timedelta(days=1))
    return {"f107": num(before["f107_obs"]), "f107a": num(today["f107_obs_center81"]),
            "ap": num(today["ap_avg"])}


# --- NRLMSIS driven by the solar-flux history ----------------------------------------------

#: Nodes of the activity grid per doubling of the 81-day mean flux F10.7a: the grid is
#: uniform in ``ln F10.7a``, on the lattice ``MSIS_FLUX_REFERENCE * 2**(k / 4)`` (so tables are
#: shared between runs). Convergence study (clamped cubic spline in ``ln F`` at every altitude
#: node, against the same global mean at F = 62.5-247.5 sfu by 5 sfu, 16 latitudes, max relative
#: error of rho): 4 per doubling 1.1e-4 below 400 km, 7.9e-4 at 400-2000 km; 6 per doubling
#: 4.3e-5 and 3.5e-4; 8 per doubling 1.5e-5 and 1.0e-4 (uniform in F10.7a itself, 11 sfu apart,
#: 1.4e-4 overall, mostly at low flux: ln rho is far more curved in F there than in ln F). 4 is
#: far inside the +-20-30 % by which the global mean misses any one perigee pass, and each
#: node costs a pymsis table (about 2.7 s).
MSIS_FLUX_NODES_PER_DOUBLING = 4
MSIS_FLUX_REFERENCE = 100.0


def msis_flux_nodes(f_min: float, f_max: float) -> tuple[float, ...]:
    """The lattice fluxes (sfu) whose span covers ``[f_min, f_max]``, at least 4 of them."""
    import math

    du = math.log(2.0) / MSIS_FLUX_NODES_PER_DOUBLING
    lo = math.floor(math.log(f_min / MSIS_FLUX_REFERENCE) / du + 1e-9)
    hi = math.ceil(math.log(f_max / MSIS_FLUX_REFERENCE) / du - 1e-9)
    while hi - lo < 3:  # the clamped spline's end slopes need four nodes
        lo, hi = lo - 1, hi + (hi - lo < 2)
    return tuple(float(MSIS_FLUX_REFERENCE * 2.0 ** (k / MSIS_FLUX_NODES_PER_DOUBLING))
                 for k in range(lo, hi + 1))


class ActivityTable(NamedTuple):
    """The global-mean profile tabulated in altitude and in ``u = ln F10.7a`` (NumPy, read-only).

    Attributes:
        alt_km: node altitudes above ``R_E``, km, ``(n,)`` (:func:`msis_node_altitudes`).
        flux: node fluxes F10.7a, sfu, ``(m,)``, uniform in ``ln``.
        ln_rho: ``ln rho`` (kg/m^3) at each flux and altitude, ``(m, n)``.
        slope_per_km: ``d ln rho / dh`` per km, ``(m, n)`` (the clamped spline in altitude).
        ln_rho_du, slope_du: their derivatives in ``u = ln F10.7a``, ``(m, n)`` (the clamped
            spline in ``u`` at each altitude node).
    """

    alt_km: object
    flux: object
    ln_rho: object
    slope_per_km: object
    ln_rho_du: object
    slope_du: object


@functools.lru_cache(maxsize=8)
def msis_activity_table(flux: tuple[float, ...], ap: float) -> ActivityTable:
    """:func:`msis_table` at each flux of ``flux`` (F10.7 = F10.7a, Ap fixed, annual mean).

    Args:
        flux: node fluxes, sfu, uniform in ``ln`` (:func:`msis_flux_nodes`), at least 4.
        ap: the daily Ap of every profile.

    Returns:
        An :class:`ActivityTable`.

    Raises:
        ImportError: if the optional package ``pymsis`` is not installed.
        ValueError: fewer than 4 fluxes, fluxes not uniform in ``ln``, or a profile that does
            not decrease with height.
    """
    import numpy as np

    f = np.asarray(flux, dtype=np.float64)
    u = np.log(f)
    if f.size < 4 or np.any(np.diff(u) <= 0.0) or np.ptp(np.diff(u)) > 1e-9 * np.diff(u)[0]:
        raise ValueError(f"activity table: fluxes {flux!r} must be 4 or more, uniform in ln F")
    tables = [msis_table(x, x, float(ap), None) for x in f]
    ln_rho = np.stack([t.ln_rho for t in tables])
    slope = np.stack([t.slope_per_km for t in tables])
    ln_rho_du = np.stack([spline_slopes(u, col) for col in ln_rho.T], axis=1)
    slope_du = np.stack([spline_slopes(u, col) for col in slope.T], axis=1)
    out = ActivityTable(tables[0].alt_km, f, ln_rho, slope, ln_rho_du, slope_du)
    for arr in out[1:]:
        arr.setflags(write=False)
    return out


def _hermite_weights(t, h):
    """Cubic Hermite basis ``(h00, h10 h, h01, h11 h)`` at ``t`` in ``[0, 1]``, spacing ``h``."""
    t2 = t * t
    t3 = t2 * t
    return 2.0 * t3 - 3.0 * t2 + 1.0, (t3 - 2.0 * t2 + t) * h, 3.0 * t2 - 2.0 * t3, (t3 - t2) * h


class ActivityLogSpline(NamedTuple):
    """NRLMSIS driven by the solar flux: ``ln rho`` a spline in ``r`` and in ``ln F10.7a``.

    At time ``tau`` the 81-day mean flux ``F(tau)`` is read from a daily history (linear in
    time between day centres); each node's ``ln rho`` and ``d ln rho / dr`` are then cubic
    Hermite interpolants in ``u = ln F`` of the tabulated ones, and :meth:`at` returns the
    :class:`TabulatedLogSpline` through them. So at a tabulated flux the law is that flux's
    static profile exactly; between fluxes it is smooth in ``r``, ``F`` and ``tau``. A flux
    outside the grid is clamped to its ends (the grid covers the history it is built for).
    Densities are over ``rho(r1)`` at the start (``tau = 0``), radii over ``r1``.

    ``flux_exponent`` ``beta`` multiplies the density at every height by ``(F(tau) /
    F(0))**beta``: a correction to NRLMSIS's response to the flux (0: NRLMSIS's own), which a
    fit can adjust (it is 1 at the start, so ``rho1`` does not depend on it);
    ``flux_curvature`` ``gamma`` adds its second order, the factor ``exp(gamma ln(F(tau) /
    F(0))**2)``: with both, the correction ``(F / F(0))**(beta + gamma ln(F / F(0)))`` has the
    local exponent ``beta + 2 gamma ln(F / F(0))``, a response to the flux that may flatten at
    high flux and steepen at low flux (``gamma < 0``) where F10.7 is an imperfect proxy of the
    solar EUV that heats the thermosphere. A daily factor
    ``exp(ln_factor_nodes)`` at every height (linear in time like the flux) carries NRLMSIS's
    response to the daily geomagnetic Ap (:func:`ap_log_factor_history`).

    Attributes:
        r_nodes: node radii over ``r1``, ``(n,)``.
        ln_rho: ``ln(rho / rho1)`` at the grid fluxes, ``(m, n)``.
        slope: ``d ln rho / dr`` (``r`` in units of ``r1``), ``(m, n)``.
        ln_rho_du, slope_du: their derivatives in ``u = ln F10.7a``, ``(m, n)``.
        u0: ``ln`` of the first grid flux (sfu). du: the grid's spacing in ``u``.
        flux_nodes: F10.7a (sfu) at the day centres ``t0 + j dt``, ``(k,)``.
        t0: time (tau) of the first day centre. dt: one day in tau.
        flux_exponent: ``beta`` above, nondimensional.
        u_start: ``ln F(0)`` (sfu), where the correction is 1.
        flux_curvature: ``gamma`` above, nondimensional.
        ln_factor_nodes: ``ln`` of a density factor at every height on the same day centres
            as ``flux_nodes``, ``(k,)`` (linear in time between them), or the scalar 0 (none):
            the geomagnetic response of :func:`ap_log_factor_history`.
    """

    r_nodes: jnp.ndarray
    ln_rho: jnp.ndarray
    slope: jnp.ndarray
    ln_rho_du: jnp.ndarray
    slope_du: jnp.ndarray
    u0: jnp.ndarray
    du: jnp.ndarray
    flux_nodes: jnp.ndarray
    t0: jnp.ndarray
    dt: jnp.ndarray
    flux_exponent: jnp.ndarray = 0.0
    u_start: jnp.ndarray = 0.0
    ln_factor_nodes: jnp.ndarray = 0.0
    flux_curvature: jnp.ndarray = 0.0

    @classmethod
    def from_table(cls, table: ActivityTable, flux_days, r1_km, start_days=0.0,
                   flux_exponent=0.0, ln_factor_days=None, flux_curvature=0.0,
                   reference_days=None):
        """The law for a daily flux history, normalised at ``r1`` at the reference time.

        Traceable in ``r1_km``, ``start_days``, ``flux_exponent``, ``flux_curvature`` and
        ``reference_days``.

        Args:
            table: the :class:`ActivityTable` (its fluxes must cover the history's).
            flux_days: F10.7a, sfu, of consecutive days, ``(k,)``, ``k >= 2``; day ``j``'s value
                holds at its centre, ``j + 0.5`` days after 00:00 UT of day 0.
            r1_km: the drag radius, km.
            start_days: the run starts this many days after 00:00 UT of day 0.
            flux_exponent: ``beta``, the correction ``(F / F(0))**beta`` to the density.
            ln_factor_days: ``ln`` of a density factor on the same days as ``flux_days``,
                ``(k,)`` (:func:`ap_log_factor_history`), or ``None`` (none).
            flux_curvature: ``gamma``, the factor ``exp(gamma ln(F / F(0))**2)``.
            reference_days: the time, days after 00:00 UT of day 0, at which the density is
                normalised and the flux corrections are 1 (``F(0)`` above is the flux then);
                ``None``: the start. A run started later in the same history (a prediction
                from the last observation) keeps the density of the run it continues by
                keeping the reference.

        Returns:
            ``(law, ln_rho1)``: the law, and ``ln`` of ``rho(r1)`` (kg/m^3) at the reference time.
        """
        from .constants import HOURS_PER_DAY, R_E_KM, hours_to_tau

        day = hours_to_tau(HOURS_PER_DAY, r1_km)
        u = jnp.log(jnp.asarray(table.flux))
        law = cls(
            r_nodes=(R_E_KM + jnp.asarray(table.alt_km)) / r1_km,
            ln_rho=jnp.asarray(table.ln_rho),
            slope=jnp.asarray(table.slope_per_km) * r1_km,
            ln_rho_du=jnp.asarray(table.ln_rho_du),
            slope_du=jnp.asarray(table.slope_du) * r1_km,
            u0=u[0], du=u[1] - u[0],
            flux_nodes=jnp.asarray(flux_days, dtype=jnp.float64),
            t0=(0.5 - start_days) * day, dt=day,
            flux_exponent=jnp.asarray(flux_exponent, dtype=jnp.float64),
            flux_curvature=jnp.asarray(flux_curvature, dtype=jnp.float64),
        )
        if ln_factor_days is not None:
            factor = jnp.asarray(ln_factor_days, dtype=jnp.float64)
            if factor.shape != law.flux_nodes.shape:
                raise ValueError(f"ln_factor_days: shape {factor.shape}, the flux history's is "
                                 f"{law.flux_nodes.shape}")
            law = law._replace(ln_factor_nodes=factor)
        tau_ref = 0.0 if reference_days is None else (reference_days - start_days) * day
        law = law._replace(u_start=jnp.log(law.flux(tau_ref)))
        # A constant shift of every node value commutes with the interpolation in u (the
        # Hermite basis sums to one, the u-slopes of a constant vanish): normalise once.
        ln_rho1 = law.at(tau_ref).ln_density(1.0)
        return law._replace(ln_rho=law.ln_rho - ln_rho1), ln_rho1

    def _daily(self, nodes, tau):
        """A daily series at ``tau``: linear between day centres, held beyond the ends."""
        x = (tau - self.t0) / self.dt
        n = self.flux_nodes.shape[0]
        j = jnp.clip(jnp.floor(x), 0, n - 2).astype(jnp.int32)
        w = jnp.clip(x - j, 0.0, 1.0)
        return nodes[j] + w * (nodes[j + 1] - nodes[j])

    def flux(self, tau):
        """F10.7a (sfu) at time ``tau``: linear between day centres, held beyond the ends."""
        return self._daily(self.flux_nodes, tau)

    def log_factor(self, tau):
        """``ln`` of the daily density factor at ``tau`` (``ln_factor_nodes``; 0 if none)."""
        if jnp.ndim(self.ln_factor_nodes) == 0:  # static: no factor given
            return jnp.zeros_like(jnp.asarray(tau, dtype=jnp.float64)) + self.ln_factor_nodes
        return self._daily(self.ln_factor_nodes, tau)

    def at(self, tau):
        """The :class:`TabulatedLogSpline` at time ``tau`` (flux :meth:`flux`)."""
        u = jnp.log(self.flux(tau))
        s = (u - self.u0) / self.du
        m = self.ln_rho.shape[0]
        i = jnp.clip(jnp.floor(s), 0, m - 2).astype(jnp.int32)
        a, b, c, d = _hermite_weights(jnp.clip(s - i, 0.0, 1.0), self.du)

        def interp(v, v_du):
            return a * v[i] + b * v_du[i] + c * v[i + 1] + d * v_du[i + 1]

        # ln of (F / F(0))^(beta + gamma ln(F / F(0))), and the geomagnetic factor (if any).
        du = u - self.u_start
        correction = (self.flux_exponent + self.flux_curvature * du) * du + self.log_factor(tau)
        return TabulatedLogSpline(self.r_nodes, interp(self.ln_rho, self.ln_rho_du) + correction,
                                  interp(self.slope, self.slope_du))


@functools.lru_cache(maxsize=8)
def flux_history(date: str):
    """Daily 81-day mean F10.7 (sfu) from ``date`` to the end of the packaged space-weather file.

    The file's ``f107_obs_center81`` (observed to 2023-05-15, then the forecast made then:
    daily, later monthly) at each day from ``date`` on, read at the day's centre; the
    monthly rows (dated the first of their month) are interpolated linearly in time between
    them, and the last row's value holds to the end of its month.

    Args:
        date: ISO date ``YYYY-MM-DD``, day 0 of the history.

    Returns:
        A read-only NumPy array, one value per day from ``date``.

    Raises:
        ValueError: for a malformed date, or one outside the file.
    """
    import datetime

    import numpy as np

    dates, rows = _space_weather()
    day0 = datetime.date.fromisoformat(date)
    first = datetime.date.fromisoformat(dates[0])
    last = datetime.date.fromisoformat(dates[-1])
    end = datetime.date(last.year + (last.month == 12), last.month % 12 + 1, 1)
    if not first <= day0 < end:
        raise ValueError(f"no space weather on {date}; the file covers {dates[0]} to "
                         f"{(end - datetime.timedelta(days=1)).isoformat()}")
    known = [(datetime.date.fromisoformat(d).toordinal(), float(r["f107_obs_center81"]))
             for d, r in zip(dates, rows) if r["f107_obs_center81"].strip()]
    t = np.array([k[0] for k in known] + [end.toordinal() - 1], dtype=np.float64)
    f = np.array([k[1] for k in known] + [known[-1][1]])
    days = np.arange(day0.toordinal(), end.toordinal(), dtype=np.float64)
    out = np.interp(days, t, f)
    out.setflags(write=False)
    return out


#: Reference altitude (km) at which :func:`ap_log_factor_history` takes NRLMSIS's response to
#: the daily Ap, applied at every height: the perigee region of a decaying satellite. The
#: response depends weakly on height: at F10.7a = 75 sfu a daily Ap of 4 instead of 10 lowers the
#: global mean by 4.6 % at 180 km, 5.6 % at 200 km and 6.6 % at 220 km (measured, 16 latitudes).
MSIS_AP_REFERENCE_KM = 200.0
#: Window (days) of the centred running mean of the daily density response to Ap.
MSIS_AP_WINDOW_DAYS = 81
#: Latitudes (Gauss-Legendre in sin latitude) of the global mean of the Ap response: a ratio of
#: two global means at one altitude, 16 latitudes give each mean to 2e-5 (msis_global_mean).
MSIS_AP_LATITUDES = 16
#: Daily Ap values (units of 2 nT) at which the response is computed, interpolated linearly
#: between them (the file's daily Ap are whole numbers, 0-280 over 1957-2023).
MSIS_AP_GRID = tuple(float(a) for a in list(range(20)) + list(range(20, 50, 2))
                     + list(range(50, 100, 5)) + list(range(100, 401, 10)))


def _daily_ap(first, n_days):
    """The file's daily Ap on ``n_days`` days from the ordinal ``first`` (NaN where none)."""
    import datetime

    import numpy as np

    dates, rows = _space_weather()
    out = np.full(n_days, np.nan)
    for d, r in zip(dates, rows):
        k = datetime.date.fromisoformat(d).toordinal() - first
        if 0 <= k < n_days and r["ap_avg"].strip() and r["type"] in ("OBS", "INT", "PRD"):
            out[k] = float(r["ap_avg"])
    return out


@functools.lru_cache(maxsize=8)
def ap_log_factor_history(date: str, ap: float):
    """Daily ``ln`` factor of NRLMSIS's density for the file's daily Ap against a fixed ``ap``.

    For each day ``d`` of the flux history (:func:`flux_history`, from ``date`` to the end of
    the file) the ratio ``q(d) = rho(F10.7a(d), Ap(d)) / rho(F10.7a(d), ap)`` of the global,
    annual-mean NRLMSIS 2.1 density at :data:`MSIS_AP_REFERENCE_KM` (daily F10.7 set to the
    81-day mean, as in the profile tables) with the day's own Ap (``ap_avg`` of the packaged
    space-weather file: observed to 2023-05-15, then the daily forecast to 2023-06-29) against
    the fixed ``ap``; days without a daily Ap (the monthly forecast) take ``ap`` (``q = 1``).
    The result is ``ln`` of the centred :data:`MSIS_AP_WINDOW_DAYS`-day running mean of ``q``:
    the mean of the ratio, not the ratio at the mean Ap (NRLMSIS's response to Ap is concave, a
    storm day counts for what it does to the density), and a running mean keeps the integral
    of the factor over time, which is what the decay accumulates, while it leaves the
    averaged model's steps free of day-to-day structure. The factor is applied at every height
    (:class:`ActivityLogSpline`); see :data:`MSIS_AP_REFERENCE_KM` for how the response varies
    with height.

    Args:
        date: ISO date ``YYYY-MM-DD``, day 0 of the history.
        ap: the fixed Ap the profile tables are computed for (``atmosphere.ap``).

    Returns:
        A read-only NumPy array, ``ln`` of the factor on each day of ``flux_history(date)``.

    Raises:
        ImportError: if the optional package ``pymsis`` is not installed.
        ValueError: for a malformed date, or one outside the file.
    """
    import datetime

    import numpy as np

    try:
        import pymsis
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise ImportError(
            "the msis atmosphere needs the optional package pymsis: pip install 'satdrag_jax[msis]'"
        ) from exc
    flux = flux_history(date)
    n, half = flux.size, MSIS_AP_WINDOW_DAYS // 2
    first = datetime.date.fromisoformat(date).toordinal() - half
    daily = _daily_ap(first, n + 2 * half)
    f = np.concatenate([np.full(half, flux[0]), flux, np.full(half, flux[-1])])
    ok = np.isfinite(daily)
    # ln rho on a grid, interpolated linearly in ln F10.7a (the profile tables' lattice fluxes)
    # and in Ap (MSIS_AP_GRID and the fixed ap): the response is smooth in both.
    fluxes = np.array(msis_flux_nodes(float(f.min()), float(f.max())))
    aps = np.union1d(MSIS_AP_GRID, [float(ap)])
    x, w = np.polynomial.legendre.leggauss(MSIS_AP_LATITUDES)
    lat = np.degrees(np.arcsin(x))
    lon = np.arange(MSIS_LONGITUDES) * (360.0 / MSIS_LONGITUDES)
    ln_rho = np.zeros((fluxes.size, aps.size))
    for i, fa in enumerate(fluxes):
        total = np.zeros(aps.size)
        for day in MSIS_ANNUAL_DAYS:  # one call per day of the year: the Ap values as "dates"
            when = np.full(aps.size, np.datetime64("2001-01-01T00:00") + np.timedelta64(day - 1, "D"))
            out = pymsis.calculate(when, lon, lat, np.array([MSIS_AP_REFERENCE_KM]),
                                   np.full(aps.size, fa), np.full(aps.size, fa),
                                   np.repeat(aps[:, None], 7, axis=1), version=2.1)
            rho = out[:, :, :, 0, pymsis.Variable.MASS_DENSITY].astype(np.float64)
            total += np.einsum("dij,j->d", rho, 0.5 * w) / lon.size
        ln_rho[i] = np.log(total / len(MSIS_ANNUAL_DAYS))
    u = np.log(fluxes)

    def ln_density(fa, a):
        s_ = np.clip((np.log(fa) - u[0]) / (u[1] - u[0]), 0.0, u.size - 1.0)
        i = np.minimum(s_.astype(int), u.size - 2)
        t = s_ - i
        j = np.clip(np.searchsorted(aps, a, side="right") - 1, 0, aps.size - 2)
        v = np.clip((a - aps[j]) / (aps[j + 1] - aps[j]), 0.0, 1.0)
        lo = ln_rho[i, j] * (1.0 - v) + ln_rho[i, j + 1] * v
        hi = ln_rho[i + 1, j] * (1.0 - v) + ln_rho[i + 1, j + 1] * v
        return lo * (1.0 - t) + hi * t

    q = np.ones(f.size)
    q[ok] = np.exp(ln_density(f[ok], daily[ok]) - ln_density(f[ok], np.full(int(ok.sum()), float(ap))))
    out = np.log(np.convolve(q, np.ones(MSIS_AP_WINDOW_DAYS) / MSIS_AP_WINDOW_DAYS, mode="valid"))
    out.setflags(write=False)
    return out


# --- A density factor in time ----------------------------------------------------------------


class Scaled(NamedTuple):
    """A static law with its density multiplied by ``exp(ln_factor)`` at every height.

    The scale height and the cutoff radius (which depend on ratios of densities) are the
    law's own. :meth:`FactorHistory.at` returns one of these.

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
    knots ``t0 + k dt`` (:func:`natural_spline_slope_matrix`), held at its end values before the
    first knot and after the last. :meth:`at` returns the base law at ``tau``
    (``base.at(tau)``, so a law that already changes in time, :class:`ActivityLogSpline`, keeps
    doing so) scaled by ``exp(s(tau))``: :class:`Scaled`. Linear in ``ln_factor`` and smooth
    in it and in ``tau`` inside the knots; :func:`satdrag_jax.fit.fit` fits ``ln_factor``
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
        a, b, c, d = _hermite_weights(jnp.clip(x - j, 0.0, 1.0), 1.0)
        y, m = self.ln_factor, slopes
        return a * y[j] + b * m[j] + c * y[j + 1] + d * m[j + 1]

    def at(self, tau):
        """The base law at ``tau`` with its density times ``exp(s(tau))``: :class:`Scaled`."""
        return Scaled(self.base.at(tau), self.log_factor(tau))
