"""Unperturbed (Keplerian) motion: time between true anomalies and its inverse, eqs. (1.9)-(1.11).

Used to pass the drag-free part of a revolution in closed form. Nondimensional: ``p`` in units
of ``r1``, time ``tau``.
"""

from __future__ import annotations

import jax.numpy as jnp
from jax import lax

TWO_PI = 2.0 * jnp.pi


def period(p, e):
    """Period ``T = 2 pi p^(3/2) (1 - e^2)^(-3/2)`` in ``tau``, eq. (1.11); ``p`` in ``r1``."""
    return TWO_PI * (p / (1.0 - e * e)) ** 1.5


def mean_anomaly(theta, e):
    """Mean anomaly (rad) of a continuous true anomaly ``theta`` (rad), continuous in theta.

    Kepler's equation through the eccentric anomaly; ``M (p / (1 - e^2))^{3/2}`` is the time
    (1.10) from perigee, whose bracket is ``M``. Needs ``0 <= e < 1`` (meaningless or NaN
    otherwise; nothing is raised).
    """
    turns = jnp.round(theta / TWO_PI)
    t = theta - TWO_PI * turns  # in [-pi, pi]
    big_e = 2.0 * jnp.arctan2(jnp.sqrt(1.0 - e) * jnp.sin(0.5 * t), jnp.sqrt(1.0 + e) * jnp.cos(0.5 * t))
    return big_e - e * jnp.sin(big_e) + TWO_PI * turns


def time_between(theta1, theta2, p, e):
    """Unperturbed time in ``tau`` from true anomaly ``theta1`` to ``theta2`` (rad), eq. (1.10).

    ``p`` in units of ``r1``; continuous true anomalies, so a whole turn adds a period (1.11).
    """
    n = ((1.0 - e * e) / p) ** 1.5  # mean motion in tau
    return (mean_anomaly(theta2, e) - mean_anomaly(theta1, e)) / n


def true_anomaly_at(theta1, dtau, p, e):
    """True anomaly (continuous, rad) reached ``dtau`` after ``theta1`` in unperturbed motion.

    The inverse of [`time_between`][satdrag_jax.dynamics.kepler.time_between] (eq. (1.10)): ``theta1`` in rad, ``dtau`` in ``tau``,
    ``p`` in units of ``r1``. Kepler's equation by 30 Newton steps.
    """
    n = ((1.0 - e * e) / p) ** 1.5
    m = mean_anomaly(theta1, e) + n * dtau
    turns = jnp.round(m / TWO_PI)
    mw = m - TWO_PI * turns

    def newton(_, big_e):
        return big_e - (big_e - e * jnp.sin(big_e) - mw) / (1.0 - e * jnp.cos(big_e))

    # The start M + 0.85 e sign(sin M) converges for every e < 1 (Danby).
    big_e = lax.fori_loop(0, 30, newton, mw + 0.85 * e * jnp.sign(jnp.sin(mw)))
    theta = 2.0 * jnp.arctan2(jnp.sqrt(1.0 + e) * jnp.sin(0.5 * big_e), jnp.sqrt(1.0 - e) * jnp.cos(0.5 * big_e))
    return theta + TWO_PI * turns
