"""The exact equations of motion in osculating elements, eqs. (1.5)-(1.8) and (3.1).

Everything is nondimensional (lengths in units of ``r1``, time ``tau``). The paper's elements
``(p, e, sigma, theta)`` are singular at ``e = 0`` (eq. 1.7 divides by ``e``), so the state
carries the non-singular set

    y = (p, k = e cos(sigma), q = e sin(sigma), tau, i, node, delta = omega - sigma)

and the independent variable is the in-plane longitude ``L = sigma + theta``. By eq. (1.8)
``dL/dtau = (1 + e cos(theta))**2 / p**1.5`` exactly: the Keplerian rate, which never
vanishes. With ``e cos(theta) = k cos L + q sin L`` and ``e sin(theta) = k sin L - q cos L``,
eqs. (1.6)-(1.7) combine into rates of ``k`` and ``q`` free of ``1/e``:

    dk/dtau = -(eps rho V / sqrt(p)) [2 Cx (k + cos L)
              + Cy/w (-2q - sin L + (k^2 - q^2) sin L - 2kq cos L)]
    dq/dtau = -(eps rho V / sqrt(p)) [2 Cx (q + sin L)
              + Cy/w ( 2k + cos L + (k^2 - q^2) cos L + 2kq sin L)]

with ``w = 1 + e cos(theta)``, ``V = sqrt(1 + 2 e cos(theta) + e^2)``. The lateral force
(3.1) (read with ``eps rho Cn`` where the OCR prints ``e p Cn``, like the drag and lift terms) turns the plane; its argument of latitude is
``u = theta + omega = L + delta``, and ``d(delta)/dtau = -cos(i) d(node)/dtau``.

A law that reads geodetic heights ([`Geodetic`][satdrag_jax.atmosphere.laws.Geodetic], NRLMSIS) is read at the latitude of
each point, ``sin(phi) = sin(i) sin(u)``.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp

from ..atmosphere.laws import effective_radius, is_geodetic

# Indices into the state vector.
P, K, Q, TAU, INC, NODE, DELTA = range(7)
N_STATE = 7


class Forces(NamedTuple):
    """Aerodynamic coefficients and the small parameter for one arc.

    Attributes:
        eps: ``rho1 r1 S / (2 m)``, eq. (1.4).
        cx: drag coefficient.
        cy: lift coefficient on this arc (the control law has already chosen its sign).
        cn: lateral force coefficient, eq. (3.1).
    """

    eps: jnp.ndarray
    cx: jnp.ndarray
    cy: jnp.ndarray
    cn: jnp.ndarray


def eccentricity(y):
    """Eccentricity ``e = sqrt(k^2 + q^2)`` of a state (safe to differentiate at ``e = 0``)."""
    e2 = y[K] ** 2 + y[Q] ** 2
    safe = jnp.where(e2 > 0.0, e2, 1.0)
    return jnp.where(e2 > 0.0, jnp.sqrt(safe), 0.0)


def perigee_radius(y):
    """Osculating perigee radius ``p / (1 + e)`` in units of ``r1``."""
    return y[P] / (1.0 + eccentricity(y))


def rates_tau(L, y, forces: Forces, atmosphere, lateral: bool = True):
    """Right-hand sides ``dy/dtau`` of eqs. (1.5)-(1.7) and (3.1) in the non-singular state.

    Args:
        L: in-plane longitude ``sigma + theta``, rad.
        y: state vector (see module docstring).
        forces: coefficients on this arc.
        atmosphere: a density law from [`satdrag_jax.atmosphere`][satdrag_jax.atmosphere], taken at the state's
            time ``y[TAU]`` (``atmosphere.at``).
        lateral: static; ``False`` skips eq. (3.1) (its rates are zero when ``cn = 0``).

    Returns:
        ``dy/dtau`` (the ``tau`` component is 1).
    """
    return rates_tau_cs(jnp.cos(L), jnp.sin(L), y, forces, atmosphere, lateral)


def rates_tau_cs(cos_l, sin_l, y, forces: Forces, atmosphere, lateral: bool = True):
    """[`rates_tau`][satdrag_jax.dynamics.exact.rates_tau] from ``cos(L)`` and ``sin(L)`` (callers that have them save the trig).

    ``y`` may also be a sequence of the 7 components: a component that is a Python number
    (the averaged rates pass ``q = 0``) is a constant, with no tangent under differentiation.
    """
    p, k, q, tau, inc, _, delta = (y[j] for j in range(N_STATE))
    ec = k * cos_l + q * sin_l  # e cos(theta)
    es = k * sin_l - q * cos_l  # e sin(theta)
    w = 1.0 + ec
    v2 = 1.0 + 2.0 * ec + k * k + q * q  # (v / sqrt(mu/p))^2, eq. (1.2)
    v = jnp.sqrt(v2)
    r = p / w
    sqrt_p = jnp.sqrt(p)
    law = atmosphere.at(tau)  # the law at the state's time (static: itself)
    geodetic = is_geodetic(law)  # static: the latitude only where the law reads the ellipsoid
    if geodetic or lateral:  # u = L + delta, the argument of latitude, by the angle sums
        cos_d, sin_d = jnp.cos(delta), jnp.sin(delta)
        sin_u = sin_l * cos_d + cos_l * sin_d
    rho = law.density(effective_radius(law, r, jnp.sin(inc) * sin_u) if geodetic else r)
    a = forces.eps * rho * v / sqrt_p
    cx, cy, cn = forces.cx, forces.cy, forces.cn
    cyw = cy / w
    k2q2 = k * k - q * q
    two_kq = 2.0 * k * q
    dp = -2.0 * forces.eps * rho * sqrt_p * (cx + cyw * es) * v  # eq. (1.5)
    dk = -a * (2.0 * cx * (k + cos_l) + cyw * (-2.0 * q - sin_l + k2q2 * sin_l - two_kq * cos_l))
    dq = -a * (2.0 * cx * (q + sin_l) + cyw * (2.0 * k + cos_l + k2q2 * cos_l + two_kq * sin_l))
    one = jnp.ones_like(dp)
    if not lateral:
        zero = jnp.zeros_like(dp)
        return jnp.stack([dp, dk, dq, one, zero, zero, zero])
    # Lateral force, eq. (3.1); guarded so that cn = 0 never divides by sin(i) = 0.
    cos_u = cos_l * cos_d - sin_l * sin_d
    b = forces.eps * rho * cn * v2 / (sqrt_p * w)
    di = b * cos_u
    sin_i = jnp.sin(inc)
    lateral = cn != 0.0
    safe_sin_i = jnp.where(lateral, sin_i, 1.0)
    dnode = jnp.where(lateral, b * sin_u / safe_sin_i, 0.0)
    ddelta = -jnp.cos(inc) * dnode
    return jnp.stack([dp, dk, dq, one, di, dnode, ddelta])


def longitude_rate(L, y):
    """``dL/dtau = (1 + e cos(theta))^2 / p^(3/2)``, eq. (1.8) plus ``d(sigma)/dtau``."""
    w = 1.0 + y[K] * jnp.cos(L) + y[Q] * jnp.sin(L)
    return w * w / (y[P] * jnp.sqrt(y[P]))


def rates_longitude(L, y, args, lateral: bool = True):
    """Right-hand sides ``dy/dL``: the exact system with ``L`` as independent variable.

    Args:
        L: in-plane longitude, rad.
        y: state vector.
        args: ``(forces, atmosphere)``.
        lateral: static; see [`rates_tau`][satdrag_jax.dynamics.exact.rates_tau].
    """
    forces, atmosphere = args
    cos_l, sin_l = jnp.cos(L), jnp.sin(L)
    w = 1.0 + y[K] * cos_l + y[Q] * sin_l
    # 1 / (dL/dtau), with p^(3/2) as p sqrt(p) (a power is an exp and a log).
    dtau_dl = y[P] * jnp.sqrt(y[P]) / (w * w)
    return rates_tau_cs(cos_l, sin_l, y, forces, atmosphere, lateral) * dtau_dl
