"""Motion about the centre of mass, section 4: eqs. (4.1)-(4.14).

The satellite rotates in the orbit plane; ``phi`` is the angle of its axis of aerodynamic
symmetry from the fixed direction that ``sigma`` is measured from (rad). Everything is
nondimensional as in section 1 (lengths in ``r1``, time ``tau``, density in ``rho1``).

**Exact coupled system.** The orbit equations (1.5)-(1.8) of [`exact`][satdrag_jax.dynamics.exact] (``Cy = 0``, no
lateral force) with the drag coefficient of the angle of attack, together with (4.4)::

    sin(alpha) = [cos(sigma - phi + theta) + e cos(sigma - phi)] / V            (4.2)
    Cx = Cx0 - C1 cos(2 alpha) = Cx0 - C1 (1 - 2 sin^2 alpha)
    dz/dtau   = -kappa rho f sin(alpha) V^2 / p                                    (4.4)
    dphi/dtau = Omega + kappa z                                                    (4.3)

with ``V^2 = 1 + 2 e cos(theta) + e^2``. Only ``sin(alpha)`` enters (the moment and
``cos 2 alpha``), so the branch of the arcsine in (4.2) never matters. In the non-singular
state of [`exact`][satdrag_jax.dynamics.exact], ``e cos(sigma - phi) = k cos(phi) + q sin(phi)`` and
``sigma + theta = L``, so (4.2) is free of ``1/e`` as well. The moment strength is
``kappa^2 = eps b`` (4.1); the code carries ``kappa`` and ``eps`` (``1/b = eps / kappa^2``,
zero when ``eps = 0``: the limit ``eps ~ kappa^3`` of (4.14)).

**Resonance variables.** Near ``Omega = n omega / s`` (``omega = ((1 - e^2)/p)^(3/2)``, the
mean motion; ``n, s`` coprime): ``q = (n omega / s - Omega) / kappa``,
``gamma = phi - n M / s``, ``x = sigma - gamma``. Along the exact motion
``dq/dtau = (n / (s kappa)) d omega / dtau`` with the energy equation
``d omega/dtau = 3 omega eps rho Cx V^3 / ((1 - e^2) sqrt(p))``: this is (4.7)'s
``3 kappa rho Cx Omega V^3 / (b (1 - e^2) sqrt(p))`` with ``Omega = n omega / s``. (4.7) is
read with the density ``rho`` where the OCR prints ``p`` (``kappa rho f / p``,
``3 kappa rho Cx Omega``: the moment and the energy loss are proportional to the density).

**Averaged system (4.8).** Averaging over ``M`` in ``[0, 2 pi s)`` with the slow variables
and the orbit frozen, and writing ``u = exp(i(x - n M / s))``, ``a = exp(i theta) + e``:
``sin(alpha) V = Re(u a)`` and ``cos(2 alpha) = -Re(u^2 a^2) / V^2``. The averages of
``exp(-i n M / s)`` over ``s`` revolutions vanish unless ``s = 1``, those of
``exp(-2 i n M / s)`` unless ``s = 1, 2``; by the symmetry ``theta -> -theta`` the rest are
real. Hence, exactly (not only to leading order in ``1/lambda``)::

    dz/dtau     = -kappa f a1 cos(x)                         a1 = Z1 / p      (s = 1; else 0)
    dq/dtau     = (kappa / b) (Cx0 a0 + C1 a2 cos(2x))        a0,2 = 3 (n/s) omega Z0,2
                                                                     / ((1 - e^2) sqrt(p))
    dgamma/dtau = kappa (z - q)
    dM/dtau     = s Omega / n + kappa s q / n

with ``Z0 = <rho V^3>``, ``Z1 = <rho V Re(a e^{-i n M})>``, ``Z2 = <rho V Re(a^2
e^{-2 i n M / s})>`` (``Z2 = 0`` for ``s > 2``), ``<.>`` the mean over one revolution in ``M``.
The Laplace method (eq. 1.13-1.15, ``lambda = e / h``, perigee density ``rho_p``) gives the
leading terms ``Z0 = Z2 = rho_p (1 + e)^2 (1 - e^2)^(3/2) / sqrt(2 pi lambda p)`` and
``Z1 = Z0 / (1 + e)``, which turn the above into (4.8) as printed, up to one sign:

*The sign of C1.* With (4.2) as printed, ``sin(alpha) = cos(x)`` at perigee, so
``cos(2 alpha) = -cos(2x)`` and the perigee drag coefficient is ``Cx0 + C1 cos(2x)``. The paper
prints ``Cx0 - C1 cos(2 sigma - 2 gamma)`` throughout (4.8), (4.9), (4.11)-(4.13); that is
what the law ``Cx0 + C1 cos(2 alpha)`` would give. The project keeps the law
``Cx0 - C1 cos(2 alpha)`` (the drag least edge-on) and carries the sign that follows from it: ``+C1``. The
numerical average of the exact right-hand side checks it (tests/test_attitude.py).

**Second-order form (4.9), (4.10).** With ``x = sigma - gamma``::

    d^2 gamma/dtau^2 = -kappa^2 [f a1 cos(x) + (Cx0 a0 + C1 a2 cos(2x)) / b]
                     = -A [Cx0 + C1' cos(2x) + C2 cos(x)],  A = kappa^2 a0 / b,
                       C1' = C1 a2 / a0,  C2 = f b a1 / a0

where the Laplace values give ``C1' = C1`` and ``C2 = b f (1 - e) / (3 Omega sqrt(p))`` of
(4.12) (times ``[1 - (-1)^s] / 2``), and for ``s > 2`` only the ``Cx0`` term survives (4.10).

**Stationary regimes (4.12), (4.13).** ``Cx0 + C1 cos(2x) + C2 cos(x) = 0`` is the quadratic
``2 C1 c^2 + C2 c + (Cx0 - C1) = 0`` in ``c = cos(x)``, with roots
``c = (-C2 +- sqrt(C2^2 - 8 C1 (Cx0 - C1))) / (4 C1)``. Linearising ``x'' = A G(x)`` at a
root ``x0`` gives ``h^2 + A [C2 sin(x0) + 2 C1 sin(2 x0)] = 0`` (4.13, same sign rule as
printed, with the ``C1`` sign above): a centre when the bracket is positive, a saddle when it
is negative.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax.numpy as jnp

from . import exact, kepler
from .exact import Forces, K, P, Q

# Indices of the attitude variables, appended to the orbit state of [`exact`][satdrag_jax.dynamics.exact].
Z, PHI = exact.N_STATE, exact.N_STATE + 1
N_STATE = exact.N_STATE + 2

# Indices of the averaged state (z, q, gamma, dM).
AZ, AQ, AGAMMA, ADM = range(4)

TWO_PI = 2.0 * math.pi


class AttitudeParams(NamedTuple):
    """Parameters of the exact coupled system (4.1)-(4.4), nondimensional.

    Attributes:
        kappa: ``sqrt(eps b)``, eq. (4.1).
        f: sign of the restoring-moment coefficient ``F`` (+1 or -1), eq. (4.1).
        cx0, c1: drag law ``Cx = Cx0 - C1 cos(2 alpha)``.
        omega_ref: the constant ``Omega`` of (4.3), rad per unit ``tau``.
        eps: ``rho1 r1 S / (2 m)``, eq. (1.4).
        atmosphere: a density law from [`satdrag_jax.atmosphere`][satdrag_jax.atmosphere].
    """

    kappa: jnp.ndarray
    f: jnp.ndarray
    cx0: jnp.ndarray
    c1: jnp.ndarray
    omega_ref: jnp.ndarray
    eps: jnp.ndarray
    atmosphere: object


def mean_motion(p, e):
    """Mean motion ``omega = 2 pi / T = ((1 - e^2) / p)^(3/2)``, rad per unit ``tau``, eq. (1.11).

    ``p`` in units of ``r1``, ``e`` the eccentricity.
    """
    return ((1.0 - e * e) / p) ** 1.5


def sin_attack(L, y):
    """``sin(alpha)`` of eq. (4.2) and ``V = sqrt(1 + 2 e cos(theta) + e^2)``.

    Args:
        L: in-plane longitude ``sigma + theta``, rad.
        y: coupled state (orbit state of [`exact`][satdrag_jax.dynamics.exact], then ``z``, ``phi``).

    Returns:
        ``(sin_alpha, V)``.
    """
    k, q, phi = y[K], y[Q], y[PHI]
    ec = k * jnp.cos(L) + q * jnp.sin(L)  # e cos(theta)
    v = jnp.sqrt(1.0 + 2.0 * ec + k * k + q * q)
    # cos(sigma - phi + theta) + e cos(sigma - phi), with e cos(sigma - phi) = k cos + q sin.
    num = jnp.cos(L - phi) + k * jnp.cos(phi) + q * jnp.sin(phi)
    return num / v, v


def drag_coefficient(sin_alpha, cx0, c1):
    """``Cx = Cx0 - C1 cos(2 alpha)`` with ``cos(2 alpha) = 1 - 2 sin^2(alpha)`` (section 4)."""
    return cx0 - c1 * (1.0 - 2.0 * sin_alpha * sin_alpha)


def rates_tau(L, y, prm: AttitudeParams):
    """``dy/dtau`` of the exact coupled system: (1.5)-(1.8) with ``Cx(alpha)``, and (4.4).

    Args:
        L: in-plane longitude, rad.
        y: coupled state, ``N_STATE`` components (orbit state, ``z``, ``phi`` in rad).
        prm: [`AttitudeParams`][satdrag_jax.dynamics.attitude.AttitudeParams].

    Returns:
        ``dy/dtau`` (the ``tau`` component is 1).
    """
    sa, v = sin_attack(L, y)
    cx = drag_coefficient(sa, prm.cx0, prm.c1)
    zero = jnp.zeros_like(cx)
    orbit = exact.rates_tau(L, y[: exact.N_STATE], Forces(prm.eps, cx, zero, zero),
                            prm.atmosphere, lateral=False)
    w = 1.0 + y[K] * jnp.cos(L) + y[Q] * jnp.sin(L)
    rho = prm.atmosphere.density(y[P] / w)
    dz = -prm.kappa * rho * prm.f * sa * v * v / y[P]  # eq. (4.4)
    dphi = prm.omega_ref + prm.kappa * y[Z]  # eq. (4.3)
    return jnp.concatenate([orbit, jnp.stack([dz, dphi])])


def rates_longitude(L, y, prm: AttitudeParams):
    """``dy/dL``: the exact coupled system with the longitude ``L`` as independent variable."""
    return rates_tau(L, y, prm) / exact.longitude_rate(L, y)


class Resonance(NamedTuple):
    """Frozen-orbit coefficients of the averaged resonance system (4.8)-(4.10).

    Attributes:
        omega: mean motion ``omega`` of the frozen orbit, per unit ``tau``.
        a1: ``dz/dtau = -kappa f a1 cos(x)`` (zero unless ``s = 1``).
        a0, a2: ``dq/dtau = (kappa / b) (Cx0 a0 + C1 a2 cos(2x))`` (``a2 = 0`` for ``s > 2``).
    """

    omega: jnp.ndarray
    a1: jnp.ndarray
    a0: jnp.ndarray
    a2: jnp.ndarray


def resonance_coefficients(p, e, atmosphere, n: int, s: int, method: str = "quadrature",
                           nodes: int = 2048) -> Resonance:
    """Coefficients of the averaged system (4.8) for the resonance ``Omega = n omega / s``.

    Args:
        p: focal parameter of the frozen orbit, units of ``r1``.
        e: its eccentricity (``method="laplace"`` needs ``e > 0``).
        atmosphere: density law (``"laplace"`` needs [`Exponential`][satdrag_jax.atmosphere.laws.Exponential]).
        n, s: the resonance, coprime positive integers (static).
        method: ``"quadrature"``: the exact averages ``Z0, Z1, Z2`` (module docstring) by the
            trapezoidal rule in ``theta``, spectrally accurate for this periodic integrand;
            ``"laplace"``: their leading Laplace terms, which give (4.8) as printed
            (relative error ``O(1/lambda)``, ``lambda = e r1 / H``).
        nodes: quadrature nodes over one revolution (static).

    Returns:
        A [`Resonance`][satdrag_jax.dynamics.attitude.Resonance]: ``omega`` in rad per unit ``tau``; ``a0``, ``a1``, ``a2`` per
        unit ``tau`` (densities over ``rho1``, lengths over ``r1``).

    Raises:
        ValueError: for a ``method`` other than ``"quadrature"`` or ``"laplace"``.
    """
    if method == "quadrature":
        theta = jnp.linspace(-jnp.pi, jnp.pi, nodes, endpoint=False)
        w = 1.0 + e * jnp.cos(theta)
        rho = atmosphere.density(p / w)
        v2 = 1.0 + 2.0 * e * jnp.cos(theta) + e * e
        v = jnp.sqrt(v2)
        m = kepler.mean_anomaly(theta, e)
        dm = (1.0 - e * e) ** 1.5 / (w * w)  # dM / dtheta, eq. (1.9)

        def mean(g):  # (1/2pi) int g dM over one revolution
            return jnp.mean(g * dm)

        z0 = mean(rho * v2 * v)
        z1 = mean(rho * v * (jnp.cos(theta - n * m) + e * jnp.cos(n * m))) if s == 1 else 0.0 * z0
        beta = 2.0 * n * m / s
        re_a2 = jnp.cos(2.0 * theta - beta) + 2.0 * e * jnp.cos(theta - beta) + e * e * jnp.cos(beta)
        z2 = mean(rho * v * re_a2) if s <= 2 else 0.0 * z0
    elif method == "laplace":
        lam = e / atmosphere.h
        rho_p = atmosphere.density(p / (1.0 + e))
        z0 = rho_p * (1.0 + e) ** 2 * (1.0 - e * e) ** 1.5 / jnp.sqrt(2.0 * jnp.pi * lam * p)
        z1 = z0 / (1.0 + e) if s == 1 else 0.0 * z0
        z2 = z0 if s <= 2 else 0.0 * z0
    else:
        raise ValueError(f"method = {method!r}: must be 'quadrature' or 'laplace'")
    omega = mean_motion(p, e)
    c = 3.0 * (n / s) * omega / ((1.0 - e * e) * jnp.sqrt(p))
    return Resonance(omega=omega, a1=z1 / p, a0=c * z0, a2=c * z2)


class AveragedArgs(NamedTuple):
    """Parameters of the averaged system (4.8).

    Attributes:
        res: [`Resonance`][satdrag_jax.dynamics.attitude.Resonance] coefficients.
        kappa, f, cx0, c1: as in [`AttitudeParams`][satdrag_jax.dynamics.attitude.AttitudeParams].
        inv_b: ``1 / b = eps / kappa^2`` (zero in the limit ``eps ~ kappa^3``).
        sigma: line of apsides of the frozen orbit, rad.
        n, s: the resonance (floats here; they only scale ``dM``).
    """

    res: Resonance
    kappa: jnp.ndarray
    f: jnp.ndarray
    cx0: jnp.ndarray
    c1: jnp.ndarray
    inv_b: jnp.ndarray
    sigma: jnp.ndarray
    n: jnp.ndarray
    s: jnp.ndarray


def averaged_rates(tau, w, args: AveragedArgs):
    """Right-hand side of the averaged resonance system (4.8), for every ``s``.

    Args:
        tau: time (unused: the system is autonomous).
        w: averaged state ``(z, q, gamma, dM)``; ``gamma`` in rad, ``dM = M - M0 - s Omega
            tau / n`` the mean-anomaly perturbation of (4.11), rad.
        args: [`AveragedArgs`][satdrag_jax.dynamics.attitude.AveragedArgs].

    Returns:
        ``dw/dtau``. For ``s = 2`` the ``z`` rate is zero (the factor ``[1 - (-1)^s]/2`` of
        (4.8)); for ``s > 2`` only ``Cx0`` drives ``q``, which is (4.10).
    """
    r = args.res
    x = args.sigma - w[AGAMMA]
    dz = -args.kappa * args.f * r.a1 * jnp.cos(x)
    dq = args.kappa * args.inv_b * (args.cx0 * r.a0 + args.c1 * r.a2 * jnp.cos(2.0 * x))
    dgamma = args.kappa * (w[AZ] - w[AQ])
    ddm = args.s / args.n * args.kappa * w[AQ]
    return jnp.stack([dz, dq, dgamma, ddm])


def gamma_acceleration(gamma, args: AveragedArgs):
    """``d^2 gamma / dtau^2`` of (4.9) (``s = 1, 2``) and (4.10) (``s > 2``), rad per ``tau^2``.

    Reduces to (4.14) when ``1/b = 0`` (the case ``eps ~ kappa^3``).
    """
    r = args.res
    x = args.sigma - gamma
    return -args.kappa**2 * (
        args.f * r.a1 * jnp.cos(x)
        + args.inv_b * (args.cx0 * r.a0 + args.c1 * r.a2 * jnp.cos(2.0 * x))
    )


def simplified_rates(tau, w, args: AveragedArgs):
    """Right-hand side of (4.14), ``eps ~ kappa^3``: ``gamma'' + kappa^2 f a1 cos(sigma - gamma) = 0``.

    Args:
        tau: time (unused).
        w: ``(gamma, dgamma/dtau)``, rad and rad per ``tau``.
        args: [`AveragedArgs`][satdrag_jax.dynamics.attitude.AveragedArgs] (``inv_b`` and ``cx0``, ``c1`` are not used).

    Returns:
        ``dw/dtau``. With the Laplace coefficients ``a1 = omega rho_p (1 + e) / sqrt(2 pi
        lambda)``, the coefficient printed in (4.14).
    """
    x = args.sigma - w[0]
    return jnp.stack([w[1], -args.kappa**2 * args.f * args.res.a1 * jnp.cos(x)])


def phase_coefficients(args: AveragedArgs):
    """``(A, C1', C2)`` of (4.9) written as ``gamma'' = -A [Cx0 + C1' cos 2x + C2 cos x]``.

    ``A = kappa^2 a0 / b`` is in rad per ``tau^2``; ``C1' = C1 a2 / a0`` and ``C2 = f b a1 /
    a0`` are nondimensional (with the Laplace coefficients ``C1' = C1`` and ``C2`` is that of
    (4.12)). Requires ``1/b > 0``: with ``inv_b = 0`` (the case (4.14)) ``A`` is 0 and ``C2``
    divides by zero (no error is raised). See the module docstring.
    """
    r = args.res
    a = args.kappa**2 * r.a0 * args.inv_b
    return a, args.c1 * r.a2 / r.a0, args.f * r.a1 / (r.a0 * args.inv_b)


def phase_potential(x, args: AveragedArgs):
    """Potential ``U(x)`` of ``x'' = -U'(x)``, ``x = sigma - gamma``, from (4.9), per ``tau^2``.

    ``x'' = -gamma'' = kappa^2 [f a1 cos x + (Cx0 a0 + C1 a2 cos 2x) / b]``, so
    ``U = -kappa^2 [f a1 sin x + (Cx0 a0 x + C1 a2 sin(2x) / 2) / b]``. The energy
    ``x'^2 / 2 + U(x)`` is conserved by the averaged system with the orbit frozen; its level
    through a saddle is the separatrix of the phase plane ``(gamma, d gamma / d tau)``.
    """
    r = args.res
    return -args.kappa**2 * (
        args.f * r.a1 * jnp.sin(x)
        + args.inv_b * (args.cx0 * r.a0 * x + 0.5 * args.c1 * r.a2 * jnp.sin(2.0 * x))
    )


def mean_anomaly_perturbation(tau, gamma, args: AveragedArgs, q0=0.0):
    """The mean-anomaly perturbation of (4.11) along a solution ``gamma(tau)``.

    ``M - M0 - s Omega tau / n = (s kappa / n) [q0 tau + int_0^tau int_0^tau' dq/dtau''
    dtau'' dtau']``, with ``dq/dtau`` of (4.8) evaluated on ``gamma``; for ``q0 = 0`` and the
    Laplace coefficients this is (4.11) as printed (with the ``+C1`` sign of the module
    docstring). The double integral is taken by the cumulative trapezoidal rule.

    Args:
        tau: increasing sample times from 0, shape ``(N,)``.
        gamma: ``gamma(tau)`` at those times, rad.
        args: [`AveragedArgs`][satdrag_jax.dynamics.attitude.AveragedArgs].
        q0: ``q`` at ``tau = 0``.

    Returns:
        The perturbation at each sample, rad.
    """
    r = args.res
    x = args.sigma - gamma
    dq = args.kappa * args.inv_b * (args.cx0 * r.a0 + args.c1 * r.a2 * jnp.cos(2.0 * x))

    def cumtrapz(g):
        inc = 0.5 * (g[1:] + g[:-1]) * jnp.diff(tau)
        return jnp.concatenate([jnp.zeros(1, dtype=g.dtype), jnp.cumsum(inc)])

    q = q0 + cumtrapz(dq)
    return args.s / args.n * args.kappa * cumtrapz(q)


def stationary_regimes(cx0: float, c1: float, c2: float) -> list[dict]:
    """Stationary resonance regimes of (4.12) and their stability from (4.13), ``s = n = 1``.

    Solves ``Cx0 + C1 cos(2x) + C2 cos(x) = 0`` for ``x = sigma - gamma0`` (the perigee drag
    coefficient of the law ``Cx0 - C1 cos(2 alpha)`` with (4.2) carries ``+C1``; the paper
    prints ``-C1``, see the module docstring). With ``c = cos x`` it is the quadratic
    ``2 C1 c^2 + C2 c + (Cx0 - C1) = 0``::

        c = (-C2 +- sqrt(C2^2 - 8 C1 (Cx0 - C1))) / (4 C1)      (C1 != 0)
        c = -Cx0 / C2                                            (C1 == 0)

    each root with ``|c| <= 1`` giving ``x = +-arccos(c)``. A regime is stable (a centre of the
    phase plane) when ``C2 sin(x0) + 2 C1 sin(2 x0) > 0`` (the roots of (4.13) are then
    imaginary), a saddle when it is negative; a degenerate root (zero bracket) is reported
    unstable.

    Args:
        cx0: ``Cx0``, nondimensional (any sign is accepted; the paper has ``Cx0 > C1 > 0``).
        c1: ``C1``, or ``C1'`` of [`phase_coefficients`][satdrag_jax.dynamics.attitude.phase_coefficients] for the refined coefficients
            (nondimensional).
        c2: ``C2 = b f (1 - e) / (3 Omega sqrt(p))`` of (4.12), nondimensional (``Omega`` per
            unit ``tau``, ``p`` in units of ``r1``).

    Returns:
        A list, sorted by ``x``, of ``{"x_rad": x in (-pi, pi], "stable": bool}``.

    Raises:
        ValueError: if an argument is not a finite number.
    """
    for name, v in (("cx0", cx0), ("c1", c1), ("c2", c2)):
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise ValueError(f"{name} = {v!r}: must be a finite number")
    cx0, c1, c2 = float(cx0), float(c1), float(c2)
    scale = max(abs(cx0), abs(c1), abs(c2), 1e-300)
    if abs(c1) <= 1e-14 * scale:
        roots = [] if c2 == 0.0 else [-cx0 / c2]
    else:
        disc = c2 * c2 - 8.0 * c1 * (cx0 - c1)
        if disc < -1e-14 * scale * scale:
            roots = []
        else:
            sq = math.sqrt(max(disc, 0.0))
            # The two roots without cancellation: c+ c- = (Cx0 - C1) / (2 C1).
            big = -(c2 + math.copysign(sq, c2)) / 2.0  # = 2 C1 times one root
            roots = [big / (2.0 * c1)]
            if big != 0.0:  # big = 0 only for the double root c = 0 (C2 = 0, Cx0 = C1)
                roots.append((cx0 - c1) / big)
    xs = []
    tol = 1e-12
    for c in roots:
        if abs(c) > 1.0 + tol:
            continue
        x = math.acos(max(-1.0, min(1.0, c)))
        for cand in ((x,) if x < tol or x > math.pi - tol else (x, -x)):
            if all(abs(cand - other) > 1e-12 for other in xs):
                xs.append(cand)
    out = []
    for x in sorted(xs):
        bracket = c2 * math.sin(x) + 2.0 * c1 * math.sin(2.0 * x)  # eq. (4.13)
        out.append({"x_rad": x, "stable": bool(bracket > 1e-12 * scale)})
    return out
