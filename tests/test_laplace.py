"""The asymptotic averaged system (1.16)-(1.19), (2.2)-(2.4), (3.2) against the exact equations.

The reference is the exact right-hand side :func:`satdrag_jax.dynamics.exact.rates_tau`
averaged over one unperturbed revolution in ``tau``: an integral over ``theta`` with weight
``(1 - e^2)^(3/2) / (2 pi (1 + e cos(theta))^2)``, split at perigee (and, through the
switched lift, at apogee) and done by Gauss-Legendre quadrature on the arc where the density is
above ``exp(-60)`` of its perigee value. :func:`test_reference_quadrature_matches_quad` checks
it against adaptive quadrature to 1e-12.

Errors are compared in the elements ``(dp, de, dsigma, dr_pi, di, dnode, ddelta)`` and measured
as log-log slopes against ``lambda p``, swept by varying ``h`` at fixed ``p, e``. The theory
(module docstring of :mod:`satdrag_jax.dynamics.laplace`): relative errors ``(lambda p)^-2``
for constant lift and for (3.2), ``(lambda p)^-1`` for ``de``, ``dp`` under the switched
lift and ``(lambda p)^-3/2`` for its ``dr_pi``; the coefficients of the first omitted terms,
derived by expanding the integrands, are checked as well.
"""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.integrate import quad

from satdrag_jax.atmosphere.laws import Exponential
from satdrag_jax.dynamics import exact, laplace
from satdrag_jax.dynamics.exact import DELTA, INC, NODE, TAU, Forces, K, P, Q
from satdrag_jax.params import Params

# lambda p values of the convergence studies: large enough for the next-order terms to bend
# the local slopes by only hundredths, small enough that the errors (>= 2e-8 relative) stay far
# above the reference's round-off (about 1e-12 at lambda p ~ 1e4, from r - 1 over a tiny h).
LPS = np.array([200.0, 400.0, 800.0, 1600.0, 3200.0])
# Slope tolerances. Constant lift and (3.2): the next term is a further 1/(lambda p) down, and
# the measured local slopes over LPS lie within 0.011 of -2 for e = 0.1-0.8; 0.03 is far from
# the neighbouring half-integer orders. Switched lift: the lift series brings terms a further
# (lambda p)^-1/2 down, and the measured local slopes lie within 0.05 of -1 and -1.5; 0.1.
SLOPE_TOL_CONSTANT = 0.03
SLOPE_TOL_SWITCHED = 0.1
NAMES = ("dp", "de", "dsigma", "drp", "di", "dnode", "ddelta")
DP, DE, DSIG, DRP, DI, DNODE, DDELTA = range(7)


def make_prm(h, eps=1e-3, cx=1.0, cy=0.5, cn=0.5, c1=1.0):
    f = functools.partial(jnp.asarray, dtype=jnp.float64)
    z = f(0.0)
    return Params(
        p0=z, e0=z, sigma0=z, theta0=z, i0=z, node0=z, atmosphere=Exponential(h=f(h)),
        eps=f(eps), cx=f(cx), cy=f(cy), cn=f(cn), c1=f(c1), r1_km=f(6520.0), r_earth=z,
        e_stop=z, rp_stop=z, tau_stop=z, cutoff=z, valid=jnp.array(True),
    )


def make_state(p, e, sigma=0.7, inc=1.0, node=0.3, delta=0.4):
    return jnp.array([p, e * np.cos(sigma), e * np.sin(sigma), 0.0, inc, node, delta])


def lifts(prm, control):
    """Lift on (0, pi) and on (pi, 2 pi): constant, (2.1) or (2.9)."""
    if control == "none":
        return prm.cy, prm.cy
    sign = 1.0 if control == "perigee-raise" else -1.0
    return -sign * prm.c1, sign * prm.c1


_PANELS, _NODES, _CUT = 8, 32, 60.0
_GL_X, _GL_W = np.polynomial.legendre.leggauss(_NODES)


def _cut_angle(e, p, h):
    """theta where the density has fallen to exp(-_CUT) of its perigee value (pi if never)."""
    lp = e * p / h
    c = (lp - _CUT * (1.0 + e)) / (lp + _CUT * e * (1.0 + e))
    return jnp.where(c <= -1.0, jnp.pi, jnp.arccos(jnp.clip(c, -1.0, 1.0)))


