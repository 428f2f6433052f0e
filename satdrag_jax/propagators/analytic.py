"""The paper's closed forms: eqs. (1.23)-(1.26), El'iasberg's formulas, (2.5)-(2.8), (3.3)-(3.4).

Everything is nondimensional as in the paper: lengths in units of the drag radius ``r1``,
``h = H / r1``, time ``tau = t * sqrt(mu / r1**3)``, densities over ``rho1`` (the density at
``r1``). The initial perigee density is ``rho0 = exp((1 - rp0) / h)`` for the exponential
atmosphere (1.3); it is an input so that the formulas can be scaled to another ``rho1``.

Every function is pure, elementwise in its array arguments (they broadcast), jitted at its
own boundary and differentiable with ``jax.grad``. Inputs are not validated (the scenario file
is, before [`run`][satdrag_jax.runner.run] calls these): ``e <= 0``, ``e0 >= 1``, ``h <= 0``
or ``cx = 0`` give meaningless, NaN or infinite values, not an error. Coefficients (``cx``,
``cy``, ``c1``, ``cn``, ``eps``) are nondimensional, angles in rad. The two lifetime formulas
that the paper
leaves as integrals, ``J1`` of (1.26) and the quadrature (2.8), use a fixed Gauss-Legendre
rule of ``GAUSS_LEGENDRE_NODES`` nodes: it traces to a fixed-size sum, so it jits once and
differentiates through the end points. The rule converges geometrically because both
integrands are analytic on the interval; their nearest singularities are the branch points
at ``e = 0`` and ``e = 1``. For ``0.01 <= e <= e0 <= 0.95`` 48 nodes already reproduce an
adaptive reference to round-off (``tests/test_analytic.py::test_quadrature_converged``); 64
leave a margin.

Readings of the OCR'd formulas (derived again from (1.16)-(1.21), (2.2)-(2.3), (3.2); the
derivations are in the docstrings and the checks in ``tests/test_analytic.py``):

- (1.26): the integrand of ``J1`` is ``ln(e/(1+e)) e / ((1+e)^2 (1-e)^{3/2})``, not the
  printed ``(1-e)^{1/2}``: ``dF/de = e / ((1+e)^2 (1-e)^{3/2})`` is the integrand of the
  leading term, and ``J1`` carries the same weight times the logarithm. With this reading the
  error of (1.26) against a numerical integration of the averaged system falls as ``h^2``;
  with the printed one only as ``h``.
- El'iasberg's lifetime: ``2 eps Cx rho_0`` where the OCR shows ``2 e Cx rho_0``.
- (2.8): see [`duration_lift`][satdrag_jax.propagators.analytic.duration_lift]; the printed ``(h pi / 2)^{1/2}`` is ``(pi / (2 h))^{1/2}``.
- (3.3): the second ``=`` between the arcsines is a minus sign: with it the first integral
  holds along a numerical integration of (3.1), with the equals sign it does not.
"""

from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

__all__ = [
    "GAUSS_LEGENDRE_NODES",
    "apsidal_angle",
    "duration",
    "duration_lift",
    "lateral_argument_of_perigee",
    "lateral_inclination",
    "lateral_inclination_particular",
    "lateral_node",
    "lateral_phase",
    "lift_threshold",
    "perigee_density",
    "perigee_radius",
    "perigee_radius_lift",
]

GAUSS_LEGENDRE_NODES = 64
"""Nodes of the fixed Gauss-Legendre rule used for ``J1`` (1.26) and the quadrature (2.8)."""


def _gauss_legendre(integrand, a, b, n=GAUSS_LEGENDRE_NODES):
    """Integral of ``integrand`` from ``a`` to ``b`` by an ``n``-node Gauss-Legendre rule.

    ``integrand`` receives the nodes with a trailing axis of length ``n`` (after the
    broadcast shape of ``a`` and ``b``) and must broadcast its own parameters against it.
    """
    x, w = np.polynomial.legendre.leggauss(n)
    a = jnp.asarray(a)[..., None]
    b = jnp.asarray(b)[..., None]
    half = 0.5 * (b - a)
    nodes = 0.5 * (b + a) + half * x
    return jnp.sum(half * w * integrand(nodes), axis=-1)


