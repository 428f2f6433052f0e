"""NRLMSIS at geodetic heights: the law read above the WGS-84 ellipsoid, point by point.

NRLMSIS's altitude is geodetic. The models read an msis law at the height above the
ellipsoid of each point of the orbit, its latitude from the inclination and the argument of
latitude ([`Geodetic`][satdrag_jax.atmosphere.laws.Geodetic]). These tests check the geometry
against an exact conversion, the averaged rates against the mean of the exact ones, and the
orbit-mean density against pymsis itself along SGP4 orbits at 42 and 97 deg.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from satdrag_jax.atmosphere.laws import Exponential, Geodetic, TabulatedLogSpline, geodetic
from satdrag_jax.constants import R_E_KM, WGS84_FLATTENING
from satdrag_jax.dynamics import averaged as avg
from satdrag_jax.dynamics import exact
from satdrag_jax.dynamics.exact import Forces

F = WGS84_FLATTENING
E2 = F * (2.0 - F)


def geodetic_of(x, y, z):
    """Exact geodetic latitude (rad) and height (km) of Earth-fixed points (km): Bowring's
    iteration to convergence."""
    p = np.hypot(x, y)
    lat = np.arctan2(z, p * (1.0 - E2))
    for _ in range(10):
        n = R_E_KM / np.sqrt(1.0 - E2 * np.sin(lat) ** 2)
        h = p * np.cos(lat) + z * np.sin(lat) - R_E_KM ** 2 / n
        lat = np.arctan2(z, p * (1.0 - E2 * n / (n + h)))
    n = R_E_KM / np.sqrt(1.0 - E2 * np.sin(lat) ** 2)
    return lat, p * np.cos(lat) + z * np.sin(lat) - R_E_KM ** 2 / n


def test_the_height_above_the_ellipsoid_is_the_exact_one():
    # The second-order formula's error is O(f^3 R) = 2.4e-4 km.
    r1 = 6520.0
    law = geodetic(Exponential(h=20.0 / r1), r1)
    alt = np.array([80.0, 150.0, 300.0, 600.0, 1000.0])
    phi = np.radians(np.linspace(-90.0, 90.0, 37))
    r, ph = np.meshgrid(R_E_KM + alt, phi)
    _, h_exact = geodetic_of(r * np.cos(ph), 0.0 * r, r * np.sin(ph))
    h = np.asarray(law.effective_radius(jnp.asarray(r / r1), jnp.sin(jnp.asarray(ph)))) * r1 - R_E_KM
    assert np.max(np.abs(h - h_exact)) < F ** 3 * R_E_KM
    # the pole reads R f = 21.4 km higher than the equator
    assert abs(h[-1, 0] - alt[0] - R_E_KM * F) < 1e-3


def _trapezoid_mean(y, law, forces, n=4096):
    """The mean in tau over one revolution of the exact rates by the trapezoid rule in the
    true anomaly (periodic and analytic: spectrally accurate)."""
    e = float(jnp.hypot(y[exact.K], y[exact.Q]))
    sigma = float(jnp.arctan2(y[exact.Q], y[exact.K]))
    th = jnp.linspace(0.0, 2.0 * jnp.pi, n, endpoint=False)
    f = jax.vmap(lambda t: exact.rates_tau(sigma + t, y, forces, law, lateral=True))(th)
    wgt = (1.0 - e * e) ** 1.5 / (1.0 + e * jnp.cos(th)) ** 2
    return np.asarray(jnp.mean(f * wgt[:, None], axis=0))


@pytest.mark.parametrize("e, inc_deg, omega_deg", [(0.001, 97.0, 30.0), (0.05, 42.0, 75.0),
                                                  (0.2, 63.4, 120.0)])
def test_the_averaged_rates_are_the_mean_of_the_exact_ones_on_the_ellipsoid(e, inc_deg, omega_deg):
    r1 = 6600.0
    law = geodetic(Exponential(h=30.0 / r1), r1)
    sigma = np.radians(omega_deg)
    # delta = omega - sigma = 0: the line of apsides is the argument of perigee
    y = jnp.array([1.0 * (1 + e), e * np.cos(sigma), e * np.sin(sigma), 0.0,
                   np.radians(inc_deg), 0.3, 0.0])
    forces = Forces(jnp.asarray(1e-4), jnp.asarray(1.0), jnp.asarray(0.0), jnp.asarray(0.0))
    got = np.asarray(avg.rates(y, forces, forces, law, 40.0, True, 48))
    want = _trapezoid_mean(y, law, forces)
    for j in (exact.P, exact.K, exact.Q):
        assert abs(got[j] - want[j]) <= 1e-9 * np.max(np.abs(want[:3]))
    # and the ellipsoid matters: the spherical law's rates differ by far more
    sph = np.asarray(avg.rates(y, forces, forces, law.law, 40.0, True, 48))
    assert abs(sph[exact.P] / got[exact.P] - 1.0) > 0.05


def test_an_equatorial_orbit_reads_the_sphere():
    r1 = 6600.0
    base = Exponential(h=30.0 / r1)
    y = jnp.array([1.01, 0.01, 0.0, 0.0, 0.0, 0.0, 0.0])
    forces = Forces(jnp.asarray(1e-4), jnp.asarray(1.0), jnp.asarray(0.0), jnp.asarray(0.0))
    a = np.asarray(avg.rates(y, forces, forces, geodetic(base, r1), 40.0, False, 16))
    b = np.asarray(avg.rates(y, forces, forces, base, 40.0, False, 16))
    np.testing.assert_allclose(a, b, rtol=1e-14, atol=0.0)


# --- against pymsis along SGP4 orbits ------------------------------------------------------

def _gmst(jd):
    """Greenwich mean sidereal time, rad (IAU 1982, enough for the local time of a point)."""
    d = jd - 2451545.0
    return np.radians((280.46061837 + 360.98564736629 * d) % 360.0)


def _orbit_day(inc_deg, hp_km, when="2013-06-01"):
    """One day of an SGP4 orbit (perigee ``hp_km``, e = 0.001) every 20 s: TEME positions
    (km) and the Julian dates."""
    from sgp4.api import WGS72, Satrec, jday

    y, m, d = (int(v) for v in when.split("-"))
    jd0, fr0 = jday(y, m, d, 0, 0, 0.0)
    e = 0.001
    a = (R_E_KM + hp_km) / (1.0 - e)
    n = np.sqrt(398600.4418 / a ** 3) * 60.0  # rad/min
    sat = Satrec()
    sat.sgp4init(WGS72, "i", 1, jd0 + fr0 - 2433281.5, 0.0, 0.0, 0.0, e, np.radians(90.0),
                 np.radians(inc_deg), 0.0, n, np.radians(40.0))
    fr = fr0 + np.arange(0.0, 1.0, 20.0 / 86400.0)
    err, r, _ = sat.sgp4_array(np.full(fr.shape, jd0), fr)
    assert not err.any()
    return r, jd0 + fr


@pytest.mark.parametrize("inc_deg, hp", [(42.0, 130.0), (42.0, 260.0), (97.0, 130.0),
                                        (97.0, 260.0)])
def test_the_orbit_mean_density_is_pymsis_along_an_sgp4_orbit(inc_deg, hp):
    pymsis = pytest.importorskip("pymsis")
    pytest.importorskip("sgp4")
    from satdrag_jax.atmosphere.msis import msis_table

    activity = (120.0, 120.0, 10.0)
    r, jd = _orbit_day(inc_deg, hp)
    theta = _gmst(jd)
    # TEME to Earth-fixed: the rotation by GMST (polar motion and the equation of the
    # equinoxes move a point by metres)
    x = np.cos(theta) * r[:, 0] + np.sin(theta) * r[:, 1]
    yy = -np.sin(theta) * r[:, 0] + np.cos(theta) * r[:, 1]
    z = r[:, 2]
    lat, h = geodetic_of(x, yy, z)
    lon = np.degrees(np.arctan2(yy, x))
    dates = np.datetime64("2013-06-01T00:00") + ((jd - jd[0]) * 86400e6).astype("timedelta64[us]")
    f107, f107a, ap = activity
    rho = pymsis.calculate(dates, lon, np.degrees(lat), h, np.full(h.shape, f107),
                           np.full(h.shape, f107a), np.full((h.size, 7), ap), version=2.1)
    rho_msis = np.asarray(rho[..., pymsis.Variable.MASS_DENSITY]).reshape(-1)
    table = msis_table(f107, f107a, ap, 152)
    r1 = R_E_KM + hp
    # the global-mean profile in kg/m^3 against radius over r1, read on the ellipsoid
    law = TabulatedLogSpline(jnp.asarray((R_E_KM + table.alt_km) / r1), jnp.asarray(table.ln_rho),
                             jnp.asarray(table.slope_per_km * r1))
    rad = np.linalg.norm(r, axis=1)
    sin_lat = z / rad  # geocentric
    read = jax.vmap(Geodetic(law, jnp.asarray(R_E_KM / r1)).effective_radius)(
        jnp.asarray(rad / r1), jnp.asarray(sin_lat))
    ratio_geo = np.mean(np.asarray(law.density(read))) / rho_msis.mean()
    ratio_sph = np.mean(np.asarray(law.density(jnp.asarray(rad / r1)))) / rho_msis.mean()
    # A global mean misses one day's latitude and local-time structure by a few percent (at
    # most 6 % in a study of nine re-entries; 0.97-1.04 measured here at 130-400 km); read
    # above the sphere it is 12-120 % too dense, more the lower and the more inclined.
    assert abs(np.log(ratio_geo)) < 0.06, (ratio_geo, ratio_sph)
    assert np.log(ratio_sph) > np.log(ratio_geo) + 0.1