@functools.partial(jax.jit, static_argnames=("lateral",))
def _average(y, prm, cy_after, cy_before, lateral):
    e = exact.eccentricity(y)
    edges = jnp.linspace(0.0, 1.0, _PANELS + 1) * _cut_angle(e, y[P], prm.atmosphere.h)
    a, b = edges[:-1, None], edges[1:, None]
    theta = (0.5 * (b - a) * _GL_X + 0.5 * (a + b)).ravel()
    gl_w = (0.5 * (b - a) * _GL_W).ravel()
    sigma = jnp.arctan2(y[Q], y[K])

    def half(th, cy):
        forces = Forces(prm.eps, prm.cx, cy, prm.cn)
        f = jax.vmap(lambda L: exact.rates_tau(L, y, forces, prm.atmosphere, lateral))(sigma + th)
        w = gl_w * (1.0 - e * e) ** 1.5 / (2.0 * jnp.pi * (1.0 + e * jnp.cos(th)) ** 2)
        return w @ f

    return half(theta, cy_after) + half(-theta, cy_before)


def reference(y, prm, control, lateral=True):
    """Numerical average of the exact dy/dtau over one unperturbed revolution."""
    return np.asarray(_average(y, prm, *lifts(prm, control), lateral))


def elements(y, dy):
    """(dp, de, dsigma, dr_pi, di, dnode, ddelta) from a rate of the state vector."""
    p, k, q = float(y[P]), float(y[K]), float(y[Q])
    e = np.hypot(k, q)
    de = (k * dy[K] + q * dy[Q]) / e
    dsigma = (k * dy[Q] - q * dy[K]) / e**2
    drp = dy[P] / (1.0 + e) - p * de / (1.0 + e) ** 2
    return np.array([dy[P], de, dsigma, drp, dy[INC], dy[NODE], dy[DELTA]])


def relative_errors(p, e, lp, control, inc=1.0, **kw):
    """Relative errors of the Laplace rates at lambda p = lp (h = e p / lp)."""
    prm = make_prm(e * p / lp, **kw)
    y = make_state(p, e, inc=inc)
    ref = elements(y, reference(y, prm, control))
    lap = elements(y, np.asarray(laplace.rates(y, prm, control, True)))
    # Under a switched lift dsigma is zero in both (2.4), so its "relative error" is 0/0.
    with np.errstate(divide="ignore", invalid="ignore"):
        return (lap - ref) / ref, ref, lap


def slopes(lps, errs):
    return np.diff(np.log(np.abs(errs))) / np.diff(np.log(lps))


# --- the reference --------------------------------------------------------------------------


@pytest.mark.parametrize(
    "e, h, control",
    [(0.4, 20.0 / 6520.0, "none"), (0.1, 0.003, "perigee-raise"), (0.8, 3e-4, "perigee-lower")],
)
def test_reference_quadrature_matches_quad(e, h, control):
    """The Gauss-Legendre average equals scipy's adaptive quad (epsrel 1e-13) to 1e-12."""
    prm = make_prm(h)
    y = make_state(1.0 + e, e)
    ref = reference(y, prm, control)
    sigma = float(np.arctan2(y[Q], y[K]))

    @jax.jit
    def integrand(th, cy):
        forces = Forces(prm.eps, prm.cx, cy, prm.cn)
        dy = exact.rates_tau(sigma + th, y, forces, prm.atmosphere, True)
        return dy * (1.0 - e * e) ** 1.5 / (2.0 * jnp.pi * (1.0 + e * jnp.cos(th)) ** 2)

    cy_after, cy_before = lifts(prm, control)
    # The pulse fills a small part of each half: a break point at its edge helps quad.
    cut = float(_cut_angle(e, 1.0 + e, h))
    for j in (P, K, Q, INC, NODE):
        total = 0.0
        for lo, hi, cy, pts in ((0.0, np.pi, cy_after, [cut]), (-np.pi, 0.0, cy_before, [-cut])):
            val, _ = quad(lambda t, cy=cy, j=j: float(integrand(t, cy)[j]), lo, hi, epsabs=0.0,
                          epsrel=1e-13, limit=500, points=pts if cut < np.pi else None)
            total += val
        assert ref[j] == pytest.approx(total, rel=1e-12)


