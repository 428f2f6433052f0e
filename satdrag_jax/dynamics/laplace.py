"""The paper's asymptotic averaged system: eqs. (1.16)-(1.19), (2.2)-(2.4) and (3.2).

The exact right-hand sides (1.5)-(1.7), (3.1) averaged over one unperturbed revolution in
``tau`` (weight ``(1 - e^2)^(3/2) / (2 pi (1 + e cos(theta))^2)`` in ``theta``) are integrals
of a narrow density pulse around perigee, eq. (1.13):

    rho = rho_2 exp(lambda p (cos(theta) - 1) / ((1 + e)(1 + e cos(theta)))),
    lambda = e / h,  rho_2 = density at the perigee radius p / (1 + e).

Laplace's method expands them in powers of ``1 / (lambda p)``. With the common factor

    A = eps rho_2 (1 - e^2)^(3/2) / sqrt(2 pi lambda),   Lp = lambda p,

the formulas implemented are (``eps`` and ``rho_2`` read where the OCR prints ``e`` and ``p``:
the prefactor must carry the density level and the density, as (1.5)-(1.8) do; every coefficient below was re-derived by expanding the integrands to
``O(Lp^-2)`` and is checked against a numerical average of the exact equations in
``tests/test_laplace.py``):

Constant lift ``Cy`` (control "none"):

    (1.17) de/dtau     = -2 Cx A (1 + e) / p (1 + (3e^2 - 4e - 3) / (8 Lp))
    (1.18) dsigma/dtau = -Cy A (1 + e) / (e p) (1 + (3e^2 + 4e - 3) / (8 Lp))
    (1.19) dr_pi/dtau  = -Cx A / Lp (1 + 3 (1 - 4e - e^2) / (8 Lp))

The odd parts of the integrands average to zero, so constant ``Cy`` enters only (1.18).
``dp/dtau`` is taken as ``(1 + e) dr_pi/dtau + p de/dtau / (1 + e)`` (from
``r_pi = p / (1 + e)``). Through ``O(Lp^-1)`` this *is* (1.16),
``dp/dtau = -2 Cx A (1 + (1 + 3e^2) / (8 Lp))``, and it keeps the perigee rate (1.19) at its
full accuracy: (1.16) and (1.17) carry errors ``O(eps rho_2 lambda^-5/2)``, the size of the
``1/Lp`` correction of (1.19) itself, so a perigee rate formed from (1.16)-(1.17) would be
wrong at relative order ``1/Lp``.

Switched lift (2.1) "perigee-raise" (``Cy = -C1`` for ``0 < theta < pi``, ``+C1`` after);
"perigee-lower" (2.9) is the same with ``C1 -> -C1``:

    (2.2) de/dtau     = -A (1 + e) / p (2 Cx + 2 (1 - e) C1 / sqrt(2 pi Lp))
    (2.3) dr_pi/dtau  = -A (Cx / Lp - C1 (1 + e^2 / Lp) sqrt(2 / (pi Lp)))
    (2.4) dsigma/dtau = 0

and again ``dp/dtau = (1 + e) dr_pi/dtau + p de/dtau / (1 + e)`` (the paper gives no ``dp``
for the control). (2.4) holds exactly: the lift and ``Cx sin(theta)`` terms of (1.7) are odd
in ``theta`` after the switch. The lift contributes through the half-range integral
``int_0 sin(theta) V rho / w^3 dtheta = rho_2 (1 + e^2 / Lp + ...) / Lp``, one half-power of
``Lp`` below drag: (2.2) drops the ``O(1/Lp)`` correction of its drag term, so its error is
``O(eps rho_2 lambda^-3/2)`` (relative ``1/Lp``), as the paper states. (2.3) is better than
the ``O(eps rho_2 lambda^-3/2)`` printed beside it: it lacks only the ``1/Lp`` correction of
its drag term (that of (1.19)) and an ``O(Lp^-3)`` lift term, an error
``O(eps rho_2 lambda^-5/2)``, relative ``Lp^-3/2`` to its lift-dominated value.

Lateral force (3.1), ``omega = sigma + delta`` the argument of perigee from the node:

    (3.2) di/dtau     = Cn A cos(omega) / p (1 + (3e^2 - 8e - 3) / (8 Lp))
          dnode/dtau  = Cn A sin(omega) / (p sin(i)) (1 + (3e^2 - 8e - 3) / (8 Lp))
          ddelta/dtau = -cos(i) dnode/dtau

The printed coefficient ``(3e^2 - 8e - 3)/8`` is right; the next term is
``-3 (e^2 - 1)(5 e^2 + 16 e - 5) / (128 Lp^2)``, so (3.2) is good to relative ``Lp^-2``, better
than the ``eps lambda^-3/2`` the paper announces.

The first omitted terms, in the brackets ``(1 + ... / (8 Lp) + b / Lp^2)``, are
``b = -3 (5e^4 - 8e^3 - 26e^2 - 24e + 5) / 128`` for (1.17) (and for ``dp``),
``b = -3 (5e^4 - 24e^3 + 38e^2 - 8e + 5) / 128`` for (1.18) and
``b = 15 (3e^4 + 40e^3 + 10e^2 - 8e + 3) / 128`` for (1.19): the constant-lift rates are good
to relative ``Lp^-2``, as the paper's ``O(eps rho_2 lambda^-5/2)`` says.

The rates are returned for the non-singular state of [`satdrag_jax.dynamics.exact`][satdrag_jax.dynamics.exact]:
``dk = de cos(sigma) - sin(sigma) (e dsigma)``, ``dq = de sin(sigma) + cos(sigma) (e dsigma)``,
where ``e dsigma`` is formed without dividing by ``e``.

Validity. The expansions are asymptotic in ``1 / (lambda p)``. Measured against the numerical
average (``tests/test_laplace.py``; ``e`` from 0.05 to 0.9, ``Cx = C1 = 1``), the largest
relative error of the rates (dp, de, dsigma, dr_pi, di, dnode) passes 1e-2 at:

- constant lift, (1.16)-(1.19): ``lambda p`` = 6 (e <= 0.3) rising to 16 (e = 0.8) and 19
  (e = 0.9), the perigee rate (1.19) being the last to converge; the errors fall as
  ``(lambda p)^-2``;
- lateral force, (3.2): ``lambda p`` = 2-4; errors ``~ (lambda p)^-2``;
- switched lift, (2.2)-(2.3): ``lambda p`` = 40-58; the error of ``de`` (and of ``dp``
  formed from it) is ``~ -(3e^2 - 4e - 3) / (8 lambda p)``, the drag correction (2.2) drops.
  It rises to 69 for ``C1 = 3 Cx``, and for small ``C1 / Cx`` near the balance (2.5), where
  ``dr_pi/dtau`` passes through zero, the relative error of ``dr_pi`` has no fixed bound.

Hence [`VALID_LAMBDA_P_BY_CONTROL`][satdrag_jax.dynamics.laplace.VALID_LAMBDA_P_BY_CONTROL] (20 for constant lift, 60 for the switched laws) and
the single conservative [`VALID_LAMBDA_P`][satdrag_jax.dynamics.laplace.VALID_LAMBDA_P] = 60 that covers every law.
"""