def _ln_ratio(e, e0):
    """``ln[e (1 + e0) / (e0 (1 + e))]``: the El'iasberg logarithm of (1.23)-(1.25)."""
    return jnp.log(e / e0) - jnp.log1p(e) + jnp.log1p(e0)


def _eta(e, e0, rp0):
    """Second-order perigee term ``eta`` of the series (1.22), solved in (1.23).

    ``eta = [10 ln((1+e)e0/((1+e0)e)) + (3+7e0)/(e0(1+e0)) - (3+7e)/(e(1+e))] / (8 rp0)``,
    the integral of ``d(eta)/de = (3 - 4e - 3e^2) / (8 e^2 (1+e)^2 rp0)`` from ``e0``.
    """
    return (
        -10.0 * _ln_ratio(e, e0)
        + (3.0 + 7.0 * e0) / (e0 * (1.0 + e0))
        - (3.0 + 7.0 * e) / (e * (1.0 + e))
    ) / (8.0 * rp0)


@partial(jax.jit, static_argnames=("first_order",))
def perigee_radius(e, e0, rp0, h, first_order=False):
    """Perigee radius as a function of eccentricity under drag, eq. (1.23).

    Solution of (1.20) by the series (1.22) ``rp = rp0 + h xi + h^2 eta``:

        rp = rp0 + (h/2) ln[e(1+e0) / (e0(1+e))]
             + h^2/(8 rp0) [10 ln((1+e)e0/((1+e0)e)) + (3+7e0)/(e0(1+e0)) - (3+7e)/(e(1+e))].

    The neglected terms are ``O(h^3)``. ``first_order=True`` keeps the ``h`` term only:
    El'iasberg's formula, in error by ``O(h^2)``.

    Args:
        e: eccentricity at which to evaluate.
        e0: initial eccentricity.
        rp0: initial perigee radius, units of ``r1``.
        h: scale height ``H / r1``, nondimensional.
        first_order: El'iasberg's first-order formula instead of (1.23). Static.

    Returns:
        Perigee radius ``rp``, units of ``r1``.
    """
    rp = rp0 + 0.5 * h * _ln_ratio(e, e0)
    if first_order:
        return rp
    return rp + h * h * _eta(e, e0, rp0)


@jax.jit
def apsidal_angle(e, e0, sigma0, rp0, h, cx, cy):
    """Argument of perigee as a function of eccentricity under drag and lift, eq. (1.24).

    Solution of (1.21), ``d(sigma)/de = Cy / (2 e Cx) (1 + h / (rp (1+e)))``, with ``rp``
    replaced by ``rp0`` (error ``O(h^2)``):

        sigma = sigma0 + Cy/(2 Cx) ln(e/e0) + h Cy / (2 rp0 Cx) ln[(1+e0)e / ((1+e)e0)].

    Args:
        e: eccentricity at which to evaluate.
        e0: initial eccentricity.
        sigma0: initial argument of perigee, rad.
        rp0: initial perigee radius, units of ``r1``.
        h: scale height ``H / r1``.
        cx: drag coefficient.
        cy: lift coefficient (constant; positive lift has a positive radial component).

    Returns:
        Argument of perigee ``sigma``, rad.
    """
    ratio = cy / (2.0 * cx)
    return sigma0 + ratio * jnp.log(e / e0) + ratio * h / rp0 * _ln_ratio(e, e0)


@jax.jit
def perigee_density(e, e0, rho0, rp0, h):
    """Perigee density as a function of eccentricity, eq. (1.25).

    ``rho2 = exp((1 - rp)/h)`` with ``rp`` from (1.23), expanded to first order in ``h``:

        rho2 = rho0 [(1+e)e0 / ((1+e0)e)]^{1/2} (1 - h eta),

    with ``eta`` the second-order term of (1.23) (see [`perigee_radius`][satdrag_jax.propagators.analytic.perigee_radius]). The error is
    ``O(h^2)`` relative.

    Args:
        e: eccentricity at which to evaluate.
        e0: initial eccentricity.
        rho0: initial perigee density over ``rho1``.
        rp0: initial perigee radius, units of ``r1``.
        h: scale height ``H / r1``.

    Returns:
        Perigee density ``rho2`` over ``rho1``.
    """
    return rho0 * jnp.exp(-0.5 * _ln_ratio(e, e0)) * (1.0 - h * _eta(e, e0, rp0))


