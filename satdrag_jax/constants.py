"""Physical constants and the paper's nondimensional scaling.

The paper (section 1) measures lengths in units of the characteristic drag radius ``r1``
(geocentric, km) and time in ``tau = t * sqrt(mu / r1**3)``. Density is in units of ``rho1``,
the density at ``r1``. These helpers convert between that scaling and kilometres, hours and
days. They are plain functions of arrays, so they trace under ``jit`` and ``grad``.
"""

from __future__ import annotations

import jax.numpy as jnp

MU_KM3_S2 = 398600.4418
"""Earth's gravitational parameter, km^3 / s^2 (WGS-84 / EGM96 value)."""
R_E_KM = 6378.137
"""Earth's equatorial radius, km, used for altitudes (WGS-84)."""
WGS84_FLATTENING = 1.0 / 298.257223563
"""Flattening of the WGS-84 ellipsoid, ``(a - b) / a``: NRLMSIS's heights are above it."""

SECONDS_PER_HOUR = 3600.0
HOURS_PER_DAY = 24.0


def time_unit_s(r1_km):
    """Seconds per unit of the nondimensional time ``tau``: ``sqrt(r1**3 / mu)``, ``r1`` in km.

    From ``tau = t sqrt(mu / r1^3)`` (section 1, before eq. (1.5)), ``mu`` = [`MU_KM3_S2`][satdrag_jax.constants.MU_KM3_S2].
    """
    return jnp.sqrt(r1_km**3 / MU_KM3_S2)


def tau_to_hours(tau, r1_km):
    """Nondimensional time ``tau`` to hours, for drag radius ``r1_km`` (km)."""
    return tau * time_unit_s(r1_km) / SECONDS_PER_HOUR


def hours_to_tau(hours, r1_km):
    """Hours to nondimensional time ``tau``, for drag radius ``r1_km`` (km)."""
    return hours * SECONDS_PER_HOUR / time_unit_s(r1_km)
