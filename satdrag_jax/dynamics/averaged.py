"""The first-approximation averaged system: the exact right-hand sides averaged numerically.

The method of averaging (section 1) replaces the right-hand sides of (1.5)-(1.7) and (3.1) by
their mean over one unperturbed revolution, taken in ``tau`` at fixed slow elements. With the
true anomaly as variable of integration (1.9)-(1.11) that mean is

    <f> = (1/2pi) int f(theta) (1 - e^2)^{3/2} / (1 + e cos theta)^2 d theta,

the weight being ``(d tau / d theta) / T``. The integral is split at perigee and apogee, where
the switched lift controls (2.1) and (2.9) change sign, and each half ``[0, theta_c]`` (mirrored
for ``[-theta_c, 0]``) is integrated by a Gauss-Legendre rule in ``theta``; the two halves
share their nodes' ``cos theta``, ``sin theta``. The mean is taken in the frame of the line of
apsides (``k = e``, ``q = 0``), where ``L = theta``, and its in-plane rates are turned back by
``sigma``: the density is spherical, so orientation enters only through that rotation.
``theta_c`` is the same drag-arc
half-width the exact model uses: beyond it the density is below ``exp(-cutoff)`` of its
perigee value (under float64 round-off of the pulse), and ``theta_c = pi`` wherever the drag
acts all round the orbit (small ``e``), so the rule serves every eccentricity and any density
law whose density falls with height. The rule converges geometrically (the integrand is
analytic on each half); ``tests/test_models.py::test_averaged_rates_are_the_numerical_average``
measures it against adaptive quadrature.

The state is the exact model's non-singular vector ``(p, e cos sigma, e sin sigma, tau, i,
node, omega - sigma)``; the averaged system is smooth through ``e = 0``.
"""

from __future__ import annotations

from collections.abc import Callable

import jax.numpy as jnp
import numpy as np

from . import exact
from .exact import Forces, K, P, Q

DEFAULT_NODES = 16


def gauss_legendre(n: int):
    """Nodes and weights of the ``n``-point Gauss-Legendre rule on ``[0, 1]`` (NumPy, static)."""
    x, w = np.polynomial.legendre.leggauss(n)
    return 0.5 * (x + 1.0), 0.5 * w


def sigma_of(y):
    """Line of apsides ``atan2(q, k)``, rad (0 for a circular orbit, safe to differentiate)."""
    e2 = y[K] ** 2 + y[Q] ** 2
    circ = e2 == 0.0
    return jnp.where(circ, 0.0, jnp.arctan2(jnp.where(circ, 0.0, y[Q]), jnp.where(circ, 1.0, y[K])))


def arc_half_width(y, atmosphere, cutoff):
    """Half-width ``theta_c`` of the drag arc about perigee, rad (``pi``: drag all round).

    Args:
        y: state vector (lengths in units of ``r1``).
        atmosphere: the density law ([`satdrag_jax.atmosphere`][satdrag_jax.atmosphere]), taken at ``y[TAU]``.
        cutoff: the arc ends where density < ``exp(-cutoff)`` x the perigee density
            (nondimensional, ``solver.cutoff``).
    """
    e = exact.eccentricity(y)
    p = y[P]
    rc = atmosphere.at(y[exact.TAU]).cutoff_radius(p / (1.0 + e), cutoff)
    safe_e = jnp.where(e > 0.0, e, 1.0)
    cos_c = jnp.where(e > 0.0, (p / rc - 1.0) / safe_e, -2.0)
    return jnp.where(cos_c <= -1.0, jnp.pi, jnp.arccos(jnp.clip(cos_c, -1.0, 1.0)))