def _lifetime_f(e):
    """El'iasberg's ``F(e)`` of (1.26); ``dF/de = e / ((1+e)^2 (1-e)^{3/2})``."""
    s = jnp.sqrt(1.0 - e)
    r2 = jnp.sqrt(2.0)
    return (3.0 + e) / (4.0 * (1.0 + e) * s) + jnp.log((r2 - s) / (r2 + s)) / (8.0 * r2)


def j1_integrand(x):
    """The integrand of ``J1`` in (1.26), ``ln(x/(1+x)) x / ((1+x)^2 (1-x)^{3/2})``."""
    # ln(e/(1+e)) times dF/de; the printed (1-e)^{1/2} is read as (1-e)^{3/2} (module doc).
    return (jnp.log(x) - jnp.log1p(x)) * x / ((1.0 + x) ** 2 * (1.0 - x) ** 1.5)


def j1(e, e0, n=GAUSS_LEGENDRE_NODES):
    """``J1 = int_{e0}^{e} ln(x/(1+x)) x / ((1+x)^2 (1-x)^{3/2}) dx`` of (1.26)."""
    return _gauss_legendre(j1_integrand, e0, e, n)


@partial(jax.jit, static_argnames=("first_order",))
def duration(e, e0, rp0, rho0, h, eps, cx, first_order=False):
    """Time of flight from ``e0`` down to ``e`` under drag, eq. (1.26).

    ``d(tau)/de`` is the inverse of (1.17), with ``rho2`` from (1.25) and ``rp`` from
    (1.23), expanded to first order in ``h``. Its quadrature is

        tau - tau0 = rp0 / (2 eps rho0 Cx) (2 pi (1+e0) / (h e0))^{1/2}
                     [A F(e0) - A F(e) + 3 h J1 / (4 rp0)],
        A  = 1 + 3h/(4 rp0) ln(e0/(1+e0)) + h/(8 rp0) (3 + 4e0 - 3e0^2)/(e0(1+e0)),
        F  = (3+e) / (4(1+e)(1-e)^{1/2})
             + ln[(2^{1/2} - (1-e)^{1/2}) / (2^{1/2} + (1-e)^{1/2})] / (8 2^{1/2}),
        J1 = int_{e0}^{e} ln(x/(1+x)) x / ((1+x)^2 (1-x)^{3/2}) dx,

    with a relative error ``O(h^2)``. ``J1`` (printed with ``(1-e)^{1/2}``, read with
    ``(1-e)^{3/2}``: see the module docstring) is evaluated by Gauss-Legendre quadrature.
    ``first_order=True`` gives El'iasberg's lifetime formula ``... [F(e0) - F(e)]``
    (``2 eps Cx rho0`` in the prefactor), relative error ``O(h)``.

    Args:
        e: final eccentricity, ``0 < e <= e0``.
        e0: initial eccentricity, ``< 1``.
        rp0: initial perigee radius, units of ``r1``.
        rho0: initial perigee density over ``rho1``.
        h: scale height ``H / r1``.
        eps: small parameter ``rho1 r1 S / (2 m)``, eq. (1.4).
        cx: drag coefficient.
        first_order: El'iasberg's formula instead of (1.26). Static.

    Returns:
        ``tau - tau0``, nondimensional time (``t = tau / sqrt(mu / r1^3)``).
    """
    scale = rp0 / (2.0 * eps * rho0 * cx) * jnp.sqrt(2.0 * jnp.pi * (1.0 + e0) / (h * e0))
    df = _lifetime_f(e0) - _lifetime_f(e)
    if first_order:
        return scale * df
    c = h / rp0
    a = (
        1.0
        + 0.75 * c * (jnp.log(e0) - jnp.log1p(e0))
        + 0.125 * c * (3.0 + 4.0 * e0 - 3.0 * e0**2) / (e0 * (1.0 + e0))
    )
    return scale * (a * df + 0.75 * c * j1(e, e0))