def test_reference_weight_is_one_revolution():
    """With drag everywhere (cut = pi) the tau component averages to exactly 1."""
    e, p, h = 0.3, 1.3, 0.5
    assert float(_cut_angle(e, p, h)) == np.pi
    ref = reference(make_state(p, e), make_prm(h), "none")
    assert ref[TAU] == pytest.approx(1.0, abs=1e-14)


# --- constant lift, (1.16)-(1.19) ------------------------------------------------------------


def b_de(e):  # first omitted coefficient of (1.17) (and of dp), in 1/(lambda p)^2
    return -3.0 * (5 * e**4 - 8 * e**3 - 26 * e**2 - 24 * e + 5) / 128.0


def b_dsigma(e):  # of (1.18)
    return -3.0 * (5 * e**4 - 24 * e**3 + 38 * e**2 - 8 * e + 5) / 128.0


def b_drp(e):  # of (1.19)
    return 15.0 * (3 * e**4 + 40 * e**3 + 10 * e**2 - 8 * e + 3) / 128.0


def b_lateral(e):  # of (3.2)
    return -3.0 * (e**2 - 1) * (5 * e**2 + 16 * e - 5) / 128.0


# e values keep away from the zeros of the omitted coefficients (b_de at e = 0.17, b_lateral at
# e = 0.29), where the error would fall one order faster. rp = p / (1 + e) = 1.001 puts the
# perigee above r1, so rho_2 = exp(-0.001 / h) changes along the sweep.
E_VALUES = (0.1, 0.5, 0.8)


@pytest.mark.parametrize("e", E_VALUES)
@pytest.mark.parametrize("cy", [0.5, -2.0])
def test_constant_lift_converges_at_second_order(e, cy):
    """(1.16)-(1.19): relative errors (lambda p)^-2, with the derived leading coefficients."""
    p = 1.001 * (1.0 + e)
    errs = np.array([relative_errors(p, e, lp, "none", cy=cy)[0] for lp in LPS])
    for j in (DP, DE, DSIG, DRP):
        s = slopes(LPS, errs[:, j])
        assert np.all(np.abs(s + 2.0) < SLOPE_TOL_CONSTANT), (NAMES[j], s)
    # error * (lambda p)^2 -> -b; the next term moves it by ~1/(lambda p) ~ 3e-4 relative.
    scaled = errs[-1] * LPS[-1] ** 2
    for j, b in ((DP, b_de), (DE, b_de), (DSIG, b_dsigma), (DRP, b_drp)):
        assert scaled[j] == pytest.approx(-b(e), rel=1e-2), NAMES[j]


def test_constant_lift_rates_at_the_papers_orbit():
    """Section-1 example (e = 0.4, p r1 = 9142 km, H = 20 km, lambda p = 183): 1e-4 relative."""
    r1 = 6520.0
    e, p, h = 0.4, 9142.0 / r1, 20.0 / r1
    prm = make_prm(h, cy=0.0, cn=0.0)
    y = make_state(p, e)
    ref = elements(y, reference(y, prm, "none", lateral=False))
    lap = elements(y, np.asarray(laplace.rates(y, prm, "none", False)))
    for j in (DP, DE, DRP):
        assert lap[j] == pytest.approx(ref[j], rel=1e-4), NAMES[j]
    # dsigma = 0 exactly by symmetry; what is left is round-off of the (dk, dq) conversion.
    assert abs(lap[DSIG]) < 1e-14 * abs(lap[DE]) / e and abs(ref[DSIG]) < 1e-12 * abs(ref[DE]) / e
    assert np.all(lap[DI:] == 0.0)


# --- switched lift, (2.2)-(2.4) ---------------------------------------------------------------