def rates(y, forces_before: Forces, forces_after: Forces, atmosphere, cutoff, lateral: bool,
          nodes: int = DEFAULT_NODES, lift: Callable | None = None):
    """Averaged right-hand sides ``<dy/dtau>`` of (1.5)-(1.7), (3.1) over one revolution.

    The mean in ``tau`` over the unperturbed period (1.11), taken in ``theta`` with the weight
    from (1.9) (module docstring); nondimensional throughout.

    Args:
        y: slow state ``(p, k, q, tau, i, node, delta)``, the exact model's state vector
            (``p`` in units of ``r1``, angles in rad; its ``tau`` entry is the time at which
            the density law is taken: the slow time, fixed over the revolution averaged).
        forces_before: coefficients on the half-revolution before perigee (``pi < theta <
            2 pi``); for the control (2.1) ``Cy = +C1`` there.
        forces_after: coefficients after perigee (``0 < theta < pi``). Both are
            [`Forces`][satdrag_jax.dynamics.exact.Forces] ``(eps, cx, cy, cn)``, nondimensional.
        atmosphere: the density law (density over ``rho1`` of the radius over ``r1``, at
            time ``y[TAU]``).
        cutoff: the drag arc ends where density < ``exp(-cutoff)`` x the perigee density.
        lateral: static; whether the lateral-force rates (3.1) are computed.
        nodes: static; Gauss-Legendre nodes per half-revolution.
        lift: static; optional lift schedule ``cy(theta)`` of the true anomaly ``theta`` in
            ``(-pi, pi]`` (rad, 0 at perigee, negative before it), vectorised over an array of
            ``theta``. When given it replaces ``forces_before.cy`` and ``forces_after.cy`` at
            every quadrature node. The lift acts in proportion to the density, so the drag-arc
            rule integrates it as it does the drag; a schedule that switches sign inside the
            arc is integrated only to the rule's accuracy for a non-smooth integrand.

    Returns:
        ``<dy/dtau>``, shape ``(7,)``; its ``tau`` entry is 1.
    """
    import jax

    x, w = gauss_legendre(nodes)
    atmosphere = atmosphere.at(y[exact.TAU])  # once per revolution averaged (static: itself)
    # The arc's end is held constant under differentiation: the integrand there is below
    # exp(-cutoff) of its peak, so d<f>/d(theta_c) = f(theta_c) is under round-off (to the
    # rule's accuracy). It spares the tangents of every node's angle and weight: a forward-mode
    # Jacobian in two parameters costs 2.7 evaluations of the rates instead of 3.5.
    theta_c = jax.lax.stop_gradient(arc_half_width(y, atmosphere, cutoff))
    theta = theta_c * jnp.asarray(x)
    cos_th, sin_th = jnp.cos(theta), jnp.sin(theta)
    dtheta = theta_c * jnp.asarray(w)
    e = exact.eccentricity(y)
    sigma = sigma_of(y)
    # The mean is taken in the frame of the line of apsides, where the state is (p, e, 0, ...)
    # and the nodes' longitudes L are the true anomalies +-theta: the nodes' cos L, sin L
    # carry no derivative, nor does q (a Python zero, a symbolic zero under jvp). The
    # atmosphere is spherical, so the mean depends on sigma only through a rotation of the
    # in-plane rates (k, q), applied at the end; the lateral force's argument of latitude
    # u = L + delta is kept by delta + sigma.
    yr = (y[P], e, 0.0, y[exact.TAU], y[exact.INC], y[exact.NODE], y[exact.DELTA] + sigma)
    # d(tau)/d(theta) / T = (1 - e^2)^{3/2} / (2 pi (1 + e cos theta)^2), eqs. (1.9)-(1.11).
    weight = dtheta * (1.0 - e * e) ** 1.5 / (2.0 * jnp.pi * (1.0 + e * cos_th) ** 2)

    def half(sign, forces):
        # The true anomaly of a node is sign * theta; a schedule sets Cy node by node.
        cy = forces.cy if lift is None else lift(sign * theta)

        def at_node(c, s_, cy_):
            return exact.rates_tau_cs(c, s_, yr, forces._replace(cy=cy_), atmosphere, lateral)

        # Component-major (7, nodes), contracted over the nodes: with the nodes first, the
        # tangents of a Jacobian came out transposed ((nodes, tangents x 7)), and that fusion
        # cost a quarter more.
        f = jax.vmap(at_node, in_axes=(0, 0, None if lift is None else 0), out_axes=1)(
            cos_th, sign * sin_th, cy)
        return f @ weight

    out = half(1.0, forces_after) + half(-1.0, forces_before)
    cs, sn = jnp.cos(sigma), jnp.sin(sigma)
    dk = cs * out[K] - sn * out[Q]
    dq = sn * out[K] + cs * out[Q]
    return out.at[K].set(dk).at[Q].set(dq).at[exact.TAU].set(1.0)


def revolution_rate(y):
    """Mean motion over ``2 pi``: revolutions per unit ``tau``, ``1 / T`` with ``T`` of (1.11)."""
    e2 = y[K] ** 2 + y[Q] ** 2
    return (1.0 - e2) ** 1.5 / (2.0 * jnp.pi * y[P] ** 1.5)