@jax.jit
def lift_threshold(e, p, h, cx):
    """Smallest lift ``C1`` of control (2.1) for which the perigee rises, eq. (2.5).

    Zero of the bracket of (2.3), ``Cx/(lambda p) - C1 (1 + e^2/(lambda p)) (2/(pi lambda
    p))^{1/2}`` with ``lambda = e / h``, to first order in ``e h / p``:

        C1 = Cx (pi h / (2 p e))^{1/2} (1 - e h / p).

    Above it ``d(rp)/d(tau) > 0``; the neglected relative term is ``(e h / p)^2``.

    Args:
        e: eccentricity.
        p: focal parameter, units of ``r1``.
        h: scale height ``H / r1``.
        cx: drag coefficient.

    Returns:
        The threshold ``C1`` (same units as ``cx``).
    """
    return cx * jnp.sqrt(jnp.pi * h / (2.0 * p * e)) * (1.0 - e * h / p)


def _asinh_sqrt(e):
    # ln(sqrt(e) + sqrt(1 + e)), the logarithm that recurs in (2.7)-(2.8).
    return jnp.arcsinh(jnp.sqrt(e))


@jax.jit
def perigee_radius_lift(e, e0, rp0, h, cx, c1):
    """Perigee radius under drag and the perigee-raising lift control (2.1), eq. (2.7).

    From (2.2)-(2.3), with ``delta = (lambda p)^{-1/2} = (h / (e p))^{1/2}``, the ratio
    ``d(rp)/de`` to ``O(delta^2) = O(h)`` is (2.6):

        d(rp)/de = -(C1/Cx) (h rp / (2 pi e (1+e)))^{1/2}
                   + h (pi Cx^2 + (1-e) C1^2) / (2 pi e (1+e) Cx^2).

    The series ``rp = rp0 + h^{1/2} xi1 + h xi2`` solves it; with ``L(e) = ln(e^{1/2} +
    (1+e)^{1/2})``, ``dL/de = 1 / (2 (e(1+e))^{1/2})``:

        xi1 = -(2 C1/Cx) (rp0 / (2 pi))^{1/2} (L - L0),
        xi2 = (1/2) ln[e(1+e0)/(e0(1+e))]
              + C1^2 / (2 pi Cx^2) [(L - L0)^2 + ln(e (1+e0)^2 / (e0 (1+e)^2))].

    This is (2.7) as printed: its bracket ``L^2 - L0^2 - 2 L0 (L - L0)`` is ``(L - L0)^2``.
    The neglected terms are ``O(h^{3/2})``. A negative ``c1`` gives the reversed control (2.9),
    which enters (2.2)-(2.3) as ``C1 -> -C1``.

    Args:
        e: eccentricity at which to evaluate.
        e0: initial eccentricity.
        rp0: initial perigee radius, units of ``r1``.
        h: scale height ``H / r1``.
        cx: drag coefficient.
        c1: lift magnitude ``|Cy|`` of (2.1) (negative for (2.9)).

    Returns:
        Perigee radius ``rp``, units of ``r1``.
    """
    dl = _asinh_sqrt(e) - _asinh_sqrt(e0)
    ratio = c1 / cx
    xi1 = -2.0 * ratio * jnp.sqrt(rp0 / (2.0 * jnp.pi)) * dl
    xi2 = 0.5 * _ln_ratio(e, e0) + ratio**2 / (2.0 * jnp.pi) * (
        dl**2 + jnp.log(e / e0) - 2.0 * (jnp.log1p(e) - jnp.log1p(e0))
    )
    return rp0 + jnp.sqrt(h) * xi1 + h * xi2