from __future__ import annotations

import jax.numpy as jnp

from ..atmosphere.laws import effective_radius, is_geodetic
from . import averaged as _avg
from . import exact
from .exact import DELTA, INC, K, P, Q
from .lift import CONTROLS

VALID_LAMBDA_P_BY_CONTROL = {"none": 20.0, "perigee-raise": 60.0, "perigee-lower": 60.0}
"""Smallest ``lambda p`` at which each lift law's rates are good to 1e-2 relative (measured,
see the module docstring and ``tests/test_laplace.py``).
"""
VALID_LAMBDA_P = max(VALID_LAMBDA_P_BY_CONTROL.values())
"""The same for every lift law at once (the switched laws (2.2)-(2.3) set it)."""

_SQRT_2PI = (2.0 * jnp.pi) ** 0.5


def _scale_height(atmosphere, rp):
    """Scale height over ``r1`` at the perigee radius ``rp`` (``h`` for eq. (1.3))."""
    return atmosphere.scale_height(rp)


def _perigee_reading(atmosphere, y, rp):
    """The radius at which ``atmosphere`` is read for the perigee ``rp``: ``rp`` itself, or for
    a geodetic law the height above the ellipsoid at the perigee's latitude (the drag arc is
    short where the asymptotics hold), its argument of latitude ``omega = sigma + delta``."""
    if not is_geodetic(atmosphere):
        return rp
    sin_lat = jnp.sin(y[INC]) * jnp.sin(_avg.sigma_of(y) + y[DELTA])
    return effective_radius(atmosphere, rp, sin_lat)


def lambda_p(y, prm):
    """The large parameter ``lambda p = e p / h`` of the expansions, eqs. (1.13), (1.15).

    Args:
        y: state vector (see [`satdrag_jax.dynamics.exact`][satdrag_jax.dynamics.exact]).
        prm: [`Params`][satdrag_jax.params.Params]; only ``prm.atmosphere`` is used.

    Returns:
        ``e p r1 / H``, nondimensional, with ``H`` the local scale height at perigee at the
        state's time (zero for
        a circular orbit). The rates of [`rates`][satdrag_jax.dynamics.laplace.rates] are good to
        1e-2 relative where it exceeds [`VALID_LAMBDA_P`][satdrag_jax.dynamics.laplace.VALID_LAMBDA_P] (for a given lift law,
        ``VALID_LAMBDA_P_BY_CONTROL[control]``).
    """
    e = exact.eccentricity(y)
    p = y[P]
    atmosphere = prm.atmosphere.at(y[exact.TAU])
    return e * p / _scale_height(atmosphere, _perigee_reading(atmosphere, y, p / (1.0 + e)))