@pytest.mark.parametrize("e", E_VALUES)
@pytest.mark.parametrize("control", ["perigee-raise", "perigee-lower"])
def test_switched_lift_converges_at_first_order(e, control):
    """(2.2)-(2.3): de, dp relative errors ~ 1/(lambda p), dr_pi ~ (lambda p)^-3/2; (2.4)."""
    p = 1.001 * (1.0 + e)
    rows = [relative_errors(p, e, lp, control) for lp in LPS]
    errs = np.array([r[0] for r in rows])
    for j, order in ((DP, 1.0), (DE, 1.0), (DRP, 1.5)):
        s = slopes(LPS, errs[:, j])
        assert np.all(np.abs(s + order) < SLOPE_TOL_SWITCHED), (NAMES[j], s)
    # The omitted term of de is the drag correction of (1.17): error * lambda p -> -(3e^2 -
    # 4e - 3)/8, up to the lift's share of de, 2(1-e) C1 / (2 Cx sqrt(2 pi lambda p)) < 1 %.
    scaled = errs[-1] * LPS[-1]
    a_de = (3 * e * e - 4 * e - 3) / 8.0
    assert scaled[DE] == pytest.approx(-a_de, rel=2e-2)
    # and that of dr_pi the drag correction of (1.19), relative to the lift term of (2.3):
    # error * (lambda p)^1.5 -> (Cx / C1) sqrt(2 pi) / 2 * 3 (1 - 4e - e^2) / 8, up to the drag
    # share of dr_pi, sqrt(2 pi) Cx / (2 C1 sqrt(lambda p)) ~ 2 %.
    sign = 1.0 if control == "perigee-raise" else -1.0
    a_rp = 3.0 * (1 - 4 * e - e * e) / 8.0
    scaled = errs[-1, DRP] * LPS[-1] ** 1.5
    assert scaled == pytest.approx(sign * np.sqrt(2 * np.pi) / 2 * a_rp, rel=5e-2)
    # (2.4): the line of apsides stays put, in the exact average too.
    # (dsigma from (dk, dq) carries the round-off of the conversion).
    for _, ref, lap in rows:
        assert abs(lap[DSIG]) < 1e-14 * abs(lap[DE]) / e
        assert abs(ref[DSIG]) < 1e-12 * abs(ref[DE]) / e


def test_switched_lift_raises_and_lowers_the_perigee():
    """At the section-2 orbit (Cx = C1 = 1) (2.1) raises the perigee, (2.9) lowers it faster."""
    r1 = 6520.0
    e, p, h = 0.4, 9142.0 / r1, 20.0 / r1
    prm = make_prm(h, cy=0.0, cn=0.0)
    y = make_state(p, e)
    drp = {
        c: elements(y, np.asarray(laplace.rates(y, prm, c, False)))[DRP] for c in laplace.CONTROLS
    }
    assert drp["perigee-raise"] > 0.0 > drp["none"] > drp["perigee-lower"]


# --- lateral force, (3.2) ---------------------------------------------------------------------


@pytest.mark.parametrize("e", E_VALUES)
@pytest.mark.parametrize("inc_deg", [30.0, 100.0, 160.0])
def test_lateral_force_converges_at_second_order(e, inc_deg):
    """(3.2): relative errors (lambda p)^-2 (the paper announces only lambda^-3/2)."""
    p = 1.001 * (1.0 + e)
    inc = np.radians(inc_deg)
    errs = np.array([relative_errors(p, e, lp, "none", inc=inc)[0] for lp in LPS])
    for j in (DI, DNODE, DDELTA):
        s = slopes(LPS, errs[:, j])
        assert np.all(np.abs(s + 2.0) < SLOPE_TOL_CONSTANT), (NAMES[j], s)
        assert errs[-1, j] * LPS[-1] ** 2 == pytest.approx(-b_lateral(e), rel=1e-2)


def test_lateral_force_with_a_control():
    """The lateral rates do not depend on the lift law."""
    prm = make_prm(0.4 * 1.4 / 200.0)
    y = make_state(1.4, 0.4)
    outs = [np.asarray(laplace.rates(y, prm, c, True))[INC:] for c in laplace.CONTROLS]
    np.testing.assert_array_equal(outs[0], outs[1])
    np.testing.assert_array_equal(outs[0], outs[2])
    ref = reference(y, prm, "perigee-raise")
    np.testing.assert_allclose(outs[1], ref[INC:], rtol=1e-5)  # ~0.04 / 200^2


# --- validity ---------------------------------------------------------------------------------


@pytest.mark.parametrize("control", laplace.CONTROLS)
def test_validity_threshold(control):
    """Every rate is within 1e-2 at the recommended lambda p; at half of it some is not."""
    lp0 = laplace.VALID_LAMBDA_P_BY_CONTROL[control]

    def worst(lp):
        out = 0.0
        for e in (0.1, 0.2, 0.4, 0.6, 0.8, 0.9):
            rel = relative_errors(1.0 + e, e, lp, control)[0]
            if control != "none":
                rel[DSIG] = 0.0  # both are zero: (2.4)
            out = max(out, np.max(np.abs(rel)))
        return out

    assert worst(lp0) < 1e-2
    assert worst(lp0 / 2.0) > 1e-2
    assert laplace.VALID_LAMBDA_P == max(laplace.VALID_LAMBDA_P_BY_CONTROL.values())