@partial(jax.jit, static_argnames=("paper_form",))
def duration_lift(e, e0, rp0, rho0, h, eps, cx, c1, paper_form=False):
    """Time of flight from ``e0`` down to ``e`` under the lift control (2.1), eq. (2.8).

    Default: the quadrature of the inverse of (2.2) along the perigee law (2.7),

        tau - tau0 = -int_{e0}^{e} rp (2 pi x / h)^{1/2} / (eps rho2 (1-x^2)^{3/2} D) dx,
        D  = 2 Cx + 2 (1-x) C1 (h / (2 pi x rp (1+x)))^{1/2},
        rp = rp(x) from (2.7),  rho2 = rho0 exp(-(rp - rp0) / h).

    ``paper_form=True``: (2.8) as printed,

        tau - tau0 = -rp0 / (eps rho0 Cx) (pi / (2 h))^{1/2}
                     int_{e0}^{e} x^{1/2} (1-x^2)^{-3/2} B(x)^beta dx,
        B(x) = (sqrt(1+e0) + sqrt(e0)) / (sqrt(1+x) + sqrt(x)),
        beta = (C1/Cx) (2 rp0 / (pi h))^{1/2}.

    Readings. (a) ``(h pi / 2)^{1/2}`` is printed, but (2.2) gives ``d(tau)/de ~ h^{-1/2}``
    (as in El'iasberg's formula), so it is ``(pi / (2 h))^{1/2}``. (b) The ``r_pi`` in front is
    ``rp0``: nothing else is constant. (c) The sign: ``e`` decreases, the integral from ``e0``
    down to ``e`` is negative, the leading minus makes ``tau - tau0 > 0``. (d) ``B^beta`` is
    ``rho0 / rho2`` with ``rho2 = exp(-(rp - rp0)/h)`` and only the ``h^{1/2}`` term of (2.7)
    kept in ``rp``: ``exp(-h^{1/2} xi1 / h) = B^{-beta}``, so ``beta > 0`` for ``C1 > 0``.

    Why the default is not the printed form: (2.7) changes ``rp`` by ``h xi2`` at second
    order, and ``exp(-xi2)`` is an O(1) factor in ``rho2`` (for ``C1 = 0`` it is the factor
    ``[(1+e)e0/((1+e0)e)]^{1/2}`` of (1.25) that turns ``x^{1/2}`` into El'iasberg's
    ``x / (1+x)^{1/2}``). The printed form drops it, together with the ``O(h^{1/2})`` lift
    term of (2.2) and the change of ``rp`` in front; on the paper's section-2 example
    (``e0 = 0.4 -> 0.2``, ``C1 = Cx = 1``) it gives 155 days where a numerical integration of
    (2.2)-(2.3) gives 126.5, so it does not "agree well" as the paper says. The default keeps
    every term of (2.2) and (2.7); its relative error, set by the ``O(h^{3/2})`` error of
    (2.7) inside ``exp(-rp / h)``, is ``O(h^{1/2})`` (0.5 % on that example, 125.8 days).

    Both integrals use the Gauss-Legendre rule (module docstring). A negative ``c1`` gives
    the reversed control (2.9).

    Args:
        e: final eccentricity, ``0 < e <= e0``.
        e0: initial eccentricity, ``< 1``.
        rp0: initial perigee radius, units of ``r1``.
        rho0: initial perigee density over ``rho1``.
        h: scale height ``H / r1``.
        eps: small parameter ``rho1 r1 S / (2 m)``, eq. (1.4).
        cx: drag coefficient.
        c1: lift magnitude ``|Cy|`` of (2.1) (negative for (2.9)).
        paper_form: evaluate (2.8) as printed instead. Static.

    Returns:
        ``tau - tau0``, nondimensional time.
    """
    ex = partial(jnp.expand_dims, axis=-1)
    args = tuple(ex(jnp.asarray(v)) for v in (e0, rp0, rho0, h, eps, cx, c1))
    integrand = lift_integrand_printed if paper_form else lift_integrand
    return _gauss_legendre(lambda x: integrand(x, *args), e0, e)


def lift_integrand(x, e0, rp0, rho0, h, eps, cx, c1):
    """``d(tau)/de`` at ``e = x``: the inverse of (2.2) along the perigee law (2.7)."""
    rp = perigee_radius_lift(x, e0, rp0, h, cx, c1)
    rho2 = rho0 * jnp.exp(-(rp - rp0) / h)
    lift = 2.0 * (1.0 - x) * c1 * jnp.sqrt(h / (2.0 * jnp.pi * x * rp * (1.0 + x)))
    de_dtau = -eps * rho2 * (1.0 - x * x) ** 1.5 * jnp.sqrt(h / (2.0 * jnp.pi * x)) / rp
    return 1.0 / (de_dtau * (2.0 * cx + lift))