def rates(y, prm, control: str, lateral: bool) -> jnp.ndarray:
    """Asymptotic averaged rates ``dy/dtau``, eqs. (1.16)-(1.19), (2.2)-(2.4), (3.2).

    Args:
        y: state vector ``(p, k, q, tau, i, node, delta)`` (see
            [`satdrag_jax.dynamics.exact`][satdrag_jax.dynamics.exact]), lengths in ``r1``, angles in rad.
        prm: [`Params`][satdrag_jax.params.Params] (uses ``eps, cx, cy, cn, c1, atmosphere``).
        control: static; ``"none"`` (constant lift ``prm.cy``), ``"perigee-raise"`` (2.1) or
            ``"perigee-lower"`` (2.9) (lift ``-+prm.c1`` on the two half-revolutions).
        lateral: static; ``False`` sets the ``i, node, delta`` rates to zero.

    Returns:
        Averaged ``dy/dtau``, shape ``(7,)``; the ``tau`` component is 1. For ``e = 0``, where
        the asymptotics do not apply, the element rates are zero (finite, with finite
        gradients) and [`lambda_p`][satdrag_jax.dynamics.laplace.lambda_p] is 0.

    Raises:
        ValueError: for a ``control`` not in [`CONTROLS`][satdrag_jax.dynamics.laplace.CONTROLS].
    """
    if control not in CONTROLS:
        raise ValueError(f"control must be one of {CONTROLS}, got {control!r}")
    p, k, q, inc, delta = y[P], y[K], y[Q], y[INC], y[DELTA]
    e_raw = exact.eccentricity(y)
    ok = e_raw > 0.0
    e = jnp.where(ok, e_raw, 0.5)  # any admissible value: the e = 0 branch is discarded
    rp = p / (1.0 + e)
    atmosphere = prm.atmosphere.at(y[exact.TAU])  # the law at the slow time (static: itself)
    rp_law = _perigee_reading(atmosphere, y, rp)
    lam = e / _scale_height(atmosphere, rp_law)
    lp = lam * p
    rho2 = atmosphere.density(rp_law)  # eq. (1.13)
    a = prm.eps * rho2 * (1.0 - e * e) ** 1.5 / jnp.sqrt(2.0 * jnp.pi * lam)
    cx = prm.cx
    e2 = e * e

    if control == "none":
        # Eq. (1.17).
        de = -2.0 * cx * a * (1.0 + e) / p * (1.0 + (3.0 * e2 - 4.0 * e - 3.0) / (8.0 * lp))
        # Eq. (1.19).
        drp = -cx * a / lp * (1.0 + 3.0 * (1.0 - 4.0 * e - e2) / (8.0 * lp))
        # e dsigma/dtau: eq. (1.18) times e, free of 1/e.
        e_dsigma = -prm.cy * a * (1.0 + e) / p * (1.0 + (3.0 * e2 + 4.0 * e - 3.0) / (8.0 * lp))
    else:
        c1 = prm.c1 if control == "perigee-raise" else -prm.c1  # (2.9) is (2.1) with -C1
        sqrt_2pi_lp = _SQRT_2PI * jnp.sqrt(lp)
        # Eq. (2.2).
        de = -a * (1.0 + e) / p * (2.0 * cx + 2.0 * (1.0 - e) * c1 / sqrt_2pi_lp)
        # Eq. (2.3), with sqrt(2 / (pi Lp)) = 2 / sqrt(2 pi Lp).
        drp = -a * (cx / lp - c1 * (1.0 + e2 / lp) * 2.0 / sqrt_2pi_lp)
        e_dsigma = jnp.zeros_like(p)  # eq. (2.4)
    # From r_pi = p / (1 + e): keeps the perigee rate (1.19) / (2.3) exact; for constant lift
    # it equals (1.16) through O(1/Lp) (module docstring).
    dp = (1.0 + e) * drp + p * de / (1.0 + e)
    cos_s, sin_s = k / e, q / e
    dk = de * cos_s - sin_s * e_dsigma
    dq = de * sin_s + cos_s * e_dsigma
    dp, dk, dq = (jnp.where(ok, x, 0.0) for x in (dp, dk, dq))
    zero, one = jnp.zeros_like(p), jnp.ones_like(p)
    if not lateral:
        return jnp.stack([dp, dk, dq, one, zero, zero, zero])

    # Eq. (3.2); omega = sigma + delta, so e cos(omega) = k cos(delta) - q sin(delta).
    cos_d, sin_d = jnp.cos(delta), jnp.sin(delta)
    cos_w = (k * cos_d - q * sin_d) / e
    sin_w = (q * cos_d + k * sin_d) / e
    b = prm.cn * a / p * (1.0 + (3.0 * e2 - 8.0 * e - 3.0) / (8.0 * lp))
    di = jnp.where(ok, b * cos_w, 0.0)
    # As in exact.rates_tau: no division by sin(i) when there is no lateral force.
    on = ok & (prm.cn != 0.0)
    sin_i = jnp.where(on, jnp.sin(inc), 1.0)
    dnode = jnp.where(on, b * sin_w / sin_i, 0.0)
    ddelta = -jnp.cos(inc) * dnode
    return jnp.stack([dp, dk, dq, one, di, dnode, ddelta])