def test_lambda_p():
    e, p, h = 0.4, 1.402, 20.0 / 6520.0
    y = make_state(p, e)
    assert float(laplace.lambda_p(y, make_prm(h))) == pytest.approx(e * p / h, rel=1e-15)
    assert float(laplace.lambda_p(make_state(p, 0.0), make_prm(h))) == 0.0


# --- e -> 0, jit, vmap, grad ------------------------------------------------------------------


@functools.partial(jax.jit, static_argnames=("control",))
def _rates_of_h(y, h, control):
    return laplace.rates(y, make_prm(h), control, True)


@pytest.mark.parametrize("control", laplace.CONTROLS)
def test_circular_orbit_is_finite(control):
    """At e = 0 the element rates are zero and finite, and so are their derivatives."""
    y = make_state(1.01, 0.0)
    dy = _rates_of_h(y, 0.003, control)
    np.testing.assert_array_equal(np.asarray(dy), [0, 0, 0, 1, 0, 0, 0])
    jac_y, jac_h = jax.jit(jax.jacfwd(_rates_of_h, argnums=(0, 1)), static_argnums=2)(
        y, 0.003, control
    )
    assert np.all(np.isfinite(np.asarray(jac_y))) and np.all(np.isfinite(np.asarray(jac_h)))


def test_unknown_control_is_refused():
    with pytest.raises(ValueError, match="control"):
        laplace.rates(make_state(1.4, 0.4), make_prm(0.003), "perigee-up", False)


@pytest.mark.parametrize("control", ["none", "perigee-raise"])
def test_jit_vmap_grad(control):
    """vmap equals a loop; the derivatives in y and h match central differences."""
    h0 = 0.002
    ys = jnp.stack([make_state(1.001 * (1 + e), e, sigma=s, inc=i, delta=d)
                    for e, s, i, d in [(0.2, 0.3, 0.5, 0.1), (0.4, 2.0, 1.2, -0.7),
                                       (0.6, -1.0, 2.5, 2.0)]])
    batched = jax.jit(jax.vmap(_rates_of_h, in_axes=(0, None, None)), static_argnums=2)(
        ys, h0, control
    )
    looped = np.stack([np.asarray(_rates_of_h(y, h0, control)) for y in ys])
    np.testing.assert_allclose(np.asarray(batched), looped, rtol=1e-14, atol=0.0)

    y = ys[1]
    jac_y, jac_h = (np.asarray(j) for j in jax.jit(
        jax.jacfwd(_rates_of_h, argnums=(0, 1)), static_argnums=2)(y, h0, control))
    # Central differences, relative step 1e-6: truncation ~1e-12 x third derivative, round-off
    # ~1e-16 / 1e-6 = 1e-10 of the rates' scale; 1e-6 of each column's scale covers both.
    step = 1e-6
    for j in (P, K, Q, INC, DELTA):
        dyj = jnp.zeros(7).at[j].set(step)
        fd = (np.asarray(_rates_of_h(y + dyj, h0, control))
              - np.asarray(_rates_of_h(y - dyj, h0, control))) / (2 * step)
        np.testing.assert_allclose(jac_y[:, j], fd, rtol=0, atol=1e-6 * np.max(np.abs(jac_y[:, j])))
    fd = (np.asarray(_rates_of_h(y, h0 * (1 + step), control))
          - np.asarray(_rates_of_h(y, h0 * (1 - step), control))) / (2 * step * h0)
    np.testing.assert_allclose(jac_h, fd, rtol=0, atol=1e-6 * np.max(np.abs(jac_h)))
    # The jitted function is the plain one, and changing h does not recompile.
    np.testing.assert_allclose(np.asarray(laplace.rates(y, make_prm(h0), control, True)),
                               looped[1], rtol=1e-14, atol=0.0)
    size = _rates_of_h._cache_size()
    _rates_of_h(y, 1.5 * h0, control)
    assert _rates_of_h._cache_size() == size