def lift_integrand_printed(x, e0, rp0, rho0, h, eps, cx, c1):
    """Integrand of (2.8) as printed, with its prefactor (readings in [`duration_lift`][satdrag_jax.propagators.analytic.duration_lift])."""
    beta = c1 / cx * jnp.sqrt(2.0 * rp0 / (jnp.pi * h))
    ratio = (jnp.sqrt(1.0 + e0) + jnp.sqrt(e0)) / (jnp.sqrt(1.0 + x) + jnp.sqrt(x))
    scale = -rp0 / (eps * rho0 * cx) * jnp.sqrt(jnp.pi / (2.0 * h))
    return scale * jnp.sqrt(x) / (1.0 - x * x) ** 1.5 * ratio**beta


@jax.jit
def lateral_phase(e, e0, rp0, h, cx, cn):
    """Rotation angle of the orbit plane about the line of apsides, right side of (3.3)-(3.4).

    With (3.2) over (1.17), ``di/de = -cos(omega) Cn / (2 Cx (1+e)) (1 - h/(2 rp (1+e)))``
    to ``O(h^2)``; with ``rp -> rp0`` the common factor integrates to

        Phi = Cn/(2 Cx) [ln((1+e)/(1+e0)) + h (e0 - e) / (2 rp0 (1+e)(1+e0))],

    and (3.2) becomes ``di/dPhi = -cos(omega)``, ``d(node)/dPhi = -sin(omega)/sin(i)``,
    ``d(omega)/dPhi = cos(i) sin(omega)/sin(i)``: a rigid rotation of the orbit plane by
    ``-Phi`` about the fixed line of apsides. The error is ``O(h^2)``.

    Args:
        e: eccentricity at which to evaluate.
        e0: initial eccentricity.
        rp0: initial perigee radius, units of ``r1``.
        h: scale height ``H / r1``.
        cx: drag coefficient.
        cn: lateral force coefficient, eq. (3.1).

    Returns:
        ``Phi``, rad (negative for ``cn > 0`` while ``e`` decreases).
    """
    return (
        cn
        / (2.0 * cx)
        * (jnp.log1p(e) - jnp.log1p(e0) + h * (e0 - e) / (2.0 * rp0 * (1.0 + e) * (1.0 + e0)))
    )


def _lateral_angles(e, e0, i0, omega0, rp0, h, cx, cn):
    """``(k, c, psi)`` of the first integrals (3.3).

    ``k = sin(i0) sin(omega0) = sin(i) sin(omega)`` (the first integral) is the sine of the
    declination of the fixed apse line, ``c = (1 - k^2)^{1/2}``, and ``psi`` the angle with
    ``cos(i) = c sin(psi)``, ``sin(i) cos(omega) = c cos(psi)``. The third integral of (3.3),
    ``arcsin(cos i / c) - arcsin(cos i0 / c) = Phi``, is ``psi = psi0 + Phi`` on the branch
    ``cos(omega) > 0`` where the arcsine is ``psi``; writing ``psi0 = atan2(cos i0, sin i0
    cos omega0)`` continues it through ``cos(omega) = 0``.
    """
    k = jnp.sin(i0) * jnp.sin(omega0)
    c = jnp.sqrt(1.0 - k * k)
    psi = jnp.arctan2(jnp.cos(i0), jnp.sin(i0) * jnp.cos(omega0)) + lateral_phase(
        e, e0, rp0, h, cx, cn
    )
    return k, c, psi


@jax.jit
def lateral_inclination(e, e0, i0, omega0, rp0, h, cx, cn):
    """Inclination under a lateral force, from the third first integral of (3.3).

    (3.3), read with a minus sign between the arcsines (module docstring):

        arcsin(cos i / c) - arcsin(cos i0 / c) = Phi,   c = (1 - sin^2 i0 sin^2 omega0)^{1/2},

    with ``Phi`` from [`lateral_phase`][satdrag_jax.propagators.analytic.lateral_phase]. Evaluated as ``cos i = c sin(psi0 + Phi)``, which
    is the same on the branch of the arcsine and continues beyond it.

    Args:
        e: eccentricity at which to evaluate.
        e0: initial eccentricity.
        i0: initial inclination, rad, in ``(0, pi)``.
        omega0: initial angle from the ascending node to the perigee, rad.
        rp0: initial perigee radius, units of ``r1``.
        h: scale height ``H / r1``.
        cx: drag coefficient.
        cn: lateral force coefficient, eq. (3.1).

    Returns:
        Inclination ``i``, rad, in ``[0, pi]``.
    """
    _, c, psi = _lateral_angles(e, e0, i0, omega0, rp0, h, cx, cn)
    return jnp.arccos(c * jnp.sin(psi))


@jax.jit
def lateral_argument_of_perigee(e, e0, i0, omega0, rp0, h, cx, cn):
    """Angle ``omega`` from the ascending node to the perigee, from the first integrals (3.3).

    ``sin(omega) = sin(i0) sin(omega0) / sin(i)`` (the first integral of (3.3)) with the
    sign of ``cos(omega) = c cos(psi) / sin(i)`` from the third, so
    ``omega = atan2(k, c cos(psi))`` (see [`lateral_inclination`][satdrag_jax.propagators.analytic.lateral_inclination]).

    Args:
        e, e0, i0, omega0, rp0, h, cx, cn: as in [`lateral_inclination`][satdrag_jax.propagators.analytic.lateral_inclination].

    Returns:
        ``omega``, rad, in ``(-pi, pi]``.
    """
    k, c, psi = _lateral_angles(e, e0, i0, omega0, rp0, h, cx, cn)
    return jnp.arctan2(k, c * jnp.cos(psi))


@jax.jit
def lateral_node(e, e0, i0, omega0, node0, rp0, h, cx, cn):
    """Longitude of the ascending node under a lateral force, second first integral of (3.3).

    (3.3): ``node - node0 = arcsin(cos omega / c) - arcsin(cos omega0 / c)``. That holds
    while ``sin(omega) cos(i) > 0``; it says that the apse line keeps its right ascension
    ``alpha = node + atan2(cos i sin omega, cos omega)`` (``atan2(...) = pi/2 -
    arcsin(cos omega / c)`` on that branch). Evaluated in that form, which holds on every
    branch:

        node = node0 + atan2(cos i0 sin omega0, cos omega0) - atan2(cos i sin omega, cos omega).

    Undefined for an equatorial orbit (``sin i = 0``).

    Args:
        e, e0, i0, omega0: as in [`lateral_inclination`][satdrag_jax.propagators.analytic.lateral_inclination].
        node0: initial longitude of the ascending node, rad.
        rp0, h, cx, cn: as in [`lateral_inclination`][satdrag_jax.propagators.analytic.lateral_inclination].

    Returns:
        Longitude of the ascending node, rad (continuous in ``e`` while ``sin(i) > 0``,
        not wrapped).
    """
    k, c, psi = _lateral_angles(e, e0, i0, omega0, rp0, h, cx, cn)
    cos_i = c * jnp.sin(psi)
    # sin(i) sin(omega) = k and sin(i) cos(omega) = c cos(psi): scaling both atan2 arguments
    # by sin(i) > 0 avoids dividing by it.
    apse_now = jnp.arctan2(cos_i * k, c * jnp.cos(psi))
    apse_start = jnp.arctan2(jnp.cos(i0) * jnp.sin(omega0), jnp.cos(omega0))
    return node0 + apse_start - apse_now


@jax.jit
def lateral_inclination_particular(e, e0, i0, rp0, h, cx, cn):
    """Inclination for the particular solution ``omega = node = 0`` of (3.2), eq. (3.4).

        i - i0 = -Cn/(2 Cx) [ln((1+e)/(1+e0)) + h (e0 - e) / (2 rp0 (1+e)(1+e0))] = -Phi.

    The orbit plane turns about the apse line, which lies on the line of nodes.

    Args:
        e: eccentricity at which to evaluate.
        e0: initial eccentricity.
        i0: initial inclination, rad.
        rp0: initial perigee radius, units of ``r1``.
        h: scale height ``H / r1``.
        cx: drag coefficient.
        cn: lateral force coefficient, eq. (3.1).

    Returns:
        Inclination ``i``, rad.
    """
    return i0 - lateral_phase(e, e0, rp0, h, cx, cn)
